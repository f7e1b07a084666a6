"""The house rules the code location keeps (issue 13, items 9 and 10).

- importing ``finevla_pipeline.definitions`` does no work: no config read, no asset module
  imported; ``defs`` (and Dagster's ``@dg.definitions`` loader) build it on demand, and a
  broken config then fails naming the file;
- one reader of the sim ground truth (``finevla_policy.sim.recording``): no other module
  names the file;
- one vocabulary of direction words (``finevla_policy.vocab``) behind the annotator's and
  the bench's.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PROBE = """
import sys
import finevla_pipeline.definitions as d
import finevla_pipeline.definitions_scale as s
loaded = sorted(m for m in sys.modules if m.startswith("finevla_pipeline.")
                and m.split(".")[1] not in ("definitions", "definitions_scale"))
heavy = sorted(m for m in ("dagster_dask", "dagster_k8s", "polars", "numpy") if m in sys.modules)
print("LOADED", loaded, heavy)
from dagster.components.definitions import LazyDefinitions
assert [n for n in vars(d) if isinstance(getattr(d, n), LazyDefinitions)] == ["load_defs"]
assert [n for n in vars(s) if isinstance(getattr(s, n), LazyDefinitions)] == ["load_scale_defs"]
from finevla_pipeline.definitions import defs
"""


def _probe(config: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, check=False,
                          env={**os.environ, "FINEVLA_CONFIG": str(config)})


def test_importing_the_definitions_reads_no_config(tmp_path: Path) -> None:
    """With a config file that does not exist, the import succeeds and loads nothing of the
    pipeline's modules, nor polars, numpy or the scale executors; asking for ``defs`` then fails, naming the file."""
    missing = tmp_path / "nowhere" / "finevla.yaml"
    res = _probe(missing)
    assert "LOADED [] []" in res.stdout, (res.stdout, res.stderr[-2000:])
    assert res.returncode != 0
    assert str(missing) in res.stderr.strip().splitlines()[-1], res.stderr[-2000:]


def _string_constants(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    return [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
            and isinstance(n.value, str)]


def test_one_reader_of_the_sim_ground_truth() -> None:
    """Only finevla_policy/sim/recording.py spells the side table's file name in code."""
    owner = ROOT / "finevla_policy" / "sim" / "recording.py"
    spelled = [p.relative_to(ROOT).as_posix()
               for pkg in ("finevla_pipeline", "finevla_policy")
               for p in sorted((ROOT / pkg).rglob("*.py"))
               if p != owner and any(s.strip().endswith("ground_truth.parquet")
                                     and " " not in s.strip()
                                     for s in _string_constants(p))]
    assert spelled == []
    assert "ground_truth.parquet" in _string_constants(owner)


def test_one_vocabulary_of_direction_words() -> None:
    from finevla_pipeline.annotate import kinematic
    from finevla_pipeline.bench import facts
    from finevla_pipeline.bench import vocab as bench_vocab
    from finevla_policy import vocab

    assert kinematic.AXES is vocab.TRANSLATION_AXES
    assert kinematic.ROT_AXES is vocab.ROTATION_AXES
    assert facts.DIR_ORDER is vocab.DIRECTION_ORDER
    assert sorted(vocab.DIRECTION_ORDER) == sorted(vocab.DIRECTIONS)
    assert bench_vocab.OPPOSITE == vocab.OPPOSITE
    assert tuple(bench_vocab.OPPOSITE) == vocab.DIRECTION_ORDER  # the bench's item order
    assert set(bench_vocab.DIRECTION.values) == set(vocab.DIRECTIONS)
    # two different words contradict exactly when they are opposites
    for a in vocab.DIRECTIONS:
        for b in vocab.DIRECTIONS:
            assert bench_vocab.DIRECTION.contradicts(a, b) == (vocab.OPPOSITE[a] == b), (a, b)


def test_the_multiprocess_job_forks_step_processes_from_a_preloaded_server() -> None:
    """``finevla_main_multiprocess`` uses a forkserver whose preload list names modules that
    exist (a renamed module would silently be skipped by the server: every step process
    would import it again)."""
    import importlib.util

    from finevla_pipeline import definitions

    job = definitions.build_defs().resolve_job_def("finevla_main_multiprocess")
    assert job.executor_def.name == "multiprocess_forkserver"
    assert set(definitions.ASSET_MODULES) <= set(definitions.FORKSERVER_PRELOAD)
    missing = [m for m in definitions.FORKSERVER_PRELOAD if importlib.util.find_spec(m) is None]
    assert missing == []
    assert definitions.build_defs().resolve_job_def("finevla_main").executor_def.name == \
        "in_process"


FREEZE_PROBE = """
import dagster as dg
from finevla_pipeline.assets.common import FineVLAResource

class Cycle:
    def __del__(self):
        print("collected at exit", flush=True)

if {setup}:
    with dg.build_resources({{"finevla": FineVLAResource()}}):
        pass
c = Cycle(); c.me = c; del c  # cyclic garbage: only the collector frees it
"""


def test_a_process_that_ran_the_resource_skips_the_final_collections() -> None:
    """After the resource was set up, exit leaves live objects to the OS instead of
    collecting them (LeRobot's imports make that collection take seconds)."""
    out = {}
    for setup in (False, True):
        res = subprocess.run([sys.executable, "-c", FREEZE_PROBE.format(setup=setup)], cwd=ROOT,
                             capture_output=True, text=True, timeout=300, check=True)
        out[setup] = "collected at exit" in res.stdout
    assert out == {False: True, True: False}
