"""ManiSkill 3 environments of the steerability suite, built from primitives only.

Importing this module registers ``FineVLA-*-v1`` with ManiSkill/gymnasium. Every env takes
``variant=`` (see :mod:`finevla_policy.sim.tasks`); the scene does not depend on it, so one
seed gives the same layout for all variants of a task. ``info["success"]`` is the variant's
success: the final configuration plus, where the factor is about the execution (approach
side, active arm), what the sim saw during the episode.

Quaternions from SAPIEN are wxyz; everything this package writes is xyzw (see
:func:`wxyz_to_xyzw`).
"""

from __future__ import annotations

from finevla_policy.sim import vulkan

vulkan.configure()

import numpy as np
import sapien
import torch
from mani_skill.agents.multi_agent import MultiAgent
from mani_skill.envs import sapien_env
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SimConfig
from transforms3d.euler import euler2quat

from finevla_policy.sim.tasks import CONTROL_FREQ, TaskSpec, Variant, get_task

CUBE = 0.02  # cube half size (m)
ZONE_R = 0.055  # target zone radius (m)
SIM_FREQ = 100
COLORS = {"red": [0.85, 0.1, 0.1, 1], "blue": [0.1, 0.2, 0.85, 1],
          "green": [0.1, 0.7, 0.2, 1], "yellow": [0.9, 0.8, 0.1, 1],
          "wood": [0.75, 0.6, 0.4, 1]}
SINGLE_BASE = (-0.615, 0.0, 0.0)
BIMANUAL_BASES = {"left": (-0.56, 0.26, 0.0), "right": (-0.56, -0.26, 0.0)}
HOME_QPOS = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.04, 0.04])
# retracted (TCP ~0.38 m in front of the base, 0.33 m up): the idle arm stays out of the way
BIMANUAL_HOME_QPOS = np.array([0.0, -0.5, 0.0, -2.6, 0.0, 2.1, np.pi / 4, 0.04, 0.04])


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """SAPIEN's (w, x, y, z) -> canonical (x, y, z, w), with w >= 0."""
    q = np.asarray(q, dtype=np.float64)
    out = np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)
    return np.where(out[..., 3:4] < 0, -out, out)


def pose_xyzw(pose) -> np.ndarray:
    """A SAPIEN/ManiSkill pose (batch of one) -> [x, y, z, qx, qy, qz, qw]."""
    raw = pose.raw_pose if hasattr(pose, "raw_pose") else None
    if raw is not None:
        raw = raw.detach().cpu().numpy().reshape(-1, 7)[0].astype(np.float64)
        p, q = raw[:3], raw[3:]
    else:
        p, q = np.asarray(pose.p, dtype=np.float64), np.asarray(pose.q, dtype=np.float64)
    return np.concatenate([p, wxyz_to_xyzw(q)])


def yaw_of_xyzw(q: np.ndarray) -> float:
    x, y, z, w = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


# -- render device ----------------------------------------------------------------------
_ORIG_PARSE = sapien_env.parse_sim_and_render_backend


def _parse_backend(sim_backend, render_backend):
    """Accept ``render_backend="pci:<bus id>"`` (lavapipe shows up as one).

    ManiSkill 3.0.1 splits the backend string on ':' and maps "cpu" to a SAPIEN device that
    cannot render; SAPIEN's own default device (the Vulkan ICD's) renders fine.
    """
    if isinstance(render_backend, str) and render_backend.startswith("pci:"):
        info = _ORIG_PARSE(sim_backend, "none")
        info.render_device = sapien.Device(render_backend)
        info.render_backend = render_backend
        return info
    return _ORIG_PARSE(sim_backend, render_backend)


sapien_env.parse_sim_and_render_backend = _parse_backend


def default_render_backend() -> str:
    """The device SAPIEN picks by itself (a GPU if there is one, else lavapipe)."""
    if torch.cuda.is_available():
        return "gpu"
    return str(sapien.render.RenderSystem().device)


# -- scene pieces -----------------------------------------------------------------------
def _build_zone(scene, name: str, color) -> object:
    builder = scene.create_actor_builder()
    builder.add_cylinder_visual(
        radius=ZONE_R, half_length=0.0005,
        material=sapien.render.RenderMaterial(base_color=color),
        pose=sapien.Pose(q=euler2quat(0, np.pi / 2, 0)))
    builder.initial_pose = sapien.Pose(p=[0, 0, 0.0005])
    return builder.build_kinematic(name=name)


