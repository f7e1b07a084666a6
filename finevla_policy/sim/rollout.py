"""Run one scripted demo in an env and collect its frames, sim log and outcome."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from finevla_policy.sim.detectors import SimLog, detect_factors
from finevla_policy.sim.programs import PROGRAMS
from finevla_policy.sim.scripted import Executor, StepMark, Strategy, sample_strategy
from finevla_policy.sim.tasks import TaskSpec, Variant, get_task


@dataclass
class Demo:
    """One recorded demo. Arrays are per control step (frame), poses xyzw.

    qpos: Float[np.ndarray, "T A 7"]; tcp: Float[np.ndarray, "T A 7"];
    gripper: Float[np.ndarray, "T A"] (mean finger joint, 0.04 open .. 0 closed);
    action: Float[np.ndarray, "T A 8"] (TCP target pose xyzw + finger target);
    objects: Float[np.ndarray, "T O 7"]; images: camera -> UInt8[np.ndarray, "T H W 3"].
    """

    task: TaskSpec
    variant: Variant
    seed: int
    strategy: Strategy
    arms: tuple[str, ...]
    object_names: tuple[str, ...]
    qpos: np.ndarray
    tcp: np.ndarray
    gripper: np.ndarray
    action: np.ndarray
    objects: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    steps: list[StepMark] = field(default_factory=list)
    success: bool = False
    log: SimLog | None = None
    detected: dict = field(default_factory=dict)
    scene: dict = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.qpos.shape[0])


class _Collector:
    def __init__(self, arms, objects, cameras):
        self.arms, self.objects, self.cameras = arms, objects, cameras
        self.rows: dict[str, list] = {k: [] for k in ("qpos", "tcp", "gripper", "action",
                                                       "objects", "grasp")}
        self.images: dict[str, list] = {c: [] for c in cameras}

    def __call__(self, ex: Executor, action: dict[str, np.ndarray]) -> None:
        u = ex.u
        agents = u.arm_agents()
        q = [agents[a].robot.get_qpos()[0].cpu().numpy().astype(np.float64) for a in self.arms]
        self.rows["qpos"].append([x[:7] for x in q])
        self.rows["gripper"].append([float(x[7:9].mean()) for x in q])
        self.rows["tcp"].append([u.tcp_pose(a) for a in self.arms])
        self.rows["action"].append([action[a] for a in self.arms])
        self.rows["objects"].append([u.object_pose(o) for o in self.objects])
        self.rows["grasp"].append([[u.is_grasping(a, o) for o in self.objects] for a in self.arms])
        for c in self.cameras:
            img = ex.obs["sensor_data"][c]["rgb"][0].cpu().numpy()
            self.images[c].append(img.astype(np.uint8))


def run_demo(env, variant: str | Variant, seed: int, *, strategy: Strategy | None = None,
             rng: np.random.Generator | None = None, cameras: tuple[str, ...] = ()) -> Demo:
    """Reset ``env`` with ``seed``, run the variant's scripted program, return the demo.

    ``env`` comes from :func:`finevla_policy.sim.envs.make_env` (its variant is switched
    here, the scene only depends on the seed). The strategy is drawn from ``rng`` (default:
    seeded by ``seed``) unless given.
    """
    u = env.unwrapped
    task = get_task(u.task.env_id)
    var = task.variant(variant) if isinstance(variant, str) else variant
    u.variant = var
    rng = rng if rng is not None else np.random.default_rng(seed)
    st = strategy or sample_strategy(task, var, rng)
    obs, _ = env.reset(seed=seed)
    arms = tuple(u.arm_names)
    col = _Collector(arms, tuple(u.object_names), tuple(cameras))
    ex = Executor(env, arms, col, fps=u.control_freq, obs=obs)
    PROGRAMS[task.env_id](ex, st, dict(var.params))
    ex.finish()
    arr = {k: np.asarray(v) for k, v in col.rows.items()}
    log = SimLog(arms=arms, objects=tuple(u.object_names), tcp=arr["tcp"], obj=arr["objects"],
                 grasp=arr["grasp"].astype(bool), grip_cmd=arr["action"][:, :, 7],
                 zones={z: u.zone_xy(z) for z in u.zone_names})
    success = bool(ex.info.get("success", np.array([False]))[0]) if ex.info else False
    scene = {"objects": {o: u._start_pose[o].tolist() for o in u.object_names},
             "zones": {z: u.zone_xy(z).tolist() for z in u.zone_names}}
    return Demo(task=task, variant=var, seed=seed, strategy=st, arms=arms,
                object_names=tuple(u.object_names), qpos=arr["qpos"], tcp=arr["tcp"],
                gripper=arr["gripper"], action=arr["action"], objects=arr["objects"],
                images={c: np.stack(v) for c, v in col.images.items() if v},
                steps=ex.steps, success=success, log=log,
                detected=detect_factors(task.env_id, log), scene=scene)
