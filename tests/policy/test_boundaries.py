"""finevla_policy stands alone: the import contract holds and its helpers match the DAG's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from finevla_pipeline import storage as pipeline_storage
from finevla_pipeline.config import SimSpec
from finevla_policy import storage as policy_storage
from finevla_policy.sim.spec import GenerationSpec

REPO = Path(__file__).resolve().parents[2]


def test_import_linter_contract_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(exe)], cwd=REPO, capture_output=True, text=True, timeout=300,
                         check=False)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 kept, 0 broken" in out.stdout


def test_content_hash_and_episode_id_match_pipeline():
    parts = ("finevla-sim", 3, "sim", {"b": [1, 2], "a": 0.5}, b"raw")
    assert policy_storage.content_hash(*parts) == pipeline_storage.content_hash(*parts)
    assert policy_storage.episode_id("sim", 7) == pipeline_storage.episode_id("sim", 7)


def test_generation_spec_dumps_like_sim_spec():
    kw = {"tasks": ["approach"], "episodes_per_variant": 2, "seed": 3, "cameras": [],
          "image_size": 64, "options": {"retry_rate": 0.1}}
    assert GenerationSpec(**kw).model_dump(mode="json") == SimSpec(**kw).model_dump(mode="json")
    assert GenerationSpec().model_dump(mode="json") == SimSpec().model_dump(mode="json")


def test_policy_atomic_json_roundtrip(tmp_path):
    p = policy_storage.write_json({"x": 1}, tmp_path / "a" / "b.json")
    assert p.read_text() == pipeline_storage.write_json({"x": 1}, tmp_path / "c.json").read_text()
    assert [q.name for q in p.parent.iterdir()] == ["b.json"]