def _build_bar(scene, name: str) -> object:
    """A 10 x 4 x 4 cm bar with a red tip at its +x end (so a half turn is visible)."""
    half = [0.05, CUBE, CUBE]
    builder = scene.create_actor_builder()
    builder.add_box_collision(half_size=half)
    builder.add_box_visual(half_size=[0.04, CUBE, CUBE], pose=sapien.Pose(p=[-0.01, 0, 0]),
                           material=sapien.render.RenderMaterial(base_color=COLORS["wood"]))
    builder.add_box_visual(half_size=[0.0101, CUBE + 1e-4, CUBE + 1e-4],
                           pose=sapien.Pose(p=[0.04, 0, 0]),
                           material=sapien.render.RenderMaterial(base_color=COLORS["red"]))
    builder.initial_pose = sapien.Pose(p=[0, 0, CUBE])
    return builder.build(name=name)


class PrimitiveTableSceneBuilder(TableSceneBuilder):
    """ManiSkill's table scene with a plain box for the table and a small floor.

    Same geometry and robot placement as :class:`TableSceneBuilder` (surface at z = 0), but
    no mesh file: a textured table mesh is what makes lavapipe slow to render.
    """

    TABLE_HALF = (2.418 / 2, 1.209 / 2, 0.9196429 / 2)

    def build(self):
        from mani_skill.utils.building.ground import build_ground

        builder = self.scene.create_actor_builder()
        half = self.TABLE_HALF
        builder.add_box_collision(pose=sapien.Pose(p=[0, 0, half[2]]), half_size=half)
        builder.add_box_visual(pose=sapien.Pose(p=[0, 0, half[2]]), half_size=half,
                               material=sapien.render.RenderMaterial(
                                   base_color=[0.62, 0.52, 0.42, 1], roughness=0.9))
        builder.initial_pose = sapien.Pose(p=[-0.12, 0, -0.9196429], q=euler2quat(0, 0, np.pi / 2))
        self.table = builder.build_kinematic(name="table-workspace")
        self.table_length, self.table_width, self.table_height = 1.209, 2.418, 0.9196429
        self.ground = build_ground(self.scene, floor_width=8, altitude=-self.table_height)
        self.scene_objects = [self.table, self.ground]


