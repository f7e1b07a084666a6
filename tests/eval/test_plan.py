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
