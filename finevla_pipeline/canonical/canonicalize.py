"""Action-state canonicalization (SPEC §1) as a chain of small frozen per-slice transforms.

A :class:`SliceTransform` is built from one :class:`~finevla_pipeline.config.SliceSpec` of
the field map; it reads its columns, then runs a short chain of steps forward (decode) or in
reverse (encode). There are four steps, composed per tag and kind:

==========================  =========================================================
step                        what it does
==========================  =========================================================
:class:`PoseCode`           ``[x, y, z, <rotation code>]`` <-> ``[x, y, z, qx, qy, qz, qw]``
:class:`JointTemporal`      ``abs`` / ``delta`` / ``rel`` joints <-> absolute target
:class:`PoseTemporal`       ``abs`` / ``delta`` / ``rel`` pose <-> absolute target pose
:class:`GripperUnit`        raw gripper <-> [0, 1], 0 = open (clipped on decode)
==========================  =========================================================

Canonical space: joint -> absolute joints; eef -> ``[x, y, z, qx, qy, qz, qw]`` (unit
quaternion, ``w >= 0``); gripper -> each dim in [0, 1], 0 = open. Action row ``t`` is the
absolute target for state ``t + 1``: a delta action gives ``ŝ[t+1] = s[t] ⊕ Δa[t]``, a
relative one ``ŝ[t+1] = s[0] ⊕ a_rel[t]``. For poses ``⊕`` adds the position (world frame)
and composes the rotation as ``ΔR · R`` (``delta_frame: world``, default) or ``R · ΔR``
(``delta_frame: local``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from finevla_pipeline.canonical.rotations import (
    CODE_WIDTH,
    RotationInputError,
    canonical_quat,
    check_euler_convention,
    from_rotation,
    to_rotation,
)
from finevla_pipeline.config import FieldMap, SliceSpec, VecRef, tag_parts

DEFAULT_KEYS = {"state": "observation.state", "action": "action"}
Role = Literal["state", "action"]


class CanonicalizationError(ValueError):
    """Bad input to canonicalization; the message names episode, field, expected vs got."""


# -- context and steps ------------------------------------------------------------------


@dataclass(frozen=True)
class StateContext:
    """The slice's state for the temporal steps.

    ``raw``: ``Float[np.ndarray, "T w_raw"]`` as stored (joint/gripper units);
    ``canonical``: ``Float[np.ndarray, "T w"]`` in canonical space. Either may be ``None``
    when the slice has no state (then only ``abs`` actions are allowed).
    """

    raw: np.ndarray | None
    canonical: np.ndarray | None


class Step(Protocol):
    def forward(self, x: np.ndarray, ctx: StateContext) -> np.ndarray: ...
    def inverse(self, y: np.ndarray, ctx: StateContext) -> np.ndarray: ...


def _need(arr: np.ndarray | None, what: str) -> np.ndarray:
    if arr is None:
        raise RotationInputError(f"{what} needs the slice's state, but the slice has none")
    return arr


@dataclass(frozen=True)
class PoseCode:
    """``Float[T, 3+k]`` ``[pos, code]`` <-> ``Float[T, 7]`` ``[pos, quat_xyzw]``."""

    code: str
    euler_convention: str = "xyz"

    def forward(self, x: np.ndarray, ctx: StateContext) -> np.ndarray:
        quat = np.atleast_2d(to_rotation(x[:, 3:], self.code, self.euler_convention).as_quat())
        return np.concatenate([x[:, :3], canonical_quat(quat)], axis=1)

    def inverse(self, y: np.ndarray, ctx: StateContext) -> np.ndarray:
        rot = Rotation.from_quat(canonical_quat(y[:, 3:]))
        return np.concatenate([y[:, :3], from_rotation(rot, self.code, self.euler_convention)],
                              axis=1)


@dataclass(frozen=True)
class JointTemporal:
    """Joint action ``Float[T, n]`` (abs/delta/rel) <-> absolute target, on the raw state."""

    temporal: str

    def forward(self, x: np.ndarray, ctx: StateContext) -> np.ndarray:
        if self.temporal == "abs":
            return x
        s = _need(ctx.raw, f"a {self.temporal} action")
        return s + x if self.temporal == "delta" else s[:1] + x

    def inverse(self, y: np.ndarray, ctx: StateContext) -> np.ndarray:
        if self.temporal == "abs":
            return y
        s = _need(ctx.raw, f"a {self.temporal} action")
        return y - s if self.temporal == "delta" else y - s[:1]


def _reference_pose(state: np.ndarray, temporal: str) -> tuple[np.ndarray, Rotation]:
    """Position ``(T, 3)`` and rotations the action is relative to: ``s[t]`` or ``s[0]``."""
    ref = state if temporal == "delta" else np.repeat(state[:1], len(state), axis=0)
    return ref[:, :3], Rotation.from_quat(canonical_quat(ref[:, 3:]))


@dataclass(frozen=True)
class PoseTemporal:
    """Pose action ``Float[T, 7]`` (abs/delta/rel) <-> absolute target pose ``Float[T, 7]``."""

    temporal: str
    delta_frame: Literal["world", "local"] = "world"

    def forward(self, x: np.ndarray, ctx: StateContext) -> np.ndarray:
        if self.temporal == "abs":
            return x
        pos, rot = _reference_pose(_need(ctx.canonical, f"a {self.temporal} action"),
                                   self.temporal)
        d_rot = Rotation.from_quat(canonical_quat(x[:, 3:]))
        target = d_rot * rot if self.delta_frame == "world" else rot * d_rot
        return np.concatenate([pos + x[:, :3], canonical_quat(target.as_quat())], axis=1)

    def inverse(self, y: np.ndarray, ctx: StateContext) -> np.ndarray:
        if self.temporal == "abs":
            return y
        pos, rot = _reference_pose(_need(ctx.canonical, f"a {self.temporal} action"),
                                   self.temporal)
        target = Rotation.from_quat(canonical_quat(y[:, 3:]))
        d_rot = target * rot.inv() if self.delta_frame == "world" else rot.inv() * target
        return np.concatenate([y[:, :3] - pos, canonical_quat(d_rot.as_quat())], axis=1)


@dataclass(frozen=True)
class GripperUnit:
    """Raw gripper ``Float[T, n]`` <-> ``(v - open) / (closed - open)`` in [0, 1]."""

    open: float
    closed: float

    def forward(self, x: np.ndarray, ctx: StateContext) -> np.ndarray:
        return np.clip((x - self.open) / (self.closed - self.open), 0.0, 1.0)

    def inverse(self, y: np.ndarray, ctx: StateContext) -> np.ndarray:
        return self.open + y * (self.closed - self.open)


def run_forward(chain: tuple[Step, ...], x: np.ndarray, ctx: StateContext) -> np.ndarray:
    """Apply a chain's steps in order (decode)."""
    for step in chain:
        x = step.forward(x, ctx)
    return x


