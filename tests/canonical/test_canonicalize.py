"""Canonicalization of every state/action tag (SPEC §1), its inverse encoders and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from finevla_pipeline.canonical.canonicalize import (
    CanonicalizationError,
    build_transforms,
    canonicalize_episode,
    decode_action,
    decode_state,
    derived_forms,
    encode_action,
    encode_episode,
    encode_state,
)
from finevla_pipeline.config import (
    ACTION_TAGS,
    ROT_WIDTH,
    STATE_TAGS,
    FieldMap,
    SliceSpec,
    load_preset,
)

PROPERTY = settings(max_examples=60, deadline=None)
CONVENTIONS = ("xyz", "XYZ", "zyx", "ZXY", "zxz")
FRAMES = ("world", "local")
EEF_STATE_TAGS = tuple(t for t in STATE_TAGS if t != "abs_joint")
EEF_ACTION_TAGS = tuple(t for t in ACTION_TAGS if not t.endswith("_joint"))
JOINT_ACTION_TAGS = ("abs_joint", "delta_joint", "rel_joint")
S = np.sqrt(0.5)
TOL = 1e-6


# -- helpers ------------------------------------------------------------------------------


def width(tag: str) -> int:
    return 3 + ROT_WIDTH[tag.split("_")[1]]


def eef_spec(state_tag: str, action_tag: str, conv: str = "xyz", frame: str = "world",
             name: str = "eef") -> SliceSpec:
    return SliceSpec(name=name, kind="eef", euler_convention=conv, delta_frame=frame,
                     state={"start": 0, "stop": width(state_tag), "tag": state_tag},
                     action={"start": 0, "stop": width(action_tag), "tag": action_tag})


def joint_spec(action_tag: str, n: int, kind: str = "joint", **kw: float) -> SliceSpec:
    return SliceSpec(name=kind, kind=kind, state={"start": 0, "stop": n, "tag": "abs_joint"},
                     action={"start": 0, "stop": n, "tag": action_tag}, **kw)


def random_poses(rng: np.random.Generator, t: int) -> np.ndarray:
    """Canonical ``(T, 7)`` poses: position in [-1, 1] m, uniform random rotation, w >= 0."""
    q = Rotation.random(t, random_state=rng).as_quat().reshape(t, 4)
    q[q[:, 3] < 0] *= -1
    return np.concatenate([rng.uniform(-1, 1, (t, 3)), q], axis=1)


def assert_same_pose(a: np.ndarray, b: np.ndarray, tol: float = TOL) -> None:
    """Same canonical poses; at w ~ 0 both quaternion signs are canonical."""
    assert a.shape == b.shape
    assert np.abs(a[:, :3] - b[:, :3]).max() < tol
    qa, qb = a[:, 3:], b[:, 3:]
    exact = np.abs(qa - qb).max(axis=1)
    either = np.minimum(exact, np.abs(qa + qb).max(axis=1))
    assert np.all(np.where(np.abs(qa[:, 3]) < tol, either, exact) < tol), (a, b)


def assert_canonical_pose(p: np.ndarray) -> None:
    assert np.allclose(np.linalg.norm(p[:, 3:], axis=1), 1.0, atol=1e-12)
    assert np.all(p[:, 6] >= 0)  # qw


seeds = st.integers(0, 2**32 - 1)
lengths = st.integers(1, 10)


# -- property: every tag round-trips -------------------------------------------------------


@PROPERTY
@given(seed=seeds, t=lengths, state_tag=st.sampled_from(EEF_STATE_TAGS),
       action_tag=st.sampled_from(EEF_ACTION_TAGS), conv=st.sampled_from(CONVENTIONS),
       frame=st.sampled_from(FRAMES))
def test_eef_tags_round_trip(seed: int, t: int, state_tag: str, action_tag: str, conv: str,
                             frame: str) -> None:
    rng = np.random.default_rng(seed)
    states, targets = random_poses(rng, t), random_poses(rng, t)
    spec = eef_spec(state_tag, action_tag, conv, frame)
    raw_s = encode_state(states, spec)
    raw_a = encode_action(targets, states, spec)
    assert raw_s.shape == (t, width(state_tag)) and raw_a.shape == (t, width(action_tag))
    got_s, got_a = decode_state(raw_s, spec), decode_action(raw_a, raw_s, spec)
    assert_same_pose(got_s, states)
    assert_same_pose(got_a, targets)
    assert_canonical_pose(got_s)
    assert_canonical_pose(got_a)


@PROPERTY
@given(seed=seeds, t=lengths, n=st.integers(1, 8), tag=st.sampled_from(JOINT_ACTION_TAGS))
def test_joint_tags_round_trip(seed: int, t: int, n: int, tag: str) -> None:
    rng = np.random.default_rng(seed)
    states, targets = rng.uniform(-3, 3, (t, n)), rng.uniform(-3, 3, (t, n))
    spec = joint_spec(tag, n)
    raw_a = encode_action(targets, states, spec)
    assert np.abs(decode_state(encode_state(states, spec), spec) - states).max() < TOL
    assert np.abs(decode_action(raw_a, states, spec) - targets).max() < TOL


@PROPERTY
@given(seed=seeds, t=lengths, n=st.integers(1, 6), tag=st.sampled_from(JOINT_ACTION_TAGS),
       ends=st.sampled_from([(0.0, 1.0), (1.0, 0.0), (0.04, 0.0), (-1.0, 1.0)]))
def test_gripper_tags_round_trip(seed: int, t: int, n: int, tag: str,
                                 ends: tuple[float, float]) -> None:
    rng = np.random.default_rng(seed)
    states, targets = rng.uniform(0, 1, (t, n)), rng.uniform(0, 1, (t, n))
    spec = joint_spec(tag, n, "gripper", gripper_open=ends[0], gripper_closed=ends[1])
    raw_s, raw_a = encode_state(states, spec), encode_action(targets, states, spec)
    assert np.abs(decode_state(raw_s, spec) - states).max() < TOL
    assert np.abs(decode_action(raw_a, raw_s, spec) - targets).max() < TOL


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("action_tag", ACTION_TAGS)
def test_every_action_tag_round_trips(action_tag: str, frame: str) -> None:
    """All 15 action tags (x 4 EEF state tags for EEF ones), deterministic coverage."""
    rng = np.random.default_rng(7)
    if action_tag.endswith("_joint"):
        states, targets = rng.uniform(-2, 2, (9, 5)), rng.uniform(-2, 2, (9, 5))
        spec = joint_spec(action_tag, 5)
        got = decode_action(encode_action(targets, states, spec), states, spec)
        assert np.abs(got - targets).max() < TOL
        return
    for state_tag in EEF_STATE_TAGS:
        for conv in CONVENTIONS:
            states, targets = random_poses(rng, 9), random_poses(rng, 9)
            spec = eef_spec(state_tag, action_tag, conv, frame)
            raw_s = encode_state(states, spec)
            got = decode_action(encode_action(targets, states, spec), raw_s, spec)
            assert_same_pose(got, targets)


@pytest.mark.parametrize("preset", ["aloha_14", "bridge_eef_delta_euler", "droid_eef_abs",
                                    "g1_inspire_26", "maniskill_panda_eef",
                                    "maniskill_two_panda_eef"])
def test_presets_round_trip_through_episode_vectors(preset: str) -> None:
    fm = load_preset(preset)
    rng = np.random.default_rng(3)
    state, action = {}, {}
    for s in fm.slices:
        w = 7 if s.kind == "eef" else (s.state or s.action).width  # type: ignore[union-attr]
        make = {"eef": lambda w=w: random_poses(rng, 12),
                "gripper": lambda w=w: rng.uniform(0, 1, (12, w)),
                "joint": lambda w=w: rng.uniform(-2, 2, (12, w))}[s.kind]
        if s.state is not None:
            state[s.name] = make()
        if s.action is not None:
            action[s.name] = make()
    vectors = encode_episode(state, action, fm)
    ep = canonicalize_episode(vectors, fm, episode_id=f"{preset}/0")
    assert ep.length == 12 and set(ep.state) == set(state) and set(ep.action) == set(action)
    for got_by_name, want_by_name in ((ep.state, state), (ep.action, action)):
        for name, want in want_by_name.items():
            if ep.kinds[name] == "eef":
                assert_same_pose(got_by_name[name], want)
            else:
                assert np.abs(got_by_name[name] - want).max() < TOL


# -- closed-form checks ---------------------------------------------------------------------


def rz90() -> np.ndarray:
    return np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])


def rx90() -> np.ndarray:
    return np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def test_yaw_delta_composes_to_expected_quaternion() -> None:
    """Identity pose + a 90° yaw delta -> quaternion (0, 0, sin 45°, cos 45°)."""
    spec = eef_spec("abs_quat", "delta_euler")
    raw_s = np.array([[0.1, 0.2, 0.3, 0, 0, 0, 1.0]])
    raw_a = np.array([[0.01, -0.02, 0.5, 0.0, 0.0, np.pi / 2]])
    got = decode_action(raw_a, raw_s, spec)
    assert np.allclose(got, [[0.11, 0.18, 0.8, 0, 0, S, S]], atol=1e-12)


def test_world_and_local_delta_frames_differ_as_expected() -> None:
    """State rotated 90° about x; a 90° yaw delta: world = Rz·Rx, local = Rx·Rz."""
    state_q = Rotation.from_matrix(rx90()).as_quat()
    raw_s = np.array([[0.0, 0, 0, *state_q]])
    raw_a = np.array([[0.0, 0, 0, 0, 0, np.pi / 2]])
    out = {}
    for frame in FRAMES:
        got = decode_action(raw_a, raw_s, eef_spec("abs_quat", "delta_rotvec", frame=frame))
        assert_canonical_pose(got)
        out[frame] = Rotation.from_quat(got[:, 3:]).as_matrix()[0]
    assert np.allclose(out["world"], rz90() @ rx90(), atol=1e-12)
    assert np.allclose(out["local"], rx90() @ rz90(), atol=1e-12)
    assert not np.allclose(out["world"], out["local"], atol=1e-3)


def test_rel_eef_is_relative_to_first_frame() -> None:
    spec = eef_spec("abs_rotvec", "rel_rotvec")
    raw_s = np.array([[1.0, 0, 0, 0, 0, np.pi / 2], [5.0, 5, 5, 0.3, 0.2, 0.1]])
    raw_a = np.array([[0.0, 1, 0, 0, 0, 0], [0.0, 0, 1, 0, 0, np.pi / 2]])
    got = decode_action(raw_a, raw_s, spec)
    assert np.allclose(got[:, :3], [[1, 1, 0], [1, 0, 1]])
    assert np.allclose(got[0, 3:], [0, 0, S, S])  # identity offset keeps s[0]'s 90° yaw
    assert np.allclose(got[1, 3:], [0, 0, 1, 0])  # 90° + 90° yaw about z = 180°


def test_joint_delta_and_rel_closed_form() -> None:
    s = np.array([[0.0, 1.0], [0.5, 1.5], [1.0, 2.0]])
    a = np.array([[0.5, 0.5], [0.5, 0.5], [-1.0, 0.0]])
    assert np.allclose(decode_action(a, s, joint_spec("delta_joint", 2)),
                       [[0.5, 1.5], [1.0, 2.0], [0.0, 2.0]])
    assert np.allclose(decode_action(a, s, joint_spec("rel_joint", 2)),
                       [[0.5, 1.5], [0.5, 1.5], [-1.0, 1.0]])


def test_action_row_t_is_target_for_state_t_plus_1() -> None:
    """A delta-encoded trajectory that reaches each next state decodes to s[t+1]."""
    rng = np.random.default_rng(0)
    poses = random_poses(rng, 11)
    for frame in FRAMES:
        spec = eef_spec("abs_wxyz", "delta_quat", frame=frame)
        raw_a = encode_action(poses[1:], poses[:-1], spec)
        got = decode_action(raw_a, encode_state(poses[:-1], spec), spec)
        assert_same_pose(got, poses[1:])


def test_gripper_mapping() -> None:
    spec = joint_spec("abs_joint", 1, "gripper", gripper_open=1.0, gripper_closed=0.0)
    raw = np.array([[1.0], [0.0], [0.25], [1.5], [-0.2]])
    assert np.allclose(decode_state(raw, spec)[:, 0], [0, 1, 0.75, 0, 1])
    panda = joint_spec("delta_joint", 2, "gripper", gripper_open=0.04, gripper_closed=0.0)
    s = np.array([[0.04, 0.02]])
    assert np.allclose(decode_action(np.array([[-0.04, 0.01]]), s, panda), [[1.0, 0.25]])


def test_derived_forms_match_the_delta_and_rel_encoders() -> None:
    rng = np.random.default_rng(1)
    states, targets = random_poses(rng, 6), random_poses(rng, 6)
    for frame in FRAMES:
        forms = derived_forms(targets, states, "eef", delta_frame=frame)
        for tag, form in (("delta_quat", forms.delta), ("rel_quat", forms.rel)):
            want = encode_action(targets, states, eef_spec("abs_quat", tag, frame=frame))
            assert_same_pose(form, want)
    js, ja = rng.uniform(0, 1, (6, 3)), rng.uniform(0, 1, (6, 3))
    forms = derived_forms(ja, js, "joint")
    assert np.allclose(forms.delta, ja - js) and np.allclose(forms.rel, ja - js[:1])
    with pytest.raises(CanonicalizationError, match="unknown kind"):
        derived_forms(ja, js, "hand")
    with pytest.raises(CanonicalizationError, match="shape"):
        derived_forms(ja, js[:3], "joint")


# -- bad input --------------------------------------------------------------------------------


def two_slice_map(state_tag: str = "abs_quat", action_tag: str = "delta_wxyz") -> FieldMap:
    return FieldMap(slices=[
        SliceSpec(name="arm", kind="joint", state={"start": 0, "stop": 3, "tag": "abs_joint"},
                  action={"start": 0, "stop": 3, "tag": "abs_joint"}),
        SliceSpec(name="tcp", kind="eef",
                  state={"start": 3, "stop": 3 + width(state_tag), "tag": state_tag},
                  action={"start": 3, "stop": 3 + width(action_tag), "tag": action_tag}),
    ])


def good_vectors(t: int = 4) -> dict[str, np.ndarray]:
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (t, 1))
    wxyz = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
    return {"observation.state": np.concatenate([np.zeros((t, 6)), quat], axis=1),
            "action": np.concatenate([np.zeros((t, 6)), wxyz], axis=1)}


def expect_error(vectors: dict[str, np.ndarray], *parts: str, fm: FieldMap | None = None,
                 **kw: bool) -> str:
    with pytest.raises(CanonicalizationError) as info:
        canonicalize_episode(vectors, fm or two_slice_map(), episode_id="src/17", **kw)
    msg = str(info.value)
    for part in ("episode 'src/17'", *parts):
        assert part in msg, (part, msg)
    return msg


def test_good_vectors_pass() -> None:
    ep = canonicalize_episode(good_vectors(), two_slice_map(), episode_id="src/17")
    assert np.allclose(ep.action["tcp"], good_vectors()["observation.state"][:, 3:])
    assert ep.kinds == {"arm": "joint", "tcp": "eef"}


def test_width_narrower_than_field_map() -> None:
    v = good_vectors()
    v["action"] = v["action"][:, :9]
    expect_error(v, "action[3:10]", "slice 'tcp'", "expected 10", "got 9")


def test_width_wider_than_field_map() -> None:
    v = good_vectors()
    v["observation.state"] = np.concatenate([v["observation.state"], np.zeros((4, 2))], axis=1)
    expect_error(v, "observation.state[3:10]", "slice 'tcp'", "expected 10", "got 12")
    ep = canonicalize_episode(v, two_slice_map(), episode_id="src/17", allow_extra_columns=True)
    assert ep.state["tcp"].shape == (4, 7)


def test_nan_in_state_names_the_frame() -> None:
    v = good_vectors()
    v["observation.state"][2, 1] = np.nan
    expect_error(v, "observation.state[0:3]", "slice 'arm'", "state", "NaN/inf at frame 2")


def test_inf_in_action_names_the_frame() -> None:
    v = good_vectors()
    v["action"][3, 5] = np.inf
    expect_error(v, "action[3:10]", "slice 'tcp'", "action", "NaN/inf at frame 3")


def test_zero_norm_quaternion_in_state() -> None:
    v = good_vectors()
    v["observation.state"][1, 3:] = 0.0
    expect_error(v, "observation.state[3:10]", "slice 'tcp'", "zero norm at frame 1")


def test_zero_norm_quaternion_in_delta_action() -> None:
    v = good_vectors()
    v["action"][2, 6:] = 0.0
    expect_error(v, "action[3:10]", "slice 'tcp'", "delta_wxyz", "zero norm at frame 2")


def test_missing_key() -> None:
    v = good_vectors()
    del v["action"]
    expect_error(v, "missing key 'action'", "slice 'arm'", "['observation.state']")


def test_missing_custom_key() -> None:
    fm = FieldMap(slices=[SliceSpec(
        name="grip", kind="gripper",
        state={"key": "observation.state.gripper", "start": 0, "stop": 1, "tag": "abs_joint"})])
    expect_error({"observation.state": np.zeros((3, 1))},
                 "missing key 'observation.state.gripper'", "slice 'grip'", fm=fm)
    ep = canonicalize_episode({"observation.state.gripper": np.ones(3)}, fm, episode_id="a/1")
    assert ep.state["grip"].shape == (3, 1) and ep.action == {}


def test_length_mismatch_between_keys() -> None:
    v = good_vectors()
    v["action"] = v["action"][:3]
    expect_error(v, "expected 4 frames", "got 3")


def test_empty_episode() -> None:
    expect_error(good_vectors(0), "at least 1 frame")


def test_bad_euler_convention_names_the_slice() -> None:
    fm = FieldMap(slices=[eef_spec("abs_euler", "delta_euler", conv="xxz", name="wrist")])
    with pytest.raises(CanonicalizationError, match="slice 'wrist'.*'xxz'"):
        build_transforms(fm)
    with pytest.raises(CanonicalizationError, match="'xxz'"):
        canonicalize_episode({"observation.state": np.zeros((2, 6)),
                              "action": np.zeros((2, 6))}, fm, episode_id="e/0")


def test_error_is_a_value_error() -> None:
    assert issubclass(CanonicalizationError, ValueError)
