"""A data root for report tests: the tables every stage writes (documented schemas, small
hand-made content: a fixture, not a stand-in for any component), and evaluation folders
made by the real statistics (`summarize`) and media writers from hand-made trials."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl

from finevla_policy.eval.media import gif_bytes, thumbnail_bytes
from finevla_policy.eval.stats import summarize
from finevla_policy.eval.suite import factors_png

RATIOS = ("raw_only", "1:2", "fg_only")
TASKS = {"FineVLA-Color-v1": ("color", "colour", ("red", "blue")),
         "FineVLA-Rotate-v1": ("rotate", "rotation", ("cw", "ccw"))}
# what the factor detectors read (scoring.factor_reading) when a variant, or nothing, was done
READ = {"red": "red_cube", "blue": "blue_cube", "cw": "-87.5", "ccw": "92.0", None: "None"}


def _source_tables(root: Path, source: str = "sim") -> None:
    ids = [f"{source}/{i}" for i in range(6)]
    (root / "raw" / source).mkdir(parents=True)
    pl.DataFrame({"episode_id": ids, "episode_index": list(range(6)),
                  "task": ["Stack the cubes."] * 6,
                  "raw_instruction": ["Stack the cubes."] * 6}).write_parquet(
        root / "raw" / source / "index.parquet")
    (root / "canonical" / source).mkdir(parents=True)
    pl.DataFrame({"episode_id": ids, "kept": [True] * 5 + [False],
                  "reason_code": [None] * 5 + ["too_short"]}).write_parquet(
        root / "canonical" / source / "episodes.parquet")
    (root / "clusters").mkdir()
    pl.DataFrame({"episode_id": ids, "cluster": ["a", "a", "a", "b", "b", "b"],
                  "cluster_index": [0, 0, 0, 1, 1, 1],
                  "is_representative": [True, False, True, True, False, False]}
                 ).write_parquet(root / "clusters" / f"{source}.parquet")
    steps = json.dumps({"Step1": "The arm moves down to the red cube from above.",
                        "Step2": "The arm closes its gripper on the red cube and lifts it."})
    (root / "verified").mkdir()
    pl.DataFrame({"episode_id": ids[:5], "steps_json": [steps] * 5,
                  "provenance": ["verified"] * 3 + ["propagated"] * 2,
                  "decision": ["approved"] * 5,
                  "verdict_object_identity": ["pass"] * 4 + ["fail"],
                  "verdict_temporal_order": ["pass"] * 5}).write_parquet(
        root / "verified" / f"{source}.parquet")
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 2)) + np.repeat([[0, 0], [4, 0]], 3, axis=0)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    (root / "dtw" / source).mkdir(parents=True)
    np.savez(root / "dtw" / source / "stack.npz", distances=d, episode_ids=np.array(ids))
    pl.DataFrame({"task_id": ["stack"], "task": ["Stack the cubes."], "n_episodes": [6],
                  "file": ["stack.npz"]}).write_parquet(root / "dtw" / source / "index.parquet")


def _trials(follow_p: float, success_p: float, rng, episodes: int = 6) -> pl.DataFrame:
    rows = []
    for task, (name, factor, pair) in TASKS.items():
        for e in range(episodes):
            for v in pair:
                for mode in ("fg", "raw"):
                    p = follow_p if mode == "fg" else 0.5
                    f = bool(rng.uniform() < p)
                    ok = f and bool(rng.uniform() < success_p)
                    # what the detector read: the asked variant, the other one, or nothing
                    other = pair[1 - pair.index(v)]
                    reading = READ[v if f else (other if rng.uniform() < 0.5 else None)]
                    rows.append({"trial_id": f"{task}/{v}/{e}/{mode}/g1", "task": task,
                                 "task_name": name, "variant": v, "factor": factor,
                                 "ood": False, "episode": e, "scene_seed": e, "mode": mode,
                                 "guidance": 1.0, "instruction": v, "pair": "|".join(pair),
                                 "steps": 50, "seconds": 1.0, "success_end": ok,
                                 "success_once": ok, "credit": 1.0 if ok else 0.5 * f,
                                 "critical_done": f, "followed": f, "reading": reading,
                                 "subgoals": "[]", "policy_seconds": 0.1, "env_seconds": 0.9,
                                 "error": ""})
    return pl.DataFrame(rows)


def _eval_dirs(root: Path) -> None:
    rng = np.random.default_rng(1)
    frames = [np.full((32, 32, 3), 40 * i, np.uint8) for i in range(6)]
    for ratio, fp in zip(RATIOS, (0.5, 0.9, 0.8)):
        for head in ("oft", "flow"):
            out = root / "eval" / ratio / head
            (out / "media").mkdir(parents=True)
            t = _trials(fp, 0.7, rng)
            t.write_parquet(out / "trials.parquet")
            s = summarize(t)
            (out / "media" / "a.gif").write_bytes(gif_bytes(frames))
            (out / "media" / "a.png").write_bytes(thumbnail_bytes(frames))
            s["media"] = [{"trial_id": "FineVLA-Color-v1/red/0/fg/g1", "followed": True,
                           "success": True, "instruction": "Pick up the red cube.",
                           "gif": "a.gif", "png": "a.png"}]
            (out / "factors.png").write_bytes(factors_png(s))
            (out / "summary.json").write_text(json.dumps(s))


def build_data_root(root: Path) -> Path:
    _source_tables(root)
    _eval_dirs(root)
    (root / "mixtures" / "1:2").mkdir(parents=True)
    (root / "mixtures" / "1:2" / "stats.json").write_text(json.dumps(
        {"rows": 9, "episodes": 6, "fg_fraction": 1 / 3,
         "check": {"observed_fg_fraction": 0.334}}))
    (root / "bench").mkdir()
    pl.DataFrame({"model": ["facts", "chance"], "track": ["vqa", "vqa"],
                  "extraction": ["strict", "strict"], "judge": [None, None],
                  "setting": [None, None], "metric": ["target_object", "target_object"],
                  "value": [0.9, 0.25], "n": [40, 40], "correct": [36, 10],
                  "ci_low": [0.77, 0.14], "ci_high": [0.96, 0.4]}).write_parquet(
        root / "bench" / "scores.parquet")
    return root


def add_training_run(root: Path, ratio: str, head: str, seed: int, follow_p: float,
                     success_p: float) -> Path:
    """A further trainer seed's evaluation folder (``eval/<ratio>/seeds/<seed>/<head>/``,
    the layout of ``policy_evaluations`` with ``train.seeds``) from hand-made trials."""
    out = root / "eval" / ratio / "seeds" / str(seed) / head
    out.mkdir(parents=True)
    t = _trials(follow_p, success_p, np.random.default_rng(10 + seed))
    t.write_parquet(out / "trials.parquet")
    (out / "summary.json").write_text(json.dumps(summarize(t)))
    return out
