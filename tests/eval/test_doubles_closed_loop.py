"""The real closed-loop evaluation (ManiSkill envs, subgoal detectors, the field-map
adapter) against policy test doubles that replay the suite's scripted demo controller."""

from __future__ import annotations

import polars as pl
import pytest

from finevla_pipeline.assets.evaluate import sim_adapter
from finevla_pipeline.config import load_preset
from finevla_policy.eval import EvalConfig
from finevla_policy.eval.doubles import (
    AlwaysVariantBPolicyDouble,
    InstructionBlindPolicyDouble,
    ScriptedPolicyDouble,
)
from finevla_policy.eval.runner import plan_trials, run_trials
from finevla_policy.eval.stats import summarize

pytestmark = [pytest.mark.sim, pytest.mark.slow]
ADAPTER = sim_adapter(load_preset("maniskill_panda_eef"))
CFG = EvalConfig(exec_steps=8, modes=("fg",))


def _run(double, tasks, episodes=1, workers=1, cfg=CFG):
    return run_trials(double, ADAPTER, plan_trials(tasks, episodes, cfg=cfg), cfg,
                      workers=workers, progress=False)


def test_scripted_double_follows_and_succeeds_everywhere():
    t = _run(ScriptedPolicyDouble, ["color", "rotate"], workers=2)
    assert t.height == 4 and (t["error"] == "").all()
    assert t["followed"].all() and t["success_end"].all() and t["success_once"].all()
    assert (t["credit"] == 1.0).all() and t["critical_done"].all()
    (g,) = summarize(t)["groups"]
    assert g["S_mean"] == 1.0 and g["score_id"] == 1.0
    # steps are bounded: the rollout stopped once the success had settled
    assert (t["steps"] < 200).all()


def test_blind_double_has_zero_steerability_and_b_double_never_follows_a():
    blind = _run(InstructionBlindPolicyDouble, ["color"], episodes=2)
    (g,) = summarize(blind)["groups"]
    assert g["factors"]["colour"]["S"] == 0.0
    per_scene = blind.group_by("episode").agg(pl.col("followed").sum().alias("blind_follow"))
    assert (per_scene["blind_follow"] == 1).all()  # it did one of the two in every scene
    b = _run(AlwaysVariantBPolicyDouble, ["color"])
    asked_a = b.filter(b["variant"] == "red")
    asked_b = b.filter(b["variant"] == "blue")
    assert not asked_a["followed"].any() and asked_a["reading"][0] == "blue_cube"
    assert asked_b["followed"].all() and asked_b["success_end"].all()


def test_a_trial_is_deterministic_per_seed():
    cfg = EvalConfig(exec_steps=4, modes=("fg",), max_steps=30, settle_steps=0)
    spec = plan_trials(["rotate"], 1, cfg=cfg)[:1]
    a = run_trials(ScriptedPolicyDouble, ADAPTER, spec, cfg, progress=False)
    b = run_trials(ScriptedPolicyDouble, ADAPTER, spec, cfg, progress=False)
    cols = ["steps", "credit", "followed", "reading", "subgoals"]
    assert a.select(cols).equals(b.select(cols)) and a["steps"][0] == 30


def test_every_trial_starts_from_a_rebuilt_scene():
    # a reused env is reset with reconfigure, so no contact or solver cache of the trial
    # before reaches the next one (with the 30-demo OFT checkpoint, one Rotate trial read
    # 15.4 deg alone and 14.2 deg after another scene's trial in the same worker, before)
    from finevla_policy.eval.rollout import run_trial
    from finevla_policy.sim.envs import make_env

    cfg = EvalConfig(exec_steps=8, modes=("fg",), max_steps=16, settle_steps=0)
    spec = plan_trials(["rotate"], 1, cfg=cfg)[0]
    env = make_env(spec.task)
    try:
        scenes = [env.unwrapped.scene]
        for _ in range(2):
            run_trial(env, ScriptedPolicyDouble(), ADAPTER, spec, cfg)
            scenes.append(env.unwrapped.scene)
        assert scenes[1] is not scenes[0] and scenes[2] is not scenes[1]
    finally:
        env.close()
