"""Write real LeRobot v3.0 datasets with known, smooth motions (tests, benchmarks, demo).

The dataset is made with ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
``finalize``, so it is exactly what LeRobot itself writes. Motions are closed-form:

- joints: ``q_j(t) = a_j sin(2π f t + φ_j)`` (phase per episode, seeded);
- end-effector: a circle in x-y, a slow rise in z, a rotation about z plus a fixed tilt;
- gripper: a smooth sigmoid from open to closed in the middle of the episode.

Actions are absolute targets for the next state (``action[t] = state[t+1]``, the last one
repeats), encoded in the slice's tag with ``canonical.canonicalize``'s inverse encoders, so
any field map (every state and action tag) can be written.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from finevla_pipeline.config import FieldMap, SliceSpec, VecRef

STATE_KEY = "observation.state"
ACTION_KEY = "action"
CAMERA_KEY = "observation.images.cam_main"


def default_field_map() -> FieldMap:
    """A single 6-DoF arm + 1-dof gripper, EEF pose in the state and an abs_euler action."""
    return FieldMap(
        description="synthetic single arm: joints, gripper, EEF pose (quat state, euler action)",
        slices=[
            SliceSpec(name="arm", kind="joint", state=VecRef(start=0, stop=6, tag="abs_joint"),
                      action=VecRef(start=0, stop=6, tag="abs_joint")),
            SliceSpec(name="gripper", kind="gripper", state=VecRef(start=6, stop=7, tag="abs_joint"),
                      action=VecRef(start=6, stop=7, tag="abs_joint")),
            SliceSpec(name="eef", kind="eef", state=VecRef(start=7, stop=14, tag="abs_quat"),
                      action=VecRef(start=7, stop=13, tag="abs_euler")),
        ],
    )


@dataclass(frozen=True)
class SyntheticSpec:
    """What to write. ``black_episodes`` get an all-black video (for the video gate)."""

    n_episodes: int = 4
    length: int = 60
    fps: int = 30
    task: str = "move the arm along a smooth arc"
    seed: int = 0
    video: bool = False
    image_size: int = 32
    black_episodes: tuple[int, ...] = ()
    field_map: FieldMap = field(default_factory=default_field_map)
    lengths: tuple[int, ...] = ()  # per-episode lengths; empty = ``length`` for all


def _width(fm: FieldMap, role: str) -> int:
    refs = [getattr(s, role) for s in fm.slices if getattr(s, role) is not None]
    return max((r.stop for r in refs), default=0)


def canonical_motion(sl: SliceSpec, n: int, fps: int, rng: np.random.Generator) -> np.ndarray:
    """Canonical absolute values of one slice, shape (n, d): joints, [p, quat_xyzw], [0, 1]."""
    t = np.arange(n) / fps
    if sl.kind == "joint":
        d = (sl.state or sl.action).width  # type: ignore[union-attr]
        amp = rng.uniform(0.2, 0.8, d)
        phase = rng.uniform(0, 2 * np.pi, d)
        freq = rng.uniform(0.2, 0.5, d)
        return amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    if sl.kind == "gripper":
        d = (sl.state or sl.action).width  # type: ignore[union-attr]
        s = 1.0 / (1.0 + np.exp(-(t - t[-1] / 2) * 8.0 / max(t[-1], 1e-6)))
        return np.repeat(s[:, None], d, axis=1)
    r0, w = rng.uniform(0.1, 0.2), rng.uniform(0.3, 0.6)
    pos = np.stack([0.4 + r0 * np.cos(w * t), r0 * np.sin(w * t), 0.2 + 0.05 * t], axis=1)
    tilt = Rotation.from_euler("xy", rng.uniform(-0.4, 0.4, 2))
    rot = Rotation.from_euler("z", (rng.uniform(-1, 1) + 0.5 * t)[:, None]) * tilt
    q = rot.as_quat()  # xyzw
    q[q[:, 3] < 0] *= -1
    return np.concatenate([pos, q], axis=1)


def encode_slice(sl: SliceSpec, role: str, canon: np.ndarray) -> np.ndarray:
    """Encode canonical absolute values of a slice into its state or action tag.

    Uses the canonical module's own inverse encoders, so every state and action tag works.
    """
    from finevla_pipeline.canonical import canonicalize as cz

    if role == "state":
        return cz.encode_state(canon, sl)
    target = np.concatenate([canon[1:], canon[-1:]], axis=0)  # action t -> state t+1
    return cz.encode_action(target, canon if sl.state is not None else None, sl)


def episode_vectors(spec: SyntheticSpec, ep: int, n: int) -> tuple[dict[str, np.ndarray], dict]:
    """Raw (encoded) vectors and canonical values of one episode."""
    rng = np.random.default_rng([spec.seed, ep])
    fm = spec.field_map
    out = {STATE_KEY: np.zeros((n, _width(fm, "state"))),
           ACTION_KEY: np.zeros((n, _width(fm, "action")))}
    canon: dict[str, np.ndarray] = {}
    for sl in fm.slices:
        canon[sl.name] = canonical_motion(sl, n, spec.fps, rng)
        for role in ("state", "action"):
            ref = getattr(sl, role)
            if ref is not None:
                key = ref.key or (STATE_KEY if role == "state" else ACTION_KEY)
                out[key][:, ref.start:ref.stop] = encode_slice(sl, role, canon[sl.name])
    return out, canon


def _frame_image(spec: SyntheticSpec, ep: int, i: int, n: int) -> np.ndarray:
    s = spec.image_size
    if ep in spec.black_episodes:
        return np.zeros((s, s, 3), np.uint8)
    x = np.linspace(0, 1, s)
    img = np.empty((s, s, 3), np.uint8)
    img[..., 0] = (80 + 120 * x[None, :]).astype(np.uint8)
    img[..., 1] = (80 + 120 * x[:, None]).astype(np.uint8)
    img[..., 2] = np.uint8(60 + 120 * i / max(n - 1, 1))
    return img


def features(spec: SyntheticSpec) -> dict:
    fm = spec.field_map
    feats: dict = {
        STATE_KEY: {"dtype": "float32", "shape": (_width(fm, "state"),), "names": None},
        ACTION_KEY: {"dtype": "float32", "shape": (_width(fm, "action"),), "names": None},
    }
    if spec.video:
        s = spec.image_size
        feats[CAMERA_KEY] = {"dtype": "video", "shape": (s, s, 3),
                             "names": ["height", "width", "channel"]}
    return feats


def write_dataset(out_dir: str | Path, spec: SyntheticSpec | None = None,
                  repo_id: str = "finevla/synthetic") -> Path:
    """Write ``spec`` as a LeRobot v3.0 dataset at ``out_dir`` (replaced if present)."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    spec = spec or SyntheticSpec()
    out = Path(out_dir)
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ds = LeRobotDataset.create(repo_id, fps=spec.fps, features=features(spec), root=out,
                               robot_type="synthetic", use_videos=spec.video,
                               rgb_encoder=RGBEncoderConfig(vcodec="h264") if spec.video else None)
    for ep in range(spec.n_episodes):
        n = spec.lengths[ep] if spec.lengths else spec.length
        vecs, _ = episode_vectors(spec, ep, n)
        for i in range(n):
            frame = {k: v[i].astype(np.float32) for k, v in vecs.items()}
            frame["task"] = spec.task
            if spec.video:
                frame[CAMERA_KEY] = _frame_image(spec, ep, i, n)
            ds.add_frame(frame)
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    return out
