"""S among decided trials on real closed-loop trials (ManiSkill envs, the suite's detectors
and the field-map adapter) of the scripted-controller policy double: the decided rule reads
the detectors' real readings (an approach side, a turn in degrees, a pose after a lift)."""

from __future__ import annotations

import pytest

from finevla_pipeline.assets.evaluate import sim_adapter
from finevla_pipeline.config import load_preset
from finevla_policy.eval import EvalConfig
from finevla_policy.eval.doubles import ScriptedPolicyDouble
from finevla_policy.eval.runner import plan_trials, run_trials
from finevla_policy.eval.stats import summarize

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_scripted_double_is_decided_and_steerable_on_every_factor_rule():
    cfg = EvalConfig(exec_steps=8, modes=("fg",))
    adapter = sim_adapter(load_preset("maniskill_panda_eef"))
    t = run_trials(ScriptedPolicyDouble, adapter,
                   plan_trials(["approach", "rotate", "pose"], 1, cfg=cfg), cfg, workers=2,
                   progress=False)
    assert t.height == 6 and (t["error"] == "").all() and t["followed"].all()
    (g,) = summarize(t)["groups"]
    for r in g["tasks"]:
        d = r["steerability_decided"]
        assert (d["S"], d["n"], d["reason"]) == (1.0, 2, None), (r["task_name"], d)
    ci = g["S_decided_mean_ci"]
    assert (ci["mean"], ci["lo"], ci["hi"], ci["pairs"]) == (1.0, 1.0, 1.0, 3)
