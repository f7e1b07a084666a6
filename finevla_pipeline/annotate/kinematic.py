"""The signal-grounded annotator: step skeletons from canonical state/action signals.

Steps come from gripper close/open events and motion pauses; motion between them is split
where the end-effector's dominant direction changes (up / down / horizontal / rotation).
Per step it reports only what the signals support:

- every source: primitive, active actor (the arm whose motion dominates), gripper state,
  retries (grasp-release-grasp without transport), base motion when a base slice exists;
- end-effector poses (``eef`` slices) add translation direction and extent, rotation axis,
  direction and angle, and the approach direction before contact. Joint-only sources get
  no directions (joint space says nothing about egocentric directions);
- privileged object names (the sim suite) name the target instead of "the object", and
  privileged landmarks (other objects' start positions) what it was set down on top of.

Gripper events are a grasp, a release, or an empty hand opening/closing (``open`` /
``close``: nothing held, e.g. the hand returning to rest after the last release). A
release starts where the measured hand has (nearly) opened, not where the command began;
a joint-only carry ends with a put-down (``place``) step. Head/neck/torso slices move but
are not arms (:func:`is_body_part`).

Directions are in the robot's egocentric base frame: +x forward, +y left, +z up. A rotation
direction is as seen looking from the positive end of its axis towards the origin (from
above for the vertical axis), so a positive right-hand rotation is "counterclockwise".
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import polars as pl
from scipy.spatial.transform import Rotation

from finevla_pipeline.config import FieldMap
from finevla_policy.vocab import ROTATION_AXES as ROT_AXES
from finevla_policy.vocab import TRANSLATION_AXES as AXES

BODY_PARTS = ("head", "neck", "torso", "waist", "trunk")  # slice arms that are not arms


def is_body_part(actor: str) -> bool:
    """A head/neck/torso slice (``arm: head``): it moves, but it is not an arm."""
    return any(part in actor.lower() for part in BODY_PARTS)


@dataclass(frozen=True)
class KinParams:
    smooth_s: float = 0.2  # moving-average window of speeds
    min_pause_s: float = 0.25  # stillness at least this long splits motion
    min_piece_s: float = 0.2  # shorter motion pieces merge into neighbours
    eef_speed_floor: float = 0.02  # m/s
    joint_speed_floor: float = 0.03  # rad/s (norm over the arm's joints)
    rel_speed: float = 0.12  # moving above this fraction of the 95th-percentile speed
    grip_min_range: float = 0.2  # gripper must swing this much (of [0, 1]) to have events
    min_extent_m: float = 0.015  # translations shorter than this get no direction
    axis_share: float = 0.45  # an axis is named when |d_i| >= share * max |d_j|
    min_rotation_deg: float = 15.0
    settle_max_s: float = 1.0
    retry_max_transport_m: float = 0.03
    min_joint_rad: float = 0.05  # joint-space motion below this norm is noise
    approach_m: float = 0.03  # approach direction: the last this-much of travel before contact
    let_go_window_s: float = 3.0  # a release's measured opening is looked for this long
    let_go_fraction: float = 0.9  # ... and it lets go once this much of the opening is done
    put_down_min_s: float = 0.4  # joint-only: the last joint-direction run this long is the put-down
    onto_xy_m: float = 0.03  # a release within this of another object's start xy ...
    onto_dz_m: float = 0.025  # ... and this far above it sets the target down on top of it


@dataclass(frozen=True)
class ArmSignals:
    """One arm's canonical signals over an episode.

    eef: ``Float[np.ndarray, "T 7"]`` position (m) + quat_xyzw, base frame, or None.
    joints: ``Float[np.ndarray, "T J"]`` or None. gripper / gripper_cmd: ``Float["T"]`` in
    [0, 1] (0 = open; mean over the slice's dims) measured and commanded, or None.
    eef_cmd / joints_cmd: the commanded targets (the action side of the same slices), or
    None. An arm whose measured pose moves while its command stays put was pushed (contact
    with the other arm or the object), so it is not an actor.
    """

    arm: str
    eef: np.ndarray | None = None
    joints: np.ndarray | None = None
    gripper: np.ndarray | None = None
    gripper_cmd: np.ndarray | None = None
    eef_cmd: np.ndarray | None = None
    joints_cmd: np.ndarray | None = None
    effector: str = "gripper"  # "hand" when the gripper slice is a multi-finger hand


@dataclass(frozen=True)
class EpisodeSignals:
    episode_id: str
    timestamps: np.ndarray  # Float["T"] seconds
    arms: dict[str, ArmSignals]
    base: np.ndarray | None = None  # Float["T D"] base pose/joints when the source has one
    objects: dict[str, str] = field(default_factory=dict)  # privileged names: {"target": ...}
    # privileged start positions (m, base frame) of the other objects: {"blue cube": (x, y, z)}
    landmarks: dict[str, tuple[float, float, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class KStep:
    """One skeleton step: frames ``[start, stop)`` and the facts the signals support."""

    start: int
    stop: int
    start_s: float
    end_s: float
    primitive: str
    actors: tuple[str, ...]
    gripper_state: str | None = None
    translation: tuple[str, ...] = ()
    extent_m: float | None = None
    rotation_axis: str | None = None
    rotation_direction: str | None = None
    rotation_deg: float | None = None
    approach: str | None = None
    retry: bool = False
    attempt: int | None = None
    failure: str | None = None
    base: str | None = None
    coordination: str | None = None
    target: str | None = None
    effector: str = "gripper"
    empty: bool = False  # an opening (``open``) or closing (``close``) with nothing in hand
    onto: str | None = None  # place/release: the object the target was set down on top of
    command: int | None = None  # release: the frame where the command began to open


# --------------------------------------------------------------------------- signals


def signals_from_frames(frames: pl.DataFrame, field_map: FieldMap, objects: dict | None = None,
                        landmarks: dict | None = None) -> EpisodeSignals:
    """Build :class:`EpisodeSignals` from one episode's rows of ``canonical/<s>/frames.parquet``.

    ``objects``/``landmarks``: privileged names and other objects' start positions (sim)."""
    if frames.height == 0:
        raise ValueError("no canonical frames for this episode")
    eid = str(frames["episode_id"][0])
    parts: dict[str, dict[str, Any]] = {}
    base = None
    for sl in field_map.slices:
        def col(prefix: str, sl=sl) -> np.ndarray | None:
            name = f"{prefix}.{sl.name}"
            if name not in frames.columns:
                return None
            return np.asarray(frames[name].to_list(), dtype=np.float64)
        state, action = col("state"), col("action")
        if sl.arm == "base":
            base = state if state is not None else action
            continue
        d = parts.setdefault(sl.arm, {})
        if sl.kind == "eef":
            d["eef"] = state if state is not None else action
            d["eef_cmd"] = action
        elif sl.kind == "joint":
            d["joints"] = state if state is not None else action
            d["joints_cmd"] = action
        else:
            d["gripper"] = None if state is None else state.mean(axis=1)
            d["gripper_cmd"] = None if action is None else action.mean(axis=1)
            width = (sl.state or sl.action).width
            d["effector"] = "hand" if "hand" in sl.name or width > 2 else "gripper"
    arms = {a: ArmSignals(arm=a, **d) for a, d in sorted(parts.items())}
    ts = frames["timestamp"].to_numpy().astype(np.float64)
    marks = {str(k): tuple(float(x) for x in v[:3]) for k, v in (landmarks or {}).items()}
    return EpisodeSignals(eid, ts, arms, base, dict(objects or {}), marks)


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < 2:
        return x
    k = np.ones(n) / n
    pad = np.pad(x, ((n // 2, n - 1 - n // 2),) + ((0, 0),) * (x.ndim - 1), mode="edge")
    if x.ndim == 1:
        return np.convolve(pad, k, mode="valid")
    return np.stack([np.convolve(pad[:, j], k, mode="valid") for j in range(x.shape[1])], 1)


def _rate(x: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """Per-frame rate of change (forward difference, last repeated)."""
    dt = np.maximum(np.diff(ts), 1e-6)
    d = np.diff(x, axis=0) / (dt[:, None] if x.ndim > 1 else dt)
    return np.concatenate([d, d[-1:]], axis=0) if len(d) else np.zeros_like(x)


def arm_speed(arm: ArmSignals, ts: np.ndarray, p: KinParams, n_smooth: int) -> np.ndarray:
    """Smoothed speed (m/s for eef, rad/s for joints) plus an angular term for eef rotation."""
    if arm.eef is not None:
        lin = np.linalg.norm(_rate(arm.eef[:, :3], ts), axis=1)
        rots = Rotation.from_quat(arm.eef[:, 3:7])
        rel = (rots[1:] * rots[:-1].inv()).magnitude() if len(ts) > 1 else np.zeros(0)
        ang = np.concatenate([rel, rel[-1:]]) / np.maximum(np.append(np.diff(ts), 1.0), 1e-6)
        return _smooth(lin + 0.05 * ang, n_smooth)  # 0.05 m per rad: 1 rad/s ~ 5 cm/s
    if arm.joints is not None:
        return _smooth(np.linalg.norm(_rate(arm.joints, ts), axis=1), n_smooth)
    return np.zeros(len(ts))


def moving_mask(speed: np.ndarray, floor: float, p: KinParams) -> np.ndarray:
    ref = float(np.percentile(speed, 95)) if len(speed) else 0.0
    return speed > max(floor, p.rel_speed * ref)


# --------------------------------------------------------------------------- gripper


@dataclass(frozen=True)
class GripEvent:
    arm: str
    kind: str  # "close" | "open"
    start: int
    stop: int  # transition settled (exclusive)
    command: int | None = None  # where the command began (a release starts later, at let-go)


def grip_events(arm: ArmSignals, ts: np.ndarray, p: KinParams) -> list[GripEvent]:
    """Close/open events with hysteresis on the commanded (else measured) gripper."""
    g = arm.gripper_cmd if arm.gripper_cmd is not None else arm.gripper
    if g is None or len(g) == 0:
        return []
    lo_v, hi_v = float(np.min(g)), float(np.max(g))
    if hi_v - lo_v < p.grip_min_range:
        return []
    lo, hi = lo_v + 0.35 * (hi_v - lo_v), lo_v + 0.65 * (hi_v - lo_v)
    closed = bool(g[0] >= hi)
    events: list[GripEvent] = []
    for t in range(1, len(g)):
        if not closed and g[t] >= hi:
            closed = True
            events.append(GripEvent(arm.arm, "close", _onset(g, t, lo_v, +1), 0))
        elif closed and g[t] <= lo:
            closed = False
            events.append(GripEvent(arm.arm, "open", _onset(g, t, hi_v, -1), 0))
    meas = arm.gripper if arm.gripper is not None else g
    nxt = [e.start for e in events[1:]] + [len(g)]
    events = [replace(e, start=_let_go(meas, ts, e.start, n, p), command=e.start)
              if e.kind == "open" else e for e, n in zip(events, nxt, strict=True)]
    return [replace(e, stop=_settle(meas, ts, e.start, p)) for e in events]


def _let_go(meas: np.ndarray, ts: np.ndarray, onset: int, before: int, p: KinParams) -> int:
    """Where a measured opening has covered ``let_go_fraction`` of its swing: the hand lets
    go there, not at the command's onset (a slow teleoperated opening starts seconds before
    the fingers leave the object; on the G1 recordings the frames show the fingers off the
    bottle once the opening is nearly done)."""
    end = min(int(np.searchsorted(ts, ts[onset] + p.let_go_window_s)), before - 1)
    seg = meas[onset:max(end, onset + 1)]  # never into the next gripper event
    lo_v, hi_v = float(np.min(meas)), float(np.max(meas))
    drop = float(seg[0] - seg.min())
    if drop < 0.25 * max(hi_v - lo_v, 1e-9):
        return onset
    return onset + int(np.argmax(seg <= seg[0] - p.let_go_fraction * drop))


def _onset(g: np.ndarray, t: int, ref: float, sign: int) -> int:
    """Walk back from the threshold crossing to where the swing began."""
    tol = 0.05 * max(abs(float(np.max(g) - np.min(g))), 1e-9)
    while t > 0 and sign * (g[t - 1] - g[t]) < 0 and abs(g[t - 1] - ref) > tol:
        t -= 1
    return t


def _settle(g: np.ndarray, ts: np.ndarray, start: int, p: KinParams) -> int:
    t_end = ts[start] + p.settle_max_s
    t = start + 1
    while t < len(g) and ts[t] < t_end:
        j = np.searchsorted(ts, ts[t] + 0.1)
        if ts[t] - ts[start] >= 0.1 and j < len(g) and abs(g[min(j, len(g) - 1)] - g[t]) < 0.02:
            break
        t += 1
    return min(max(t, start + 1), len(g))


# --------------------------------------------------------------------------- segmentation


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(mask)))
    return out


def _direction_class(arm: ArmSignals, ts: np.ndarray, n: int) -> np.ndarray:
    """Per frame: 0 unknown, 1 up, 2 down, 3 horizontal, 4 rotation-dominant."""
    if arm.eef is None:
        return np.zeros(len(ts), dtype=np.int8)
    v = _smooth(_rate(arm.eef[:, :3], ts), n)
    rots = Rotation.from_quat(arm.eef[:, 3:7])
    w = np.concatenate([(rots[1:] * rots[:-1].inv()).magnitude(), [0.0]])
    w = _smooth(w / np.maximum(np.append(np.diff(ts), 1.0), 1e-6), n)
    sp = np.linalg.norm(v, axis=1)
    cls = np.zeros(len(ts), dtype=np.int8)
    vert = np.abs(v[:, 2]) >= 0.7 * sp
    cls[vert & (v[:, 2] > 0)] = 1
    cls[vert & (v[:, 2] < 0)] = 2
    cls[np.linalg.norm(v[:, :2], axis=1) >= 0.7 * sp] = 3
    cls[(0.05 * w > 2.0 * sp) & (w > 0.2)] = 4
    return cls


def _split_by_direction(a: int, b: int, cls: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """Split ``[a, b)`` where the direction class changes for at least ``min_len`` frames."""
    labels = cls[a:b].copy()
    runs: list[list[int]] = []  # [label, start, stop]
    for i, c in enumerate(labels):
        if runs and runs[-1][0] == c:
            runs[-1][2] = i + 1
        else:
            runs.append([int(c), i, i + 1])
    # absorb short or unknown runs into the longer neighbour
    changed = True
    while changed and len(runs) > 1:
        changed = False
        for k, r in enumerate(runs):
            if r[2] - r[1] < min_len or r[0] == 0:
                nb = [j for j in (k - 1, k + 1) if 0 <= j < len(runs)]
                j = max(nb, key=lambda j: runs[j][2] - runs[j][1])
                runs[j][1], runs[j][2] = min(runs[j][1], r[1]), max(runs[j][2], r[2])
                del runs[k]
                changed = True
                break
        merged: list[list[int]] = []
        for r in runs:
            if merged and merged[-1][0] == r[0]:
                merged[-1][2] = r[2]
            else:
                merged.append(r)
        runs = merged
    return [(a + r[1], a + r[2]) for r in runs]


@dataclass(frozen=True)
class _Piece:
    start: int
    stop: int
    kind: str  # "motion" | "close" | "open" | "close_empty" | "open_empty"
    arm: str
    command: int | None = None


def classify_events(events: list[GripEvent], sig: EpisodeSignals, p: KinParams
                    ) -> list[_Piece]:
    """Gripper events as pieces: a grasp (``close``), a release (``open``), or an empty
    hand opening (``open_empty``: nothing held) or closing (``close_empty``: after the arm
    let go of what it carried, with no later release, back near its start pose: the hand
    returning to rest, not a grasp on the object)."""
    out: list[_Piece] = []
    held: dict[str, int | None] = {}  # arm -> frame of the grasp it holds
    released: dict[str, int] = {}  # arm -> frame of its last grasp that carried something
    for k, e in enumerate(events):
        kind, g = e.kind, held.get(e.arm)
        if e.kind == "open":
            if g is None:
                kind = "open_empty"
            elif _transport(sig, e.arm, g, e.start) >= p.retry_max_transport_m:
                released[e.arm] = g
            held[e.arm] = None
        elif e.arm in released and _returning(sig, e, released[e.arm], events[k + 1:]):
            kind = "close_empty"
        else:
            held[e.arm] = e.start
        out.append(_Piece(e.start, e.stop, kind, e.arm, e.command))
    return out


def _returning(sig: EpisodeSignals, e: GripEvent, grasp: int, later: list[GripEvent]) -> bool:
    """The close releases nothing later and happens nearer the arm's start pose than the
    pose where it grasped before."""
    if any(x.arm == e.arm and x.kind == "open" for x in later):
        return False
    arm = sig.arms[e.arm]
    x = arm.eef[:, :3] if arm.eef is not None else arm.joints
    if x is None:
        return True
    here = x[min(e.stop, len(x)) - 1]
    return float(np.linalg.norm(here - x[0])) < float(np.linalg.norm(here - x[grasp]))


def segment(sig: EpisodeSignals, p: KinParams) -> tuple[list[_Piece], dict[str, np.ndarray]]:
    ts = sig.timestamps
    fps = (len(ts) - 1) / max(float(ts[-1] - ts[0]), 1e-6) if len(ts) > 1 else 1.0
    n_smooth = max(1, round(p.smooth_s * fps))
    speeds = {a: arm_speed(s, ts, p, n_smooth) for a, s in sig.arms.items()}
    moving = np.zeros(len(ts), bool)
    for a, s in sig.arms.items():
        floor = p.eef_speed_floor if s.eef is not None else p.joint_speed_floor
        moving |= moving_mask(speeds[a], floor, p)
    events = sorted((e for s in sig.arms.values() for e in grip_events(s, ts, p)),
                    key=lambda e: e.start)
    pieces = classify_events(events, sig, p)
    busy = np.zeros(len(ts), bool)
    for e in events:
        busy[e.start:e.stop] = True
    # pauses shorter than min_pause do not split motion
    min_pause = max(1, round(p.min_pause_s * fps))
    still = ~moving
    for a, b in _runs(still):
        if b - a < min_pause and a > 0 and b < len(ts):
            moving[a:b] = True
    min_len = max(1, round(p.min_piece_s * fps))
    for a, b in _runs(moving & ~busy):
        if b - a < min_len:
            continue
        arm = max(sig.arms, key=lambda k: float(speeds[k][a:b].sum()))
        cls = _direction_class(sig.arms[arm], ts, n_smooth)
        for s0, s1 in _split_by_direction(a, b, cls, min_len):
            pieces.append(_Piece(s0, s1, "motion", arm))
    pieces.sort(key=lambda q: (q.start, q.stop))
    return pieces, speeds


# --------------------------------------------------------------------------- facts


def _dir_words(d: np.ndarray, p: KinParams) -> tuple[str, ...]:
    mags = np.abs(d)
    if float(np.linalg.norm(d)) < p.min_extent_m:
        return ()
    order = np.argsort(-mags)
    return tuple(AXES[i][0 if d[i] > 0 else 1] for i in order
                 if mags[i] >= p.axis_share * mags.max() and mags[i] >= p.min_extent_m * 0.5)


def _rotation(eef: np.ndarray, a: int, b: int, p: KinParams) -> tuple[str, str, float] | None:
    r0, r1 = Rotation.from_quat(eef[a, 3:7]), Rotation.from_quat(eef[b - 1, 3:7])
    rv = (r1 * r0.inv()).as_rotvec()
    deg = float(np.degrees(np.linalg.norm(rv)))
    if deg < p.min_rotation_deg:
        return None
    i = int(np.argmax(np.abs(rv)))
    return ROT_AXES[i], "counterclockwise" if rv[i] > 0 else "clockwise", round(deg, 1)


def _actors(sig: EpisodeSignals, speeds: dict[str, np.ndarray], a: int, b: int,
            main: str, p: KinParams) -> tuple[str, ...]:
    """The main arm plus every other arm that moves comparably, really goes somewhere and
    was commanded to (an arm displaced by contact while its command holds still is not
    acting; without commands the measured motion decides)."""
    energy = {k: float(v[a:b].mean()) if b > a else 0.0 for k, v in speeds.items()}
    top = max(energy.values()) if energy else 0.0
    act = [k for k, e in energy.items() if k != main and top > 0 and e >= 0.35 * top
           and _significant(sig.arms[k], a, b, p) and _commanded(sig.arms[k], a, b, p)]
    return tuple(sorted(set(act) | {main}))


def _commanded(arm: ArmSignals, a: int, b: int, p: KinParams) -> bool:
    """Did the arm's command move in ``[a, b)``? True when the source has no commands.

    Action row t is the target for state t+1, so the window starts one row earlier."""
    a = max(0, a - 1)
    if arm.eef is not None and arm.eef_cmd is not None:
        return _significant(ArmSignals(arm.arm, eef=arm.eef_cmd), a, b, p)
    if arm.eef is None and arm.joints is not None and arm.joints_cmd is not None:
        return _significant(ArmSignals(arm.arm, joints=arm.joints_cmd), a, b, p)
    return True


def _holding(events: list[_Piece], arm: str, t: int) -> bool:
    state = False
    for e in events:
        if e.arm == arm and e.start <= t:
            state = e.kind == "close"
    return state


_EVENT_STEP = {"close": ("grasp", "closing"), "open": ("release", "opening"),
               "close_empty": ("close", "closing"), "open_empty": ("open", "opening")}


def _significant(arm: ArmSignals, a: int, b: int, p: KinParams) -> bool:
    """Did the arm really move in ``[a, b)`` (not sensor noise)?"""
    if arm.eef is not None:
        seg = arm.eef[a:b, :3]
        ext = float(np.max(np.linalg.norm(seg - seg[0], axis=1))) if b > a else 0.0
        rot = _rotation(arm.eef, a, b, p)
        return ext >= p.min_extent_m or rot is not None
    if arm.joints is not None:
        seg = arm.joints[a:b]
        return b > a and float(np.max(np.linalg.norm(seg - seg[0], axis=1))) >= p.min_joint_rad
    return False


def label_pieces(sig: EpisodeSignals, pieces: list[_Piece], speeds: dict[str, np.ndarray],
                 p: KinParams) -> list[KStep]:
    ts = sig.timestamps
    events = [q for q in pieces if q.kind != "motion"]
    steps: list[KStep] = []
    target = sig.objects.get("target")
    for k, q in enumerate(pieces):
        arm_sig = sig.arms[q.arm]
        base = {"start": q.start, "stop": q.stop, "start_s": float(ts[q.start]),
                    "end_s": float(ts[q.stop - 1]), "actors": (q.arm,), "target": target}
        if q.kind in _EVENT_STEP:
            prim, g = _EVENT_STEP[q.kind]
            steps.append(KStep(primitive=prim, gripper_state=g, effector=arm_sig.effector,
                               empty=q.kind.endswith("_empty"), command=q.command, **base))
            continue
        # facts over the piece extended into the still frames around it (slow tails count)
        a = pieces[k - 1].stop if k > 0 else 0
        b = pieces[k + 1].start if k + 1 < len(pieces) else len(ts)
        a, b = min(a, q.start), max(b, q.stop)
        if not _significant(arm_sig, a, b, p):
            continue
        base["actors"] = _actors(sig, speeds, q.start, q.stop, q.arm, p)
        holding = _holding(events, q.arm, q.start)
        nxt = next((e for e in events if e.arm == q.arm and e.start >= q.stop), None)
        prv = next((e for e in reversed(events) if e.arm == q.arm and e.stop <= q.start), None)
        facts: dict[str, Any] = {}
        if arm_sig.eef is not None:
            d = arm_sig.eef[b - 1, :3] - arm_sig.eef[a, :3]
            facts["translation"] = _dir_words(d, p)
            facts["extent_m"] = round(float(np.linalg.norm(d)), 3)
            rot = _rotation(arm_sig.eef, a, b, p)
            if rot:
                facts["rotation_axis"], facts["rotation_direction"], facts["rotation_deg"] = rot
        prim = _primitive(holding, nxt, prv, facts, steps, arm_sig.eef is not None)
        g = "closed" if holding else ("open" if _has_gripper(arm_sig) else None)
        steps.append(KStep(primitive=prim, gripper_state=g, **base, **facts))
    return steps


def _has_gripper(a: ArmSignals) -> bool:
    return a.gripper is not None or a.gripper_cmd is not None


def _primitive(holding: bool, nxt: _Piece | None, prv: _Piece | None, facts: dict,
               done: list[KStep], has_eef: bool) -> str:
    tr = facts.get("translation", ())
    lead = tr[0] if tr else None
    rotating = facts.get("rotation_deg") is not None and facts.get("extent_m", 0) < 0.03
    if holding:
        if rotating:
            return "rotate"
        if lead == "up" and (not done or done[-1].primitive == "grasp"):
            return "lift"
        if lead == "down" and nxt is not None and nxt.kind == "open":
            return "place"
        return "move"
    if nxt is not None and nxt.kind == "close":
        return "approach"
    if prv is not None and prv.kind in ("open", "close_empty"):
        return "retreat"
    if has_eef and lead in ("forward", "backward", "left", "right") and done \
            and done[-1].primitive == "approach":
        return "push"
    if rotating:
        return "rotate"
    return "approach" if not done else "move"


# --------------------------------------------------------------------------- post-processing


def _merge_same(steps: list[KStep], sig: EpisodeSignals, p: KinParams) -> list[KStep]:
    """Merge consecutive approach (or retreat) pieces into one step, except the final
    approach piece before a grasp (the descent or insertion onto the object)."""
    out: list[KStep] = []
    for i, s in enumerate(steps):
        final = (s.primitive == "approach" and i + 1 < len(steps)
                 and steps[i + 1].primitive == "grasp")
        if out and s.primitive == out[-1].primitive and s.primitive in ("approach", "retreat") \
                and s.actors == out[-1].actors and not (final and out[-1].translation
                                                        and s.translation[:1]
                                                        != out[-1].translation[:1]):
            prev = out[-1]
            arm = sig.arms[s.actors[0]] if len(s.actors) == 1 else None
            tr, ext = prev.translation, prev.extent_m
            if arm is not None and arm.eef is not None:
                d = arm.eef[s.stop - 1, :3] - arm.eef[prev.start, :3]
                tr, ext = _dir_words(d, p), round(float(np.linalg.norm(d)), 3)
            out[-1] = replace(prev, stop=s.stop, end_s=s.end_s, translation=tr, extent_m=ext)
        else:
            out.append(s)
    return out


def _merge_simultaneous(steps: list[KStep]) -> list[KStep]:
    """Grasps (or releases) of different arms that overlap in time are one step."""
    out: list[KStep] = []
    for s in steps:
        prev = out[-1] if out else None
        gripping = s.primitive in ("grasp", "release")
        if prev is not None and gripping and s.primitive == prev.primitive \
                and not set(s.actors) & set(prev.actors) and s.start < prev.stop:
            out[-1] = replace(prev, stop=max(prev.stop, s.stop), end_s=max(prev.end_s, s.end_s),
                              actors=tuple(sorted(set(prev.actors) | set(s.actors))))
        else:
            out.append(s)
    return out


def _approach_dirs(steps: list[KStep], sig: EpisodeSignals, p: KinParams) -> list[KStep]:
    """Approach direction: the dominant axis of the last ``approach_m`` of travel before a
    grasp (walking back from the contact point, so pauses and slow tails do not matter)."""
    out = list(steps)
    for i, s in enumerate(out):
        if s.primitive != "approach" or i + 1 >= len(out) or out[i + 1].primitive != "grasp":
            continue
        arm = sig.arms[out[i + 1].actors[0]]
        if arm.eef is None:
            continue
        contact = arm.eef[out[i + 1].start, :3]
        j = out[i + 1].start
        while j > s.start and np.linalg.norm(arm.eef[j, :3] - contact) < p.approach_m:
            j -= 1
        d = contact - arm.eef[j, :3]
        if float(np.linalg.norm(d)) < p.min_extent_m * 0.5:
            continue
        k = int(np.argmax(np.abs(d)))
        out[i] = replace(s, approach=AXES[k][0 if d[k] > 0 else 1])
    return out


def _retries(steps: list[KStep], sig: EpisodeSignals, p: KinParams) -> list[KStep]:
    """Grasp → release without transport → grasp again: the first attempt failed."""
    out = list(steps)
    attempt: dict[str, int] = {}
    grasps = [i for i, s in enumerate(out) if s.primitive == "grasp"]
    for gi, i in enumerate(grasps):
        arm = out[i].actors[0]
        attempt[arm] = attempt.get(arm, 0) + 1
        if attempt[arm] > 1:
            out[i] = replace(out[i], retry=True, attempt=attempt[arm])
        rel = next((j for j in range(i + 1, len(out)) if out[j].primitive == "release"
                    and out[j].actors[0] == arm), None)
        again = next((j for j in grasps[gi + 1:] if out[j].actors[0] == arm), None)
        if rel is None or again is None:
            continue
        if _transport(sig, arm, out[i].start, out[rel].start) < p.retry_max_transport_m:
            out[rel] = replace(out[rel], failure="missed_grasp")
        else:
            attempt[arm] = 0  # a new object or placement, not a retry
    return out


def _transport(sig: EpisodeSignals, arm: str, a: int, b: int) -> float:
    eef = sig.arms[arm].eef
    if eef is None:
        return float("inf") if b - a > 0 else 0.0  # joint-only: cannot tell, no retry claim
    seg = eef[a:max(b, a + 1), :3]
    return float(np.max(np.linalg.norm(seg - seg[0], axis=1)))


def _body(steps: list[KStep], sig: EpisodeSignals, p: KinParams) -> list[KStep]:
    out = []
    for s in steps:
        base = None
        if sig.base is not None:  # over at least half a second (short gripper steps)
            b = max(s.stop, int(np.searchsorted(sig.timestamps, s.start_s + 0.5)))
            b = min(b, len(sig.timestamps))
            d = float(np.max(np.abs(sig.base[b - 1] - sig.base[s.start])))
            base = "moving" if d > 0.02 else "static"
        coord = None
        limbs = [a for a in s.actors if not is_body_part(a)]
        if len(limbs) > 1:
            holds = [a for a in limbs if _still(sig, a, s)]
            gripping = s.primitive in ("grasp", "release")
            coord = ("stabilize_and_act" if holds and len(holds) < len(limbs)
                     and not gripping else "simultaneous")
        out.append(replace(s, base=base, coordination=coord))
    return out


def _still(sig: EpisodeSignals, arm: str, s: KStep) -> bool:
    a = sig.arms[arm]
    x = a.eef[:, :3] if a.eef is not None else a.joints
    if x is None:
        return False
    return float(np.linalg.norm(x[s.stop - 1] - x[s.start])) < 0.01


def _onto(steps: list[KStep], sig: EpisodeSignals, p: KinParams) -> list[KStep]:
    """A release over another object's start position, above it: set down on top of it
    (named on the place step just before, else on the release)."""
    out = list(steps)
    for i, s in enumerate(out):
        arm = sig.arms[s.actors[0]]
        if s.primitive != "release" or s.empty or s.failure or arm.eef is None:
            continue
        tcp = arm.eef[s.start, :3]
        under = [n for n, xyz in sig.landmarks.items()
                 if np.hypot(tcp[0] - xyz[0], tcp[1] - xyz[1]) < p.onto_xy_m
                 and tcp[2] - xyz[2] > p.onto_dz_m]
        if not under:
            continue
        j = i - 1 if i > 0 and out[i - 1].primitive == "place" else i
        out[j] = replace(out[j], onto=under[0])
    return out


def _put_down(steps: list[KStep], sig: EpisodeSignals, p: KinParams) -> list[KStep]:
    """Joint-only arms: the carrying before a release ends with a put-down. The carrying
    ends where the release's command begins (what follows is the hand getting ready to let
    go); the put-down starts where the dominant joint's direction last changes before that
    (no up/down from joint space, so the split follows the joints) and runs to the release."""
    out = list(steps)
    for i in range(len(out) - 1, 0, -1):
        r = out[i]
        arm = sig.arms[r.actors[0]]
        if r.primitive != "release" or r.empty or arm.eef is not None or arm.joints is None:
            continue
        j = i
        while j > 0 and out[j - 1].primitive == "move" and out[j - 1].gripper_state == "closed" \
                and out[j - 1].actors == r.actors:
            j -= 1
        if j == i:
            continue
        cmd = r.command if r.command is not None else r.start
        k = max([m for m in range(j, i) if out[m].start < cmd] or [j])
        out[j:i] = _split_put_down(out[j:i], k - j, cmd, arm.joints, sig.timestamps, p)
    return out


def _split_put_down(block: list[KStep], k: int, cmd: int, q: np.ndarray, ts: np.ndarray,
                    p: KinParams) -> list[KStep]:
    fps = (len(ts) - 1) / max(float(ts[-1] - ts[0]), 1e-6)
    s = block[k]
    cls = _joint_class(q, ts, max(1, round(p.smooth_s * fps)))
    end = max(min(s.stop, cmd), s.start + 1)
    runs = _split_by_direction(s.start, end, cls, max(1, round(p.put_down_min_s * fps)))
    cut = runs[-1][0] if len(runs) > 1 else s.start
    last = block[-1]
    head = block[:k] + ([replace(s, stop=cut, end_s=float(ts[cut - 1]))] if cut > s.start else [])
    return head + [replace(s, primitive="place", start=cut, start_s=float(ts[cut]),
                           stop=last.stop, end_s=last.end_s)]


def _joint_class(q: np.ndarray, ts: np.ndarray, n: int) -> np.ndarray:
    """Per frame: 1 + 2 * (dominant joint) + (its direction), 0 when still."""
    v = _smooth(_rate(q, ts), n)
    j = np.argmax(np.abs(v), axis=1)
    pos = v[np.arange(len(v)), j] > 0
    cls = (1 + 2 * j + pos).astype(np.int16)
    cls[np.linalg.norm(v, axis=1) < KinParams.joint_speed_floor] = 0
    return cls


def annotate_signals(sig: EpisodeSignals, params: KinParams | None = None) -> list[KStep]:
    """The step skeleton of one episode (see the module docstring)."""
    p = params or KinParams()
    if len(sig.timestamps) < 2 or not sig.arms:
        return []
    pieces, speeds = segment(sig, p)
    steps = label_pieces(sig, pieces, speeds, p)
    steps = _merge_same(steps, sig, p)
    steps = _approach_dirs(steps, sig, p)
    steps = _merge_simultaneous(steps)
    steps = _retries(steps, sig, p)
    steps = _put_down(_onto(steps, sig, p), sig, p)
    return _body(steps, sig, p)
