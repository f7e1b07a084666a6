"""The task catalogue and the presets match what the recorder writes (no SAPIEN needed)."""

from __future__ import annotations

import pytest

from finevla_pipeline.config import SimSpec, load_preset
from finevla_policy.sim.tasks import TASKS, get_task, select_tasks

FACTOR_WORDS = {"colour": ["red", "blue"], "approach": ["above", "side", "left", "top"],
                "rotation": ["clockwise", "counter"], "arm": ["left", "right", "arm"],
                "pose": ["upright", "lying", "stand", "flat", "end"]}


def test_ids_and_variants_are_unique():
    ids = [t.env_id for t in TASKS]
    assert len(set(ids)) == len(ids) and all(i.startswith("FineVLA-") for i in ids)
    for t in TASKS:
        names = [v.name for v in t.variants]
        assert len(names) >= 2 and len(set(names)) == len(names), t.env_id
        assert len({v.fg_instruction for v in t.variants}) == len(names)


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_raw_instruction_does_not_name_the_factor(task):
    raw = task.raw_instruction.lower()
    for v in task.variants:
        for word in FACTOR_WORDS.get(v.factor, []):
            assert word not in raw, (task.env_id, word)


def test_lookup_and_selection():
    assert get_task("color") is get_task("FineVLA-Color-v1")
    with pytest.raises(KeyError, match="unknown sim task 'nope'"):
        get_task("nope")
    assert all(not t.bimanual for t in select_tasks([]))
    assert [t.name for t in select_tasks(["arm"])] == ["arm"]
    assert any(v.ood for v in get_task("arm").variants)


def test_mixing_one_and_two_arm_tasks_is_refused():
    from finevla_policy.sim.dataset import plan_episodes

    with pytest.raises(ValueError, match="mix one- and two-arm tasks"):
        plan_episodes(SimSpec(tasks=["color", "arm"], episodes_per_variant=1))


def test_paired_variants_share_scene_seeds():
    from finevla_policy.sim.dataset import plan_episodes

    plans = plan_episodes(SimSpec(tasks=["rotate"], episodes_per_variant=3, seed=1))
    by_seed: dict[int, set[str]] = {}
    for p in plans:
        by_seed.setdefault(p.scene_seed, set()).add(p.variant.name)
    assert len(by_seed) == 3 and all(v == {"cw", "ccw"} for v in by_seed.values())


@pytest.mark.parametrize("preset,bimanual", [("maniskill_panda_eef", False),
                                             ("maniskill_two_panda_eef", True)])
def test_presets_match_recorded_layout(preset, bimanual):
    from finevla_policy.sim import recording

    fm = load_preset(preset)
    feats = recording.features(bimanual, [], 128)
    n_state = feats["observation.state"]["shape"][0]
    n_action = feats["action"]["shape"][0]
    names_s, names_a = feats["observation.state"]["names"], feats["action"]["names"]
    assert max(s.state.stop for s in fm.slices) == n_state
    assert max(s.action.stop for s in fm.slices if s.action) == n_action
    for s in fm.slices:
        if s.kind == "eef":
            assert names_s[s.state.start].endswith("tcp_x") and names_s[s.state.stop - 1].endswith("tcp_qw")
            assert names_a[s.action.start].endswith("tcp_x") and names_a[s.action.stop - 1].endswith("tcp_qw")
        if s.kind == "gripper":
            assert names_s[s.state.start].endswith("gripper")
    assert sorted(fm.arms) == (["left", "right"] if bimanual else ["main"])
