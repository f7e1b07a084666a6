#!/usr/bin/env python3
"""The FG:Raw experiment (``make experiment``): a larger sim source, the sweep of ratios x
heads (train + closed-loop evaluation of each checkpoint) and the pipeline report.

Every stage is a Dagster materialization recorded in ``$DAGSTER_HOME`` (default
``<out>/dagster_home``): in this process through ``dagster.materialize`` (default), or one
``dagster asset materialize`` command per stage with ``--cli``. Resumable: a stage whose
output is complete is skipped, an interrupted training resumes from its checkpoint. Prints
progress with an ETA and writes ``<data root>/experiment.json`` (wall time, per-stage
seconds) that the report shows.

    scripts/run_experiment.py --out /tmp/finevla_experiment              # the full sweep
    scripts/run_experiment.py --out DIR --preset smoke --ratios raw_only,fg_only \\
        --episodes-per-variant 3 --eval-episodes 1 --tasks color,rotate    # the CI chain
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ALL_RATIOS = ("raw_only", "1:4", "1:2", "1:1", "2:1", "4:1", "fg_only")
# training / evaluation order: the two ends and the middle first, so an interrupted sweep
# already has the comparison the targets are about; then the rest of the curve
RUN_ORDER = ("raw_only", "fg_only", "1:1", "1:4", "4:1", "1:2", "2:1")
SINGLE_TASKS = ("color", "approach", "rotate", "stack", "pose")
EVAL_PRESETS = {"smoke": {"episodes": 1, "videos": 1, "max_steps": 80},
                "cpu": {"episodes": 10, "videos": 2}, "paper": {"episodes": 25, "videos": 4}}


@dataclass
class Stage:
    kind: str  # source | mixture | train | evaluate | report
    select: str  # asset name; "*name" = the asset and everything upstream of it
    partition: str | None
    done: Path | None  # the output that marks the stage complete (None: always run)
    run_config: dict = field(default_factory=dict)
    also_done: tuple[Path, ...] = ()  # the same output of every further trainer seed

    @property
    def outputs(self) -> tuple[Path, ...]:
        return () if self.done is None else (self.done, *self.also_done)

    @property
    def label(self) -> str:
        return f"{self.kind} {self.partition or ''}".strip()


def write_config(args: argparse.Namespace) -> Path:
    import yaml

    out = Path(args.out).resolve()
    bimanual = args.source == "bimanual"
    tasks = ["arm"] if bimanual else args.tasks
    src = {"name": "sim_bimanual" if bimanual else "sim", "format": "maniskill",
           "preset": "maniskill_two_panda_eef" if bimanual else "maniskill_panda_eef",
           "sim": {"tasks": tasks, "episodes_per_variant": args.episodes_per_variant,
                   "seed": args.seed, "cameras": ["base_camera"], "image_size": 64}}
    cfg = {"data_root": str(out / "data"), "sources": [src],
           "train": {"sources": [src["name"]], "ratios": list(args.ratios), "seed": args.seed,
                     "fg_set": args.fg_set}}
    if args.seeds:
        cfg["train"]["seeds"] = list(args.seeds)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "finevla.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def _trained(ckpt: Path) -> Path | None:
    """config.json when the checkpoint finished its schedule (else None: train / resume)."""
    p = ckpt / "config.json"
    if not p.is_file() or not (ckpt / "model.safetensors").is_file():
        return None
    c = json.loads(p.read_text())
    return p if c.get("step") == c.get("train", {}).get("steps") else None


def plan(args: argparse.Namespace, root: Path, source: str) -> list[Stage]:
    ev = {**EVAL_PRESETS[args.preset], "workers": args.workers}
    if args.eval_episodes:
        ev["episodes"] = args.eval_episodes
    if args.eval_max_steps:
        ev["max_steps"] = args.eval_max_steps
    if args.videos >= 0:
        ev["videos"] = args.videos
    stages = [Stage("source", "*verified_annotations", source,
                    root / "verified" / f"{source}.parquet")]
    stages += [Stage("mixture", "training_mixtures", r, root / "mixtures" / r / "manifest.parquet")
               for r in args.ratios]
    from finevla_pipeline.train_data import replicate_dirs

    seeds = list(args.seeds) or [args.seed]
    for h in args.heads:  # one head's whole curve before the next head's
        for r in run_order(args.ratios):
            pk = f"{h}|{r}"
            ckpts = [d for _, d in replicate_dirs(root / "policies", r, h, seeds)]
            evals = [d / "summary.json" for _, d in replicate_dirs(root / "eval", r, h, seeds)]
            stages.append(Stage("train", "policy_checkpoints", pk, ckpts[0],
                                {"ops": {"policy_checkpoints": {"config": {
                                    "preset": args.preset, "resume": True,
                                    "steps": args.train_steps,
                                    "threads": args.threads or os.cpu_count() or 1}}}},
                                tuple(ckpts[1:])))
            stages.append(Stage("evaluate", "policy_evaluations", pk, evals[0],
                                {"ops": {"policy_evaluations": {"config": ev}}},
                                tuple(evals[1:])))
    stages.append(Stage("report", "pipeline_report", None, None))
    return stages


def run_order(ratios: list[str]) -> list[str]:
    """``ratios`` in RUN_ORDER (ratios outside it keep their order, after it)."""
    return ([r for r in RUN_ORDER if r in ratios]
            + [r for r in ratios if r not in RUN_ORDER])


def is_done(stage: Stage) -> bool:
    if stage.done is None:
        return False
    if stage.kind == "train":
        return all(_trained(p) is not None for p in stage.outputs)
    return all(p.exists() for p in stage.outputs)


def run_cli(stage: Stage) -> None:
    dagster = str(Path(sys.executable).with_name("dagster"))
    cmd = [dagster, "asset", "materialize", "-m", "finevla_pipeline.definitions",
           "--select", stage.select]
    if stage.partition:
        cmd += ["--partition", stage.partition]
    if stage.run_config:
        cmd += ["--config-json", json.dumps(stage.run_config)]
    subprocess.run(cmd, check=True)


def run_in_process(stage: Stage) -> None:
    import dagster as dg

    from finevla_pipeline.definitions import defs

    name = stage.select.lstrip("*")
    sel = dg.AssetSelection.assets(name)
    if stage.select.startswith("*"):
        sel = sel.upstream()
    graph = defs.resolve_asset_graph()
    assets = [graph.assets_def_for_key(k) for k in graph.get_all_asset_keys()
              if graph.has(k) and graph.get(k).is_materializable]
    res = dg.materialize(list({id(a): a for a in assets}.values()), selection=sel,
                         partition_key=stage.partition, run_config=stage.run_config or None,
                         instance=dg.DagsterInstance.get(),
                         raise_on_error=True)
    if not res.success:
        raise RuntimeError(f"stage {stage.label} failed")


def _eta(times: dict[str, list[float]], todo: list[Stage]) -> str:
    known = [t for v in times.values() for t in v]
    if not known:
        return "ETA: after the first stage"
    mean = sum(known) / len(known)
    left = sum((sum(times[s.kind]) / len(times[s.kind])) if times.get(s.kind) else mean
               for s in todo)
    return f"ETA {left / 60:.1f} min"


def execute(stages: list[Stage], cli: bool, root: Path) -> dict:
    path = root / "experiment.json"
    prev = json.loads(path.read_text()) if path.is_file() else {}
    before = {s["stage"]: s for s in prev.get("stages", [])}  # keep a resumed run's times
    t0, times, log = time.perf_counter() - prev.get("wall_seconds", 0.0), {}, []
    for i, st in enumerate(stages):
        head = f"[{i + 1}/{len(stages)}] {st.label}"
        if is_done(st):
            print(f"{head}: done already, skipped", flush=True)
            log.append({**before.get(st.label, {}), "stage": st.label, "skipped": True})
            continue
        print(f"{head}: running ({_eta(times, [s for s in stages[i:] if not is_done(s)])})",
              flush=True)
        ts = time.perf_counter()
        (run_cli if cli else run_in_process)(st)
        sec = time.perf_counter() - ts
        times.setdefault(st.kind, []).append(sec)
        log.append({"stage": st.label, "seconds": round(sec, 1)})
        print(f"{head}: {sec:.1f}s", flush=True)
        _write_log(root, t0, log)
    return _write_log(root, t0, log)


def _write_log(root: Path, t0: float, log: list[dict]) -> dict:
    from finevla_pipeline.storage import write_json

    data = {"wall_seconds": round(time.perf_counter() - t0, 1), "stages": log,
            "argv": sys.argv[1:]}
    write_json(data, root / "experiment.json")
    return data


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="/tmp/finevla_experiment", help="config, data, instance")
    p.add_argument("--preset", default="cpu", choices=sorted(EVAL_PRESETS))
    p.add_argument("--ratios", type=lambda s: s.split(","), default=list(ALL_RATIOS))
    p.add_argument("--heads", type=lambda s: s.split(","), default=["oft", "flow"])
    p.add_argument("--source", choices=["single", "bimanual"], default="single",
                   help="single: colour/approach/rotate/stack/pose; bimanual: arm + OOD")
    p.add_argument("--tasks", type=lambda s: s.split(","), default=list(SINGLE_TASKS))
    p.add_argument("--episodes-per-variant", type=int, default=30)
    p.add_argument("--fg-set", choices=["verified", "representatives"], default="verified",
                   help="FG labels to train on: verified = representatives + propagated "
                   "members (default here: representatives alone leave fg_only with under "
                   "half the demos), representatives = the paper's FG dataset")
    p.add_argument("--eval-episodes", type=int, default=0, help="0: the preset's")
    p.add_argument("--train-steps", type=int, default=0, help="0: the preset's")
    p.add_argument("--eval-max-steps", type=int, default=0, help="0: the preset's / task's")
    p.add_argument("--videos", type=int, default=-1, help="rollout videos per checkpoint "
                   "(-1: the preset's)")
    p.add_argument("--workers", type=int, default=0, help="eval processes (0: every core)")
    p.add_argument("--threads", type=int, default=0, help="torch threads per training "
                   "(0: every core; the Makefile's OMP_NUM_THREADS=1 would otherwise leave "
                   "half of a 2-core machine idle)")
    p.add_argument("--seed", type=int, default=0, help="mixture draws and sim source")
    p.add_argument("--seeds", type=lambda s: [int(x) for x in s.split(",")], default=[],
                   help="trainer seeds per (ratio, head), e.g. 0,1,2: training-run "
                   "replicates on the same mixture, evaluated on the same scenes; the report's "
                   "curve intervals then cover the training run too (default: --seed)")
    p.add_argument("--cli", action="store_true", help="one `dagster asset materialize` per stage")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cfg_path = write_config(args)
    os.environ["FINEVLA_CONFIG"] = str(cfg_path)
    os.environ.setdefault("DAGSTER_HOME", str(cfg_path.parent / "dagster_home"))
    from finevla_pipeline.config import load_config
    from finevla_pipeline.instance import ensure_dagster_home

    ensure_dagster_home()
    cfg = load_config(cfg_path)
    stages = plan(args, cfg.root, cfg.sources[0].name)
    summary = execute(stages, args.cli, cfg.root)
    print(f"\nwall time {summary['wall_seconds'] / 60:.1f} min; report: "
          f"{cfg.root / 'report' / 'index.html'} (`FINEVLA_CONFIG={cfg_path} finevla report "
          "open`)")
    _print_findings(cfg.root / "report" / "report.json")
    return 0


def _print_findings(path: Path) -> None:
    if not path.is_file():
        return
    rep = json.loads(path.read_text())
    for s in rep.get("shapes", []):
        print(" -", s)
    for t in rep.get("targets", []):
        print(f" - [{t['head']}] {t['target']}: {t['value']} -> {'met' if t['passed'] else 'MISSED'}")


if __name__ == "__main__":
    sys.exit(main())