def run_inverse(chain: tuple[Step, ...], y: np.ndarray, ctx: StateContext) -> np.ndarray:
    """Undo a chain, last step first (encode)."""
    for step in reversed(chain):
        y = step.inverse(y, ctx)
    return y


# -- building chains from the field map -------------------------------------------------


def state_chain(spec: SliceSpec, tag: str) -> tuple[Step, ...]:
    """Steps from a stored state of ``tag`` to the slice's canonical state."""
    if spec.kind == "eef":
        return (PoseCode(tag_parts(tag)[1], spec.euler_convention),)
    if spec.kind == "gripper":
        return (GripperUnit(spec.gripper_open, spec.gripper_closed),)
    return ()


def action_chain(spec: SliceSpec, tag: str) -> tuple[Step, ...]:
    """Steps from a stored action of ``tag`` to the slice's canonical absolute target."""
    temporal, kin = tag_parts(tag)
    if spec.kind == "eef":
        return (PoseCode(kin, spec.euler_convention), PoseTemporal(temporal, spec.delta_frame))
    if spec.kind == "gripper":
        return (JointTemporal(temporal), GripperUnit(spec.gripper_open, spec.gripper_closed))
    return (JointTemporal(temporal),)


@dataclass(frozen=True)
class FieldRef:
    """Where one slice's state or action lives: ``vectors[key][:, start:stop]``."""

    slice_name: str
    role: Role
    key: str
    start: int
    stop: int
    tag: str

    @classmethod
    def of(cls, spec: SliceSpec, role: Role, ref: VecRef) -> FieldRef:
        return cls(spec.name, role, ref.key or DEFAULT_KEYS[role], ref.start, ref.stop, ref.tag)

    @property
    def label(self) -> str:
        return (f"{self.key}[{self.start}:{self.stop}] (slice {self.slice_name!r}, "
                f"{self.role}, {self.tag})")


