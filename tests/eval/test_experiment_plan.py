"""The experiment's stage plan: sources and mixtures first, then one head's whole curve
(ends and middle of the FG:Raw curve first) before the next head; the FG set reaches the
config the mixtures read."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("run_experiment",
                                                  REPO / "scripts" / "run_experiment.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["run_experiment"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_plan_orders_one_head_at_a_time(tmp_path):
    mod = _script()
    args = mod._parser().parse_args(["--out", str(tmp_path)])
    stages = mod.plan(args, tmp_path / "data", "sim")
    kinds = [s.kind for s in stages]
    assert kinds[:8] == ["source"] + ["mixture"] * 7 and kinds[-1] == "report"
    trained = [s.partition for s in stages if s.kind == "train"]
    assert trained == [f"oft|{r}" for r in mod.RUN_ORDER] + [f"flow|{r}" for r in mod.RUN_ORDER]
    assert sorted(mod.RUN_ORDER) == sorted(mod.ALL_RATIOS)
    # the run configs are valid for the assets' config classes; training uses every core
    from finevla_pipeline.assets.evaluate import EvalRunConfig
    from finevla_pipeline.assets.train import TrainRunConfig

    for s in stages:
        if s.kind in ("train", "evaluate"):
            op = "policy_checkpoints" if s.kind == "train" else "policy_evaluations"
            conf = (TrainRunConfig if s.kind == "train" else EvalRunConfig)(
                **s.run_config["ops"][op]["config"])
            if s.kind == "train":
                assert conf.threads == (os.cpu_count() or 1)
    # every training stage is followed by the evaluation of the same checkpoint
    for i, s in enumerate(stages):
        if s.kind == "train":
            assert stages[i + 1].kind == "evaluate" and stages[i + 1].partition == s.partition


def test_run_order_keeps_unlisted_ratios_and_the_fg_set_reaches_the_config(tmp_path):
    mod = _script()
    assert mod.run_order(["1:2", "3:1", "raw_only"]) == ["raw_only", "1:2", "3:1"]
    for fg_set in ("verified", "representatives"):
        args = mod._parser().parse_args(["--out", str(tmp_path / fg_set), "--fg-set", fg_set])
        cfg = yaml.safe_load(mod.write_config(args).read_text())
        assert cfg["train"]["fg_set"] == fg_set
    assert mod._parser().parse_args([]).fg_set == "verified"


def test_seeds_reach_the_config_and_every_run_marks_its_stage(tmp_path):
    mod = _script()
    args = mod._parser().parse_args(["--out", str(tmp_path), "--ratios", "fg_only",
                                     "--heads", "flow", "--seeds", "0,1,2"])
    cfg = yaml.safe_load(mod.write_config(args).read_text())
    assert cfg["train"]["seeds"] == [0, 1, 2]
    root = tmp_path / "data"
    train, ev = (next(s for s in mod.plan(args, root, "sim") if s.kind == k)
                 for k in ("train", "evaluate"))
    assert train.outputs == (root / "policies/fg_only/flow", root / "policies/fg_only/seeds/1/flow",
                             root / "policies/fg_only/seeds/2/flow")
    assert ev.outputs[-1] == root / "eval/fg_only/seeds/2/flow/summary.json"
    for p in ev.outputs[:2]:  # two of three evaluations written: the stage is not done
        p.parent.mkdir(parents=True)
        p.write_text("{}")
    assert not mod.is_done(ev)
    ev.outputs[2].parent.mkdir(parents=True)
    ev.outputs[2].write_text("{}")
    assert mod.is_done(ev)
    one = mod._parser().parse_args(["--out", str(tmp_path / "one")])
    assert "seeds" not in yaml.safe_load(mod.write_config(one).read_text())["train"]
    assert all(len(s.outputs) <= 1 for s in mod.plan(one, root, "sim"))
