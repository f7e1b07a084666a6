"""Rotation codes <-> canonical quaternions, all through ``scipy.spatial.transform.Rotation``.

Rotation codes (SPEC §1, the kinematic part of a tag):

- ``rotvec``: axis-angle vector, radians (3)
- ``quat``:   quaternion ``quat_xyzw`` (4), scalar last
- ``wxyz``:   quaternion ``quat_wxyz`` (4), scalar first (ManiSkill / SAPIEN order)
- ``euler``:  three angles in radians with a scipy convention string; lower case is
  extrinsic (``"xyz"`` = roll-pitch-yaw about the fixed axes, the default), upper case is
  intrinsic (``"XYZ"``).

Canonical quaternions are ``quat_xyzw`` with unit norm and ``w >= 0``. Every function is
vectorised over ``T`` frames: inputs are ``Float[np.ndarray, "T k"]``.
"""

from __future__ import annotations

import itertools
import re
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

ROTATION_CODES = ("rotvec", "quat", "wxyz", "euler")
CODE_WIDTH = {"rotvec": 3, "euler": 3, "quat": 4, "wxyz": 4}
ZERO_NORM = 1e-8
_EULER_RE = re.compile(r"^(?:[xyz]{3}|[XYZ]{3})$")


class RotationInputError(ValueError):
    """A rotation input that cannot be converted; ``frame`` is the first offending frame."""

    def __init__(self, message: str, frame: int | None = None) -> None:
        super().__init__(message)
        self.frame = frame


def check_euler_convention(convention: str) -> str:
    """Return ``convention`` if scipy accepts it (3 axes, one case, no axis twice in a row)."""
    ok = bool(_EULER_RE.match(convention)) and all(
        a != b for a, b in itertools.pairwise(convention))
    if not ok:
        raise RotationInputError(
            f"euler convention {convention!r} is not valid: expected 3 axes from 'xyz' "
            "(lower case = extrinsic, upper case = intrinsic) with no axis twice in a row, "
            "e.g. 'xyz', 'XYZ', 'zyx', 'ZYZ'")
    return convention


def _as_2d(values: np.ndarray, width: int, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise RotationInputError(f"{what}: expected shape (T, {width}), got {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        frame = int(np.flatnonzero(bad)[0])
        raise RotationInputError(f"{what}: NaN/inf at frame {frame}: {arr[frame].tolist()}",
                                 frame)
    return arr


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Unit-norm ``quat_xyzw`` with ``w >= 0``.

    Args:
        q: ``Float[np.ndarray, "T 4"]`` quaternions, xyzw, any non-zero norm.
    Returns:
        ``Float[np.ndarray, "T 4"]``, a new array.
    Raises:
        RotationInputError: a non-finite or zero-norm quaternion (the message names the
            frame index).
    """
    arr = _as_2d(q, 4, "quaternion")
    norm = np.linalg.norm(arr, axis=1)
    small = norm < ZERO_NORM
    if small.any():
        frame = int(np.flatnonzero(small)[0])
        raise RotationInputError(
            f"quaternion of zero norm at frame {frame}: {arr[frame].tolist()} "
            f"(expected norm > {ZERO_NORM:g})", frame)
    out = arr / norm[:, None]
    out[out[:, 3] < 0] *= -1.0
    return out


def to_rotation(values: np.ndarray, code: str, euler_convention: str = "xyz") -> Rotation:
    """Rotation code values ``Float[np.ndarray, "T k"]`` -> a stack of ``T`` rotations."""
    if code not in CODE_WIDTH:
        raise RotationInputError(f"unknown rotation code {code!r}; expected one of "
                                 f"{', '.join(ROTATION_CODES)}")
    arr = _as_2d(values, CODE_WIDTH[code], code)
    if code == "rotvec":
        return Rotation.from_rotvec(arr)
    if code == "euler":
        return Rotation.from_euler(check_euler_convention(euler_convention), arr)
    xyzw = arr if code == "quat" else arr[:, [1, 2, 3, 0]]
    return Rotation.from_quat(canonical_quat(xyzw))


def from_rotation(rot: Rotation, code: str, euler_convention: str = "xyz") -> np.ndarray:
    """A stack of ``T`` rotations -> ``Float[np.ndarray, "T k"]`` in ``code``.

    Quaternion codes come out canonical (unit norm, ``w >= 0``).
    """
    if code not in CODE_WIDTH:
        raise RotationInputError(f"unknown rotation code {code!r}; expected one of "
                                 f"{', '.join(ROTATION_CODES)}")
    if code == "rotvec":
        return np.atleast_2d(rot.as_rotvec())
    if code == "euler":
        conv = check_euler_convention(euler_convention)
        with warnings.catch_warnings():
            # At gimbal lock scipy sets the third angle to 0; the angles still encode the
            # same rotation, which is all a round trip needs.
            warnings.filterwarnings("ignore", message="Gimbal lock detected")
            return np.atleast_2d(rot.as_euler(conv))
    xyzw = canonical_quat(np.atleast_2d(rot.as_quat()))
    return xyzw if code == "quat" else xyzw[:, [3, 0, 1, 2]]


def to_quat_xyzw(values: np.ndarray, code: str, euler_convention: str = "xyz") -> np.ndarray:
    """Rotation code values ``Float[np.ndarray, "T k"]`` -> canonical ``quat_xyzw`` (T, 4)."""
    return canonical_quat(np.atleast_2d(to_rotation(values, code, euler_convention).as_quat()))


def from_quat_xyzw(quat_xyzw: np.ndarray, code: str, euler_convention: str = "xyz") -> np.ndarray:
    """``quat_xyzw`` ``Float[np.ndarray, "T 4"]`` -> rotation code values (T, k)."""
    return from_rotation(Rotation.from_quat(canonical_quat(quat_xyzw)), code, euler_convention)


def quat_angle(q1_xyzw: np.ndarray, q2_xyzw: np.ndarray) -> np.ndarray:
    """Geodesic angle ``2·arccos(|q1·q2|)`` in radians between unit quaternions, (T,)."""
    dot = np.abs(np.sum(np.asarray(q1_xyzw) * np.asarray(q2_xyzw), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