@dataclass(frozen=True)
class SliceTransform:
    """The frozen decode/encode chains of one field-map slice."""

    name: str
    kind: str
    state_ref: FieldRef | None
    action_ref: FieldRef | None
    state_steps: tuple[Step, ...] = field(default=())
    action_steps: tuple[Step, ...] = field(default=())

    @classmethod
    def from_spec(cls, spec: SliceSpec) -> SliceTransform:
        if spec.kind == "eef":
            try:
                check_euler_convention(spec.euler_convention)
            except RotationInputError as err:
                raise CanonicalizationError(f"slice {spec.name!r}: {err}") from None
        s_ref = FieldRef.of(spec, "state", spec.state) if spec.state else None
        a_ref = FieldRef.of(spec, "action", spec.action) if spec.action else None
        return cls(spec.name, spec.kind, s_ref, a_ref,
                   state_chain(spec, spec.state.tag) if spec.state else (),
                   action_chain(spec, spec.action.tag) if spec.action else ())

    def decode_state(self, raw_state: np.ndarray) -> np.ndarray:
        """Stored state ``(T, w_raw)`` -> canonical state ``(T, w)``."""
        return run_forward(self.state_steps, raw_state, StateContext(None, None))

    def decode_action(self, raw_action: np.ndarray, raw_state: np.ndarray | None,
                      state: np.ndarray | None) -> np.ndarray:
        """Stored action ``(T, w_raw)`` + raw and canonical state -> absolute targets."""
        return run_forward(self.action_steps, raw_action, StateContext(raw_state, state))

    def encode_state(self, state: np.ndarray) -> np.ndarray:
        """Canonical state ``(T, w)`` -> stored values ``(T, w_raw)`` of the state tag."""
        return run_inverse(self.state_steps, state, StateContext(None, None))

    def encode_action(self, target: np.ndarray, state: np.ndarray | None) -> np.ndarray:
        """Canonical targets ``(T, w)`` (+ canonical state) -> stored values of the tag."""
        raw_state = None if state is None else self.encode_state(state)
        return run_inverse(self.action_steps, target, StateContext(raw_state, state))


def build_transforms(field_map: FieldMap) -> tuple[SliceTransform, ...]:
    """One :class:`SliceTransform` per slice, in field-map order."""
    return tuple(SliceTransform.from_spec(s) for s in field_map.slices)


# -- episodes ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CanonicalEpisode:
    """One episode in canonical space.

    ``state[name]``: ``Float[np.ndarray, "T w"]`` per slice with a state reference;
    ``action[name]``: ``Float[np.ndarray, "T w"]`` absolute targets (row t -> state t+1)
    per slice with an action reference; ``kinds[name]``: ``joint`` / ``eef`` / ``gripper``.
    """

    episode_id: str
    length: int
    state: dict[str, np.ndarray]
    action: dict[str, np.ndarray]
    kinds: dict[str, str]


def _fail(episode_id: str, where: str, msg: str) -> CanonicalizationError:
    return CanonicalizationError(f"episode {episode_id!r}: {where}: {msg}")


def _key_extents(transforms: tuple[SliceTransform, ...]) -> dict[str, list[FieldRef]]:
    refs: dict[str, list[FieldRef]] = {}
    for t in transforms:
        for ref in (t.state_ref, t.action_ref):
            if ref is not None:
                refs.setdefault(ref.key, []).append(ref)
    return refs


