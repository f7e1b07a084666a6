"""A real ``smoke``-preset checkpoint trained by the policy's own trainer on scripted demos
of the suite (state through the same field-map adapter the evaluation uses), for the
end-to-end evaluation tests. Independent of the mixtures / policy_checkpoints assets."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet


def scripted_training_set(adapter, tasks=("color",), episodes: int = 2,
                          cameras: tuple[str, ...] = (), image_size: int = 64) -> TrainingSet:
    from finevla_policy.eval.doubles import demo_canonical_actions
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.recording import demo_arrays
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.tasks import get_task

    eps, rows = [], []
    for key in tasks:
        task = get_task(key)
        env = make_env(task.env_id, cameras=cameras, image_size=image_size)
        for var in [v for v in task.variants if not v.ood]:
            for e in range(episodes):
                demo = run_demo(env, var, 500 + e, cameras=cameras)
                arr = demo_arrays(demo)
                state = np.stack([adapter.state_fn(s, o) for s, o in zip(
                    arr["observation.state"], arr["observation.environment_state"])])
                i = len(eps)
                images = {c: np.ascontiguousarray(demo.images[c][:len(state)].transpose(0, 3, 1, 2))
                          for c in cameras}  # T H W 3 -> T 3 S S
                eps.append(EpisodeArrays(f"sim/{i}", state.astype(np.float32),
                                         demo_canonical_actions(demo), images=images))
                rows += [ManifestRow(i, var.fg_instruction, 0.5, "fg"),
                         ManifestRow(i, task.raw_instruction, 0.5, "raw")]
        env.close()
    return TrainingSet(eps, rows, source="sim")


def train_smoke_checkpoint(out_dir: Path, adapter, head: str = "oft",
                           image_encoder: str = "none", seed: int = 0, **kw) -> Path:
    """``cameras=(...)`` in ``kw`` trains the camera path with ``image_encoder``; ``seed``
    is the trainer seed."""
    import dataclasses

    from finevla_policy.config import preset
    from finevla_policy.train import train_policy

    pcfg, tcfg = preset("smoke", head, None, {"seed": seed})
    if kw.get("cameras"):
        pcfg = dataclasses.replace(pcfg, cameras=list(kw["cameras"]), image_encoder=image_encoder,
                                   image_size=kw.get("image_size", 64))
    train_policy(scripted_training_set(adapter, **kw), out_dir, pcfg, tcfg,
                 out_dir.parent / "text_cache", progress=False)
    return out_dir
