"""Trial plans: paired scenes, eval scenes apart from the training demos' scenes, both
instruction modes, guidance weights side by side, the OOD variant outside every pair."""

from __future__ import annotations

import pytest

from finevla_policy.eval import EvalConfig
from finevla_policy.eval.runner import plan_trials
from finevla_policy.sim.dataset import scene_seed
from finevla_policy.sim.tasks import TASKS, get_task


def test_paired_scenes_modes_and_guidance():
    cfg = EvalConfig(guidance=(1.0, 3.0))
    specs = plan_trials(["color", "arm"], 3, seed=0, cfg=cfg)
    assert len(specs) == 3 * (2 + 3) * 2 * 2
    for key in ("color", "arm"):
        task = get_task(key)
        for e in range(3):
            seeds = {s.scene_seed for s in specs if s.task == task.env_id and s.episode == e}
            assert len(seeds) == 1  # every variant, mode and weight: the same scene
    ti = [t.env_id for t in TASKS].index("FineVLA-Color-v1")
    train_seeds = {scene_seed(s, ti, e) for s in range(5) for e in range(100)}
    assert not train_seeds & {s.scene_seed for s in specs}
    raw = [s for s in specs if s.mode == "raw"]
    assert {s.instruction for s in raw if s.task == "FineVLA-Color-v1"} == {
        "Put a cube in the green zone."}
    assert {s.guidance for s in specs} == {1.0, 3.0}
    ood = [s for s in specs if s.ood]
    assert ood and all(s.pair is None and s.variant == "left_to_right_zone" for s in ood)
    assert {s.pair for s in specs if s.task == "FineVLA-Arm-v1" and not s.ood} == {
        ("left", "right")}
    assert len({s.trial_id for s in specs}) == len(specs)


def test_eval_config_says_what_is_wrong():
    with pytest.raises(ValueError, match="exec_steps must be >= 1, got 0"):
        EvalConfig(exec_steps=0)
    with pytest.raises(ValueError, match="modes: expected 'fg' and/or 'raw'"):
        EvalConfig(modes=("fine",))


def test_fg_prompts_replace_the_template_and_cycle_over_scenes():
    prompts = {("FineVLA-Color-v1", "red"): ["red text one", "red text two"]}
    specs = plan_trials(["color"], 3, cfg=EvalConfig(modes=("fg", "raw")), fg_prompts=prompts)
    red = {s.episode: s.instruction for s in specs if s.variant == "red" and s.mode == "fg"}
    assert red == {0: "red text one", 1: "red text two", 2: "red text one"}
    blue = get_task("color").variants[1]
    assert {s.instruction for s in specs if s.variant == "blue" and s.mode == "fg"} == {
        blue.fg_instruction}  # no prompt for blue: the suite's template
    assert {s.instruction for s in specs if s.mode == "raw"} == {"Put a cube in the green zone."}


def test_fg_prompts_come_from_the_verified_fg_of_each_variant(tmp_path):
    import polars as pl

    from finevla_pipeline.assets.evaluate import _fg_prompts

    eps = pl.DataFrame({
        "source": ["sim"] * 5 + ["other"],
        "task": ["Put a cube in the green zone."] * 4 + ["Pick up the block.", "Put a cube in the green zone."],
        "variant": ["red", "red", "red", "blue", "top", "blue"],
        "fg_instruction": ["b red", "a red", "a red", None, "top text", "not this source"],
    })
    (tmp_path / "mixtures" / "1:1").mkdir(parents=True)
    eps.write_parquet(tmp_path / "mixtures" / "1:1" / "episodes.parquet")
    got = _fg_prompts(tmp_path, "raw_only", "sim", ["FineVLA-Color-v1", "FineVLA-Approach-v1"],
                      "verified")  # no raw_only table: any mixture's (the pool is shared)
    assert got == {("FineVLA-Color-v1", "red"): ["a red", "b red"],  # most common first
                   ("FineVLA-Approach-v1", "top"): ["top text"]}
    assert _fg_prompts(tmp_path, "1:1", "sim", ["FineVLA-Color-v1"], "template") == {}
    with pytest.raises(ValueError, match="fg_prompts: expected 'verified' or 'template'"):
        _fg_prompts(tmp_path, "1:1", "sim", ["FineVLA-Color-v1"], "paper")