def _check_vectors(vectors: Mapping[str, np.ndarray], transforms: tuple[SliceTransform, ...],
                   episode_id: str, allow_extra_columns: bool) -> dict[str, np.ndarray]:
    """Missing keys, shapes, lengths and widths; returns float64 ``(T, D)`` arrays by key."""
    out: dict[str, np.ndarray] = {}
    length: tuple[str, int] | None = None
    for key, refs in _key_extents(transforms).items():
        if key not in vectors:
            raise _fail(episode_id, refs[0].label,
                        f"missing key {key!r}; the episode has {sorted(vectors)}")
        arr = np.asarray(vectors[key], dtype=np.float64)
        arr = arr[:, None] if arr.ndim == 1 else arr
        widest = max(refs, key=lambda r: r.stop)
        if arr.ndim != 2:
            raise _fail(episode_id, widest.label, f"expected a (T, D) array, got {arr.shape}")
        if arr.shape[1] < widest.stop or (arr.shape[1] > widest.stop and not allow_extra_columns):
            raise _fail(episode_id, widest.label, f"vector width: expected {widest.stop} "
                        f"(field map), got {arr.shape[1]}")
        if length is not None and arr.shape[0] != length[1]:
            raise _fail(episode_id, widest.label, f"length: expected {length[1]} frames "
                        f"(as {length[0]!r}), got {arr.shape[0]}")
        if arr.shape[0] == 0:
            raise _fail(episode_id, widest.label, "expected at least 1 frame, got 0")
        length = (key, arr.shape[0])
        out[key] = arr
    return out


def _read(arrays: dict[str, np.ndarray], ref: FieldRef | None, episode_id: str
          ) -> np.ndarray | None:
    if ref is None:
        return None
    vals = arrays[ref.key][:, ref.start:ref.stop]
    bad = ~np.isfinite(vals).all(axis=1)
    if bad.any():
        frame = int(np.flatnonzero(bad)[0])
        raise _fail(episode_id, ref.label, f"NaN/inf at frame {frame} (expected finite "
                    f"values, got {vals[frame].tolist()}; {int(bad.sum())} bad frame(s))")
    return vals


def canonicalize_episode(vectors: Mapping[str, np.ndarray], field_map: FieldMap, *,
                         episode_id: str, allow_extra_columns: bool = False,
                         transforms: tuple[SliceTransform, ...] | None = None
                         ) -> CanonicalEpisode:
    """Canonicalize one episode.

    Args:
        vectors: feature key (``"observation.state"``, ``"action"``, any ``VecRef.key``) ->
            ``Float[np.ndarray, "T D"]`` (a 1-D array is read as ``(T, 1)``).
        field_map: the source's field map.
        episode_id: named in every error message.
        allow_extra_columns: accept vectors wider than the field map's widest slice.
        transforms: prebuilt :func:`build_transforms` (optional, saves rebuilding).
    Raises:
        CanonicalizationError: missing key, wrong width or length, NaN/inf, zero-norm
            quaternion, invalid euler convention; the message names episode, field and
            expected vs got.
    """
    chains = transforms if transforms is not None else build_transforms(field_map)
    arrays = _check_vectors(vectors, chains, episode_id, allow_extra_columns)
    state: dict[str, np.ndarray] = {}
    action: dict[str, np.ndarray] = {}
    for t in chains:
        raw_s = _read(arrays, t.state_ref, episode_id)
        raw_a = _read(arrays, t.action_ref, episode_id)
        s = None
        if raw_s is not None and t.state_ref is not None:
            try:
                s = state[t.name] = t.decode_state(raw_s)
            except RotationInputError as err:
                raise _fail(episode_id, t.state_ref.label, str(err)) from None
        if raw_a is not None and t.action_ref is not None:
            try:
                action[t.name] = t.decode_action(raw_a, raw_s, s)
            except RotationInputError as err:
                raise _fail(episode_id, t.action_ref.label, str(err)) from None
    length = next(iter(arrays.values())).shape[0]
    return CanonicalEpisode(episode_id, length, state, action, {t.name: t.kind for t in chains})


# -- encoders (canonical -> any tag), for tests and synthetic data -----------------------


def decode_state(raw: np.ndarray, spec: SliceSpec) -> np.ndarray:
    """Stored state ``(T, w_raw)`` of ``spec.state.tag`` -> canonical ``(T, w)``."""
    return SliceTransform.from_spec(spec).decode_state(np.asarray(raw, np.float64))


def decode_action(raw_action: np.ndarray, raw_state: np.ndarray | None,
                  spec: SliceSpec) -> np.ndarray:
    """Stored action (+ stored state) of the slice's tags -> canonical targets ``(T, w)``."""
    t = SliceTransform.from_spec(spec)
    raw_s = None if raw_state is None else np.asarray(raw_state, np.float64)
    state = None if raw_s is None else t.decode_state(raw_s)
    return t.decode_action(np.asarray(raw_action, np.float64), raw_s, state)


