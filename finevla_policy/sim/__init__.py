"""ManiSkill steerability suite: tasks with paired variants, scripted demos, recording.

Modules: ``tasks`` (catalogue, no SAPIEN), ``envs`` (ManiSkill envs, ``make_env``),
``scripted``/``programs`` (waypoint demos), ``rollout`` (run one demo), ``facts`` (ten-dimension
ground truth), ``detectors`` (factor detectors from sim state), ``recording``/``dataset``
(LeRobot v3.0 + ``ground_truth.parquet``; ``generate_dataset`` is the pipeline entry),
``render`` (frame strips), ``evaluate`` (detector agreement, success rates), ``cli``.
Importing ``envs`` configures Vulkan first (see ``vulkan``).
"""


def make_env(task: str, variant: str | None = None, seed: int | None = None, **kwargs):
    """See :func:`finevla_policy.sim.envs.make_env` (imported lazily: it loads SAPIEN)."""
    from finevla_policy.sim.envs import make_env as _make_env

    return _make_env(task, variant, seed, **kwargs)