class FineVLAEnv(BaseEnv):
    """Shared scene (table, one Panda, cameras) and bookkeeping of the suite's envs."""

    SUPPORTED_ROBOTS = ["panda"]  # noqa: RUF012 (ManiSkill class attribute)
    task: TaskSpec
    object_names: tuple[str, ...] = ()
    zone_names: tuple[str, ...] = ()
    arm_names: tuple[str, ...] = ("main",)

    def __init__(self, *args, variant: str | None = None, robot_uids="panda",
                 robot_init_qpos_noise=0.02, camera_size: int = 128,
                 cameras: tuple[str, ...] | list[str] | None = None, **kwargs):
        self.variant: Variant = self.task.variant(variant or self.task.variants[0].name)
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.camera_size = int(camera_size)
        self.camera_uids = None if cameras is None else tuple(cameras)
        if "render_backend" not in kwargs:  # probing the default asks Vulkan for a device
            kwargs["render_backend"] = default_render_backend()
        kwargs.setdefault("control_mode", "pd_ee_pose")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ManiSkill hooks ----------------------------------------------------------------
    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=SIM_FREQ, control_freq=CONTROL_FREQ)

    @property
    def _default_sensor_configs(self):
        cams = self._cameras()
        known = [c.uid for c in cams]
        if self.camera_uids is None:
            return cams
        bad = [u for u in self.camera_uids if u not in known]
        if bad:
            raise ValueError(f"{self.task.env_id}: unknown camera(s) {bad}; known: {known}")
        return [c for c in cams if c.uid in self.camera_uids]

    def _cameras(self) -> list[CameraConfig]:
        s = self.camera_size
        front = sapien_utils.look_at(eye=[0.3, 0.0, 0.34], target=[-0.12, 0.0, 0.0])
        side = sapien_utils.look_at(eye=[-0.05, 0.42, 0.32], target=[-0.05, 0.0, 0.03])
        return [CameraConfig("base_camera", front, s, s, 1.25, 0.01, 100),
                CameraConfig("side_camera", side, s, s, 1.25, 0.01, 100)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.55, 0.35, 0.5], target=[-0.1, 0.0, 0.05])
        return CameraConfig("render_camera", pose, 384, 384, 1.0, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(SINGLE_BASE)))

    def _load_scene(self, options: dict):
        self.table_scene = PrimitiveTableSceneBuilder(self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        self.objects = self._build_objects()
        self.zones = {n: _build_zone(self.scene, n, COLORS["green"]) for n in self.zone_names}

    def _build_objects(self) -> dict[str, object]:
        raise NotImplementedError

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)
            self._init_robots()
            rng = self._episode_rng
            for name, (x, y, z, yaw) in self._layout(rng).items():
                actor = self.objects.get(name) or self.zones[name]
                actor.set_pose(Pose.create_from_pq(p=torch.tensor([[x, y, z]], dtype=torch.float32),
                                                   q=torch.tensor(np.array([euler2quat(0, 0, yaw)]),
                                                                  dtype=torch.float32)))
            self._start_pose = {n: pose_xyzw(a.pose) for n, a in self.objects.items()}
            self._grasped_by = {a: set() for a in self.arm_names}
            self._approach_at_grasp: dict[str, np.ndarray] = {}
            self._tcp_hist: dict[str, list[np.ndarray]] = {a: [] for a in self.arm_names}

    def _init_robots(self) -> None:
        pass

    def _layout(self, rng) -> dict[str, tuple[float, float, float, float]]:
        """Object and zone poses (x, y, z, yaw) for this episode."""
        raise NotImplementedError

    # state helpers -------------------------------------------------------------------
    def arm_agents(self) -> dict[str, object]:
        return {"main": self.agent}

    def object_pose(self, name: str) -> np.ndarray:
        return pose_xyzw(self.objects[name].pose)

    def zone_xy(self, name: str) -> np.ndarray:
        return pose_xyzw(self.zones[name].pose)[:2]

    def tcp_pose(self, arm: str = "main") -> np.ndarray:
        return pose_xyzw(self.arm_agents()[arm].tcp.pose)

    def is_grasping(self, arm: str, obj: str) -> bool:
        """The sim's grasp test (finger contact forces); False before the first step."""
        if int(self.elapsed_steps[0]) == 0:
            return False
        return bool(self.arm_agents()[arm].is_grasping(self.objects[obj])[0])

    def _track(self) -> None:
        """Per-step bookkeeping the factor checks need (grasp events, approach direction)."""
        for arm in self.arm_names:
            hist = self._tcp_hist[arm]
            hist.append(self.tcp_pose(arm)[:3])
            del hist[:-12]
            for obj in self.object_names:
                if obj not in self._grasped_by[arm] and self.is_grasping(arm, obj):
                    self._grasped_by[arm].add(obj)
                    self._approach_at_grasp.setdefault(obj, np.array(hist))

    def in_zone(self, obj: str, zone: str) -> bool:
        p = self.object_pose(obj)
        return bool(np.linalg.norm(p[:2] - self.zone_xy(zone)) < ZONE_R and p[2] < CUBE * 1.6)

    def released(self, obj: str) -> bool:
        return not any(self.is_grasping(a, obj) for a in self.arm_names)

    def evaluate(self):
        # contact forces are stale right after a reset (no physics step yet): skip step 0
        if hasattr(self, "_grasped_by") and int(self.elapsed_steps[0]) > 0:
            self._track()
            ok = self._success()
        else:
            ok = False
        return {"success": torch.tensor([bool(ok)], device=self.device)}

    def _success(self) -> bool:
        raise NotImplementedError

    def compute_dense_reward(self, obs, action, info):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return info["success"].float()

    def _get_obs_extra(self, info: dict):
        return {}


def _register(cls):
    task = cls.task
    return register_env(task.env_id, max_episode_steps=task.max_episode_steps)(cls)