def encode_state(state: np.ndarray, spec: SliceSpec) -> np.ndarray:
    """Canonical state ``(T, w)`` -> stored values ``(T, w_raw)`` of ``spec.state.tag``."""
    return SliceTransform.from_spec(spec).encode_state(np.asarray(state, np.float64))


def encode_action(target: np.ndarray, state: np.ndarray | None, spec: SliceSpec) -> np.ndarray:
    """Canonical absolute targets ``(T, w)`` + canonical state ``(T, w)`` -> stored values of
    ``spec.action.tag`` (any of the 15 action tags)."""
    s = None if state is None else np.asarray(state, np.float64)
    return SliceTransform.from_spec(spec).encode_action(np.asarray(target, np.float64), s)


def encode_episode(state: Mapping[str, np.ndarray], action: Mapping[str, np.ndarray],
                   field_map: FieldMap) -> dict[str, np.ndarray]:
    """Canonical per-slice state/targets -> stored vectors by key (the inverse of
    :func:`canonicalize_episode`). Columns no slice references are 0.

    Returns: key -> ``Float[np.ndarray, "T D"]`` with ``D`` = the widest slice's stop.
    """
    transforms = build_transforms(field_map)
    length = len(next(iter({**state, **action}.values())))
    out = {key: np.zeros((length, max(r.stop for r in refs)))
           for key, refs in _key_extents(transforms).items()}
    for t in transforms:
        s = state.get(t.name)
        if t.state_ref is not None:
            r = t.state_ref
            out[r.key][:, r.start:r.stop] = t.encode_state(np.asarray(state[t.name], np.float64))
        if t.action_ref is not None:
            r = t.action_ref
            out[r.key][:, r.start:r.stop] = t.encode_action(
                np.asarray(action[t.name], np.float64), None if s is None else np.asarray(s))
    return out


# -- derived forms ----------------------------------------------------------------------


@dataclass(frozen=True)
class DerivedForms:
    """Delta and first-frame-relative forms of canonical actions, ``Float[T, w]`` each.

    joint/gripper: ``delta[t] = a[t] - s[t]``, ``rel[t] = a[t] - s[0]``; eef:
    ``[Δpos, Δquat_xyzw]`` with ``ΔR = R_a · R_s⁻¹`` (world) or ``R_s⁻¹ · R_a`` (local).
    """

    delta: np.ndarray
    rel: np.ndarray


def derived_forms(canonical_action: np.ndarray, canonical_state: np.ndarray, kind: str, *,
                  delta_frame: Literal["world", "local"] = "world") -> DerivedForms:
    """Delta and first-frame-relative forms of one slice's canonical actions.

    Args:
        canonical_action: ``Float[T, w]`` absolute targets (row t -> state t+1).
        canonical_state: ``Float[T, w]`` canonical states of the same slice.
        kind: ``joint``, ``gripper`` or ``eef``.
    """
    a = np.asarray(canonical_action, np.float64)
    s = np.asarray(canonical_state, np.float64)
    if a.shape != s.shape:
        raise CanonicalizationError(f"derived_forms: action shape {a.shape} != state shape "
                                    f"{s.shape}")
    ctx = StateContext(s, s)
    if kind == "eef":
        return DerivedForms(PoseTemporal("delta", delta_frame).inverse(a, ctx),
                            PoseTemporal("rel", delta_frame).inverse(a, ctx))
    if kind in ("joint", "gripper"):
        return DerivedForms(a - s, a - s[:1])
    raise CanonicalizationError(f"derived_forms: unknown kind {kind!r}; expected joint, "
                                "gripper or eef")


__all__ = [
    "CODE_WIDTH", "CanonicalEpisode", "CanonicalizationError", "DerivedForms", "FieldRef",
    "GripperUnit", "JointTemporal", "PoseCode", "PoseTemporal", "SliceTransform",
    "StateContext", "build_transforms", "canonicalize_episode", "decode_action",
    "decode_state", "derived_forms", "encode_action", "encode_episode", "encode_state",
]
