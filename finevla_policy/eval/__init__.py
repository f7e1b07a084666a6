"""Closed-loop steerability evaluation in the sim suite (SPEC §10).

Modules: ``protocol`` (the policy Protocol, env adapters, trial plans), ``sim_io``
(recorded observation / action layout of the suite's envs), ``rollout`` (one chunked trial),
``scoring`` (subgoals, factor followed), ``stats`` (Wilson intervals, steerability S, paired
bootstrap, the per-factor table), ``runner`` (trial plans, the process pool), ``media``
(rollout GIFs and thumbnails), ``doubles`` (test doubles, named as such).

This package never imports ``finevla_pipeline``: the caller passes the state/action
conversions (:class:`~finevla_policy.eval.protocol.EnvAdapter`) built from a source's field map.
"""

from finevla_policy.eval.protocol import EnvAdapter, EvalConfig, Policy, TrialSpec

__all__ = ["EnvAdapter", "EvalConfig", "Policy", "TrialSpec"]