@_register
class ColorEnv(FineVLAEnv):
    task = get_task("FineVLA-Color-v1")
    object_names = ("red_cube", "blue_cube")
    zone_names = ("zone",)

    def _build_objects(self):
        return {n: actors.build_cube(self.scene, half_size=CUBE, color=COLORS[n.split("_")[0]],
                                     name=n, initial_pose=sapien.Pose(p=[0, 0, CUBE]))
                for n in self.object_names}

    def _layout(self, rng):
        x = 0.04 + rng.uniform(-0.03, 0.03)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        dy = rng.uniform(0.07, 0.1)
        return {"red_cube": (x + rng.uniform(-0.02, 0.02), side * dy, CUBE, rng.uniform(-0.7, 0.7)),
                "blue_cube": (x + rng.uniform(-0.02, 0.02), -side * dy, CUBE, rng.uniform(-0.7, 0.7)),
                "zone": (-0.14 + rng.uniform(-0.02, 0.02), rng.uniform(-0.05, 0.05), 0.0005, 0.0)}

    def _success(self):
        t = self.variant.params["target"]
        return self.in_zone(t, "zone") and self.released(t)


@_register
class ApproachEnv(FineVLAEnv):
    task = get_task("FineVLA-Approach-v1")
    object_names = ("block",)
    BLOCK_HALF = (CUBE, CUBE, 0.05)

    def _build_objects(self):
        return {"block": actors.build_box(self.scene, half_sizes=list(self.BLOCK_HALF),
                                          color=COLORS["yellow"], name="block",
                                          initial_pose=sapien.Pose(p=[0, 0, 0.05]))}

    def _layout(self, rng):
        # a horizontal hand low over the table is near the Panda's reach: keep it close
        return {"block": (-0.02 + rng.uniform(-0.04, 0.04), -0.05 + rng.uniform(-0.03, 0.03),
                          self.BLOCK_HALF[2], rng.uniform(-0.3, 0.3))}

    def approach_direction(self) -> str | None:
        from finevla_policy.sim.detectors import classify_approach

        hist = self._approach_at_grasp.get("block")
        return None if hist is None else classify_approach(hist)

    def _success(self):
        lifted = self.object_pose("block")[2] > self.BLOCK_HALF[2] + 0.05
        return bool(lifted and self.approach_direction() == self.variant.params["approach"])


@_register
class RotateEnv(FineVLAEnv):
    task = get_task("FineVLA-Rotate-v1")
    object_names = ("bar",)

    def _build_objects(self):
        return {"bar": _build_bar(self.scene, "bar")}

    def _layout(self, rng):
        return {"bar": (0.03 + rng.uniform(-0.04, 0.04), rng.uniform(-0.05, 0.05), CUBE,
                        rng.uniform(-0.5, 0.5))}

    def yaw_change_deg(self) -> float:
        d = yaw_of_xyzw(self.object_pose("bar")[3:]) - yaw_of_xyzw(self._start_pose["bar"][3:])
        return float(np.degrees((d + np.pi) % (2 * np.pi) - np.pi))

    def _success(self):
        want = self.variant.params["angle_deg"]
        p = self.object_pose("bar")
        return bool(abs(self.yaw_change_deg() - want) < 25 and p[2] < CUBE * 1.5
                    and self.released("bar"))


@_register
class StackEnv(ColorEnv):
    task = get_task("FineVLA-Stack-v1")
    zone_names = ()

    def _layout(self, rng):
        lay = super()._layout(rng)
        lay.pop("zone")
        return lay

    def _success(self):
        top, base = self.variant.params["target"], self.variant.params["base"]
        pt, pb = self.object_pose(top), self.object_pose(base)
        on = np.linalg.norm(pt[:2] - pb[:2]) < CUBE and abs(pt[2] - pb[2] - 2 * CUBE) < 0.008
        return bool(on and self.released(top))


@_register
class PoseEnv(FineVLAEnv):
    """The Rotate task's bar lying across the table (long axis along y), a zone to the right.

    Standing it up turns the hand to point along -y (the Approach task's side-grasp pose,
    which the Panda reaches low over the table); the bar's red tip starts at +y or -y
    (random), so the standing bar has its red tip down or up.
    """

    task = get_task("FineVLA-Pose-v1")
    object_names = ("bar",)
    zone_names = ("zone",)

    def _build_objects(self):
        return {"bar": _build_bar(self.scene, "bar")}

    def _layout(self, rng):
        tip = np.pi / 2 if rng.uniform() < 0.5 else -np.pi / 2
        return {"bar": (0.06 + rng.uniform(-0.025, 0.025), 0.08 + rng.uniform(-0.025, 0.025),
                        CUBE, tip + rng.uniform(-0.3, 0.3)),
                "zone": (-0.04 + rng.uniform(-0.02, 0.02), -0.05 + rng.uniform(-0.02, 0.02),
                         0.0005, 0.0)}

    def bar_pose(self) -> str:
        from finevla_policy.sim.detectors import classify_pose

        return classify_pose(self.object_pose("bar")[3:])

    def _success(self):
        p = self.object_pose("bar")
        want = self.variant.params["pose"]
        rest_z = 0.05 if want == "upright" else CUBE
        return bool(np.linalg.norm(p[:2] - self.zone_xy("zone")) < ZONE_R
                    and abs(p[2] - rest_z) < 0.008 and self.bar_pose() == want
                    and self.released("bar"))


