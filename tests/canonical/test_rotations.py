"""Rotation codes <-> canonical xyzw quaternions (finevla_pipeline.canonical.rotations)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from finevla_pipeline.canonical.rotations import (
    RotationInputError,
    canonical_quat,
    check_euler_convention,
    from_quat_xyzw,
    quat_angle,
    to_quat_xyzw,
)

CONVENTIONS = ("xyz", "XYZ", "zyx", "ZYX", "zxz", "YXY")
CODES = ("rotvec", "quat", "wxyz", "euler")
S = np.sqrt(0.5)

PROPERTY = settings(max_examples=60, deadline=None)


def quats(max_t: int = 8) -> st.SearchStrategy[np.ndarray]:
    """Random ``(T, 4)`` quaternions of norm in [0.5, 2], any sign (not canonical)."""
    def build(raw: np.ndarray) -> np.ndarray:
        unit = raw / np.linalg.norm(raw, axis=1, keepdims=True)
        scale = 0.5 + 1.5 * np.abs(np.tanh(raw[:, :1]))
        return unit * scale

    elems = st.floats(-1.0, 1.0, allow_nan=False, width=64)
    shape = st.tuples(st.integers(1, max_t), st.just(4))
    return arrays(np.float64, shape, elements=elems).filter(
        lambda a: bool((np.linalg.norm(a, axis=1) > 1e-3).all())).map(build)


def assert_same_quat(a: np.ndarray, b: np.ndarray, tol: float = 1e-6) -> None:
    """Equal canonical quaternions; where w ~ 0 both signs are canonical, so allow either."""
    diff = np.minimum(np.abs(a - b).max(axis=1), np.abs(a + b).max(axis=1))
    near_w0 = np.abs(a[:, 3]) < tol
    exact = np.abs(a - b).max(axis=1)
    assert np.all(np.where(near_w0, diff, exact) < tol), (a, b)


@PROPERTY
@given(q=quats())
def test_canonical_quat_is_unit_with_nonnegative_w(q: np.ndarray) -> None:
    c = canonical_quat(q)
    assert np.allclose(np.linalg.norm(c, axis=1), 1.0, atol=1e-12)
    assert np.all(c[:, 3] >= 0)
    # same rotation: c is ±q/|q|
    assert np.all(quat_angle(c, q / np.linalg.norm(q, axis=1, keepdims=True)) < 1e-6)


@PROPERTY
@given(q=quats(), code=st.sampled_from(CODES), conv=st.sampled_from(CONVENTIONS))
def test_every_code_round_trips(q: np.ndarray, code: str, conv: str) -> None:
    canon = canonical_quat(q)
    values = from_quat_xyzw(q, code, conv)
    assert values.shape == (len(q), 4 if code in ("quat", "wxyz") else 3)
    assert_same_quat(to_quat_xyzw(values, code, conv), canon)


def test_canonical_quat_flips_sign_and_normalises() -> None:
    out = canonical_quat(np.array([[0.0, 0.0, 0.0, -2.0], [0.0, 0.0, 3.0, 0.0]]))
    assert np.allclose(out, [[0, 0, 0, 1], [0, 0, 1, 0]])


def test_wxyz_is_scalar_first() -> None:
    assert np.allclose(to_quat_xyzw(np.array([[1.0, 0, 0, 0]]), "wxyz"), [[0, 0, 0, 1]])
    wxyz = np.array([[S, 0.0, 0.0, S]])  # 90° about z, scalar first
    assert np.allclose(to_quat_xyzw(wxyz, "wxyz"), [[0, 0, S, S]])
    assert np.allclose(from_quat_xyzw(np.array([[0, 0, S, S]]), "wxyz"), wxyz)


def test_default_euler_is_extrinsic_roll_pitch_yaw() -> None:
    roll, pitch, yaw = 0.3, -0.4, 1.1
    cx, sx, cy, sy, cz, sz = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    from scipy.spatial.transform import Rotation

    q = to_quat_xyzw(np.array([[roll, pitch, yaw]]), "euler")
    assert np.allclose(Rotation.from_quat(q).as_matrix()[0], rz @ ry @ rx, atol=1e-12)
    # intrinsic ZYX with reversed angles is the same rotation
    q2 = to_quat_xyzw(np.array([[yaw, pitch, roll]]), "euler", "ZYX")
    assert_same_quat(q, q2)


def test_yaw_90_closed_form() -> None:
    q = to_quat_xyzw(np.array([[0.0, 0.0, np.pi / 2]]), "euler")
    assert np.allclose(q, [[0, 0, S, S]])
    assert np.allclose(to_quat_xyzw(np.array([[0.0, 0.0, np.pi / 2]]), "rotvec"), q)


def test_zero_norm_quaternion_names_the_frame() -> None:
    q = np.array([[0, 0, 0, 1.0], [0, 0, 0, 1.0], [0, 0, 0, 0.0]])
    with pytest.raises(RotationInputError, match="zero norm at frame 2") as info:
        canonical_quat(q)
    assert info.value.frame == 2
    with pytest.raises(RotationInputError, match="frame 2"):
        to_quat_xyzw(q[:, [3, 0, 1, 2]], "wxyz")


def test_non_finite_names_the_frame() -> None:
    q = np.array([[0, 0, 0, 1.0], [np.nan, 0, 0, 1.0]])
    with pytest.raises(RotationInputError, match="NaN/inf at frame 1") as info:
        canonical_quat(q)
    assert info.value.frame == 1
    with pytest.raises(RotationInputError, match="NaN/inf at frame 0"):
        to_quat_xyzw(np.array([[np.inf, 0.0, 0.0]]), "euler")


def test_bad_shape_and_code() -> None:
    with pytest.raises(RotationInputError, match=r"expected shape \(T, 3\)"):
        to_quat_xyzw(np.zeros((2, 4)), "rotvec")
    with pytest.raises(RotationInputError, match="unknown rotation code 'axis'"):
        to_quat_xyzw(np.zeros((2, 3)), "axis")


@pytest.mark.parametrize("conv", ["xyy", "xYz", "abc", "xy", "xyzx"])
def test_bad_euler_convention(conv: str) -> None:
    with pytest.raises(RotationInputError, match="euler convention"):
        check_euler_convention(conv)
    with pytest.raises(RotationInputError, match=repr(conv)):
        to_quat_xyzw(np.zeros((1, 3)), "euler", conv)


def test_quat_angle() -> None:
    a = np.array([[0, 0, 0, 1.0]])
    b = np.array([[0, 0, S, S]])
    assert np.allclose(quat_angle(a, b), np.pi / 2)
    assert np.allclose(quat_angle(b, -b), 0.0)
