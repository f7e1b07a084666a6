"""Write HDF5 demonstration files in each layout as its project documents it (tests, docs).

- :func:`write_libero` / :func:`write_robomimic`: robomimic's dataset structure
  (``data/demo_N/{obs/*, actions, states, rewards, dones}``, ``num_samples`` per demo,
  ``data.attrs["env_args"]`` as JSON, ``total``) with LIBERO's observation keys
  (``joint_states``, ``ee_states``, ``gripper_states``, ``agentview_rgb`` ...) and its
  ``problem_info`` attribute holding the ``language_instruction``, or robomimic's own keys
  (``robot0_eef_pos`` ...).
- :func:`write_aloha`: ACT's ``record_sim_episodes.py`` layout, one ``episode_N.hdf5`` per
  episode: ``/observations/{qpos, qvel, images/<cam>}``, ``/action``, root attribute ``sim``;
  with ``compress=True`` the images are JPEG rows padded with zeros, ``compress_len`` per
  camera and frame, and the root attribute ``compress`` (as ACT's compressed variant).
- :func:`record_maniskill`: a real recording by ``mani_skill.utils.wrappers.RecordEpisode``
  of a FineVLA suite env (state only, ``obs_mode="state_dict"``).

Motions are smooth curves: arm joints ``q(t)`` and the matching absolute targets (the next
state), a gripper closing half way.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from finevla_pipeline.sources.robot_bags import frame_image, joint_motion, jpeg, motion_scale


def _motion(n: int, fps: float, phase: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n + 1) / fps
    q, fing = joint_motion(t, phase, close_at=n / fps / 2, scale=motion_scale(0, int(phase * 10)))
    return q, fing


def _libero_demo(g, n: int, ep: int, image: int, libero: bool) -> None:
    import h5py  # noqa: F401 - the group g is an h5py.Group

    q, fing = _motion(n, 20.0, 0.5 * ep)
    pos = np.stack([0.4 + 0.1 * np.sin(q[:, 0]), 0.1 * np.cos(q[:, 1]), 0.3 + 0.05 * q[:, 2]], 1)
    rotvec = np.stack([np.full(n + 1, np.pi), 0.1 * q[:, 3], 0.1 * q[:, 4]], 1)
    grip = np.stack([fing, -fing], 1)
    obs = g.create_group("obs")
    if libero:
        obs["joint_states"] = q[:n]
        obs["ee_states"] = np.concatenate([pos, rotvec], 1)[:n]
        obs["ee_pos"], obs["ee_ori"] = pos[:n], rotvec[:n]
        obs["gripper_states"] = grip[:n]
        cams = ("agentview_rgb", "eye_in_hand_rgb")
    else:
        from scipy.spatial.transform import Rotation

        obs["robot0_joint_pos"] = q[:n]
        obs["robot0_eef_pos"] = pos[:n]
        obs["robot0_eef_quat"] = Rotation.from_rotvec(rotvec[:n]).as_quat()
        obs["robot0_gripper_qpos"] = grip[:n]
        cams = ("agentview_image",)
    for c, cam in enumerate(cams):
        obs.create_dataset(cam, data=np.stack([frame_image(k, (image, image), ep + c)
                                               for k in range(n)]), compression="gzip")
    # OSC_POSE: normalised delta position / axis-angle, gripper -1 open .. +1 close
    delta = np.concatenate([np.diff(pos, axis=0) / 0.05, np.diff(rotvec, axis=0) / 0.5], 1)
    g["actions"] = np.concatenate([delta, np.where(fing[1:] > 0.02, -1.0, 1.0)[:, None]], 1)
    g["states"] = np.concatenate([q[:n], pos[:n]], 1)
    g["rewards"] = np.zeros(n)
    g["dones"] = np.r_[np.zeros(n - 1), 1].astype(np.uint8)
    g.attrs["num_samples"] = n
    g.attrs["model_file"] = "<mujoco/>"


def write_libero(path: str | Path, n_demos: int = 3, length: int = 40, image: int = 32,
                 instruction: str = "put the black bowl on the plate", libero: bool = True,
                 lengths: tuple[int, ...] = ()) -> Path:
    """A LIBERO (``libero=True``) or robomimic demo file with ``n_demos`` demos."""
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        total = 0
        for ep in range(n_demos):
            n = lengths[ep] if lengths else length
            _libero_demo(data.create_group(f"demo_{ep}"), n, ep, image, libero)
            total += n
        env_args = {"env_name": "Libero_Tabletop_Manipulation" if libero else "Lift",
                    "type": 1, "env_kwargs": {"control_freq": 20, "robots": ["Panda"]}}
        data.attrs["env_args"] = json.dumps(env_args)
        data.attrs["total"] = total
        if libero:
            data.attrs["problem_info"] = json.dumps({
                "problem_name": "libero_tabletop_manipulation",
                "domain_name": "robosuite", "language_instruction": instruction})
            data.attrs["bddl_file_name"] = "put_the_black_bowl_on_the_plate.bddl"
    return path


def write_robomimic(path: str | Path, n_demos: int = 3, length: int = 40, image: int = 32) -> Path:
    return write_libero(path, n_demos, length, image, libero=False)


def write_aloha(out_dir: str | Path, n_episodes: int = 2, length: int = 60, image: int = 48,
                compress: bool = False, cameras: tuple[str, ...] = ("top",)) -> list[Path]:
    """ACT / ALOHA episodes ``episode_<i>.hdf5`` (14 dims: per arm 6 joints + gripper)."""
    import h5py

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ep in range(n_episodes):
        q, fing = _motion(length, 50.0, 0.4 * ep)
        grip = (fing / 0.04)[:, None]  # normalised, 1 = open
        arm = np.concatenate([q[:, :6], grip, -q[:, :6], grip], 1)
        frames = [frame_image(k, (image, int(image * 4 / 3)), ep) for k in range(length)]
        path = out / f"episode_{ep}.hdf5"
        with h5py.File(path, "w", rdcc_nbytes=1024 ** 2 * 2) as root:
            root.attrs["sim"] = True
            obs = root.create_group("observations")
            obs["qpos"], obs["qvel"] = arm[:length], np.zeros((length, 14))
            imgs = obs.create_group("images")
            for cam in cameras:
                _aloha_images(root, imgs, cam, frames, compress)
            root["action"] = arm[1:]
            if compress:
                root.attrs["compress"] = True
        paths.append(path)
    return paths


def _aloha_images(root, imgs, cam: str, frames: list[np.ndarray], compress: bool) -> None:
    if not compress:
        imgs.create_dataset(cam, data=np.stack(frames), dtype="uint8",
                            chunks=(1, *frames[0].shape))
        return
    enc = [np.frombuffer(jpeg(f, quality=50), np.uint8) for f in frames]
    pad = max(len(e) for e in enc)
    rows = np.zeros((len(enc), pad), np.uint8)
    for i, e in enumerate(enc):
        rows[i, : len(e)] = e
    imgs.create_dataset(cam, data=rows, dtype="uint8", chunks=(1, pad))
    lens = root.require_dataset("compress_len", shape=(1, len(enc)), dtype="int64")
    lens[0] = [len(e) for e in enc]


def record_maniskill(out_dir: str | Path, env_id: str = "FineVLA-Color-v1", episodes: int = 3,
                     steps: int = 15) -> Path:
    """Record ``episodes`` short episodes of a FineVLA suite env with ManiSkill's
    ``RecordEpisode`` (state only); the TCP target moves along a small arc and the gripper
    closes half way. Returns the ``trajectory.h5`` path."""
    from finevla_policy.sim import envs  # noqa: I001 - first: it sets Vulkan up before SAPIEN loads

    import gymnasium as gym
    from mani_skill.utils.wrappers import RecordEpisode
    from scipy.spatial.transform import Rotation

    env = gym.make(env_id, obs_mode="state_dict", render_backend="none",
                   max_episode_steps=steps)
    env = RecordEpisode(env, str(out_dir), save_trajectory=True, save_video=False,
                        trajectory_name="trajectory", record_reward=False)
    base = np.array(envs.SINGLE_BASE)
    try:
        for ep in range(episodes):
            env.reset(seed=ep)
            start = env.unwrapped.tcp_pose()
            rot = Rotation.from_quat(start[3:7]).as_rotvec()
            for k in range(steps):
                s = (k + 1) / steps
                pos = start[:3] - base + np.array([0.05 * s, 0.04 * np.sin(np.pi * s + ep), -0.03 * s])
                grip = 0.04 if k < steps // 2 else -0.01
                env.step(np.concatenate([pos, rot, [grip]]).astype(np.float32))
    finally:
        env.close()
    return Path(out_dir) / "trajectory.h5"