@_register
class ArmEnv(FineVLAEnv):
    """Two Pandas side by side (bases at y = +-0.26 facing +x): "left" is +y."""

    task = get_task("FineVLA-Arm-v1")
    SUPPORTED_ROBOTS = [("panda", "panda")]  # noqa: RUF012
    object_names = ("cube",)
    zone_names = ("left_zone", "right_zone")
    arm_names = ("left", "right")

    def __init__(self, *args, robot_uids=("panda", "panda"), **kwargs):
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    def _cameras(self) -> list[CameraConfig]:
        s = self.camera_size
        front = sapien_utils.look_at(eye=[0.4, 0.0, 0.42], target=[-0.12, 0.0, 0.0])
        back = sapien_utils.look_at(eye=[-0.95, 0.0, 0.75], target=[0.05, 0.0, 0.0])
        return [CameraConfig("base_camera", front, s, s, np.pi / 2.2, 0.01, 100),
                CameraConfig("side_camera", back, s, s, np.pi / 2.5, 0.01, 100)]

    def _load_agent(self, options: dict):
        BaseEnv._load_agent(self, options, [sapien.Pose(p=list(BIMANUAL_BASES["left"])),
                                            sapien.Pose(p=list(BIMANUAL_BASES["right"]))])

    def _build_objects(self):
        return {"cube": actors.build_cube(self.scene, half_size=CUBE, color=COLORS["red"],
                                          name="cube", initial_pose=sapien.Pose(p=[0, 0, CUBE]))}

    def arm_agents(self) -> dict[str, object]:
        agent: MultiAgent = self.agent
        return {"left": agent.agents[0], "right": agent.agents[1]}

    def _init_robots(self) -> None:
        rng = self._episode_rng
        for arm, agent in self.arm_agents().items():
            q = BIMANUAL_HOME_QPOS + rng.normal(0, self.robot_init_qpos_noise, len(HOME_QPOS))
            q[-2:] = 0.04
            agent.reset(torch.tensor(q[None], dtype=torch.float32))
            agent.robot.set_pose(sapien.Pose(p=list(BIMANUAL_BASES[arm])))

    def _layout(self, rng):
        return {"cube": (0.06 + rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), CUBE,
                         rng.uniform(-0.7, 0.7)),
                "left_zone": (-0.03 + rng.uniform(-0.02, 0.02), 0.19 + rng.uniform(-0.02, 0.02),
                              0.0005, 0.0),
                "right_zone": (-0.03 + rng.uniform(-0.02, 0.02), -0.19 + rng.uniform(-0.02, 0.02),
                               0.0005, 0.0)}

    def _success(self):
        p = self.variant.params
        other = "right" if p["arm"] == "left" else "left"
        used = "cube" in self._grasped_by[p["arm"]] and "cube" not in self._grasped_by[other]
        return bool(used and self.in_zone("cube", p["zone"]) and self.released("cube"))


ENV_CLASSES = {c.task.env_id: c for c in (ColorEnv, ApproachEnv, RotateEnv, StackEnv, PoseEnv,
                                                 ArmEnv)}


def make_env(task: str, variant: str | None = None, seed: int | None = None, *,
             cameras: tuple[str, ...] | list[str] = (), image_size: int = 128, **kwargs):
    """Make one env of the suite (gymnasium-wrapped, single env, CPU physics).

    ``cameras`` empty -> state only (no rendering at all). With ``seed`` the env is reset once
    so the first observation is ready; reset again with the same seed for the same scene.
    """
    import gymnasium as gym

    spec = get_task(task)
    obs_mode = "rgb" if cameras else "state"
    env = gym.make(spec.env_id, variant=variant, obs_mode=obs_mode, camera_size=image_size,
                   cameras=tuple(cameras), render_backend=default_render_backend() if cameras else "none", **kwargs)
    if seed is not None:
        env.reset(seed=seed)
    return env
