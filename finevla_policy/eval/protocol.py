"""What the evaluation needs from a policy and from the caller, and what one trial is."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

# (recorded observation.state [Ds_raw], observation.environment_state [De]) -> policy state
StateFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
# (canonical action [Da], canonical-ish policy state [Ds]) -> recorded action [Da_raw]
ActionFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@runtime_checkable
class Policy(Protocol):
    """The inference API of a steerable policy (``finevla_policy.load_policy``)."""

    chunk_len: int
    state_dim: int
    action_dim: int

    def predict_chunk(self, state: np.ndarray, instruction: str | list[str],
                      guidance: float = 1.0, seed: int | None = None) -> np.ndarray: ...


@dataclass(frozen=True)
class EnvAdapter:
    """Conversions between the env's recorded layout and the policy's canonical vectors.

    ``state_fn`` maps the recorded ``observation.state`` and ``observation.environment_state``
    (docs/sim.md "Recorded layout") to the policy's state vector; ``action_fn`` maps one
    canonical action (``[Da]``) back to the recorded action layout (TCP target pose xyzw +
    finger target per arm), which :func:`finevla_policy.eval.sim_io.env_action` sends to the
    controller. Both must be picklable (module-level functions / ``functools.partial``) when
    trials run in a process pool.
    """

    state_fn: StateFn
    action_fn: ActionFn


@dataclass(frozen=True)
class EvalConfig:
    """Closed-loop settings.

    exec_steps: the first k actions of each predicted chunk are executed (None: the
    policy's ``exec_horizon``, else the whole
    chunk). max_steps: episode bound (None: the task's ``max_episode_steps``).
    settle_steps: stop early once the env has reported success this many steps in a row
    (0: never stop early). guidance: classifier-free guidance weights, each evaluated side
    by side (1.0 = plain conditional inference).
    """

    exec_steps: int | None = None
    max_steps: int | None = None
    settle_steps: int = 10
    guidance: tuple[float, ...] = (1.0,)
    modes: tuple[str, ...] = ("fg", "raw")

    def __post_init__(self) -> None:
        if self.exec_steps is not None and self.exec_steps < 1:
            raise ValueError(f"EvalConfig.exec_steps must be >= 1, got {self.exec_steps}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"EvalConfig.max_steps must be >= 1, got {self.max_steps}")
        bad = [m for m in self.modes if m not in ("fg", "raw")]
        if bad or not self.modes:
            raise ValueError(f"EvalConfig.modes: expected 'fg' and/or 'raw', got {self.modes}")
        if not self.guidance or any(g <= 0 for g in self.guidance):
            raise ValueError(f"EvalConfig.guidance: weights must be > 0, got {self.guidance}")


@dataclass(frozen=True)
class TrialSpec:
    """One closed-loop trial: a task variant in a scene, with one instruction."""

    task: str  # env id
    variant: str
    factor: str
    ood: bool
    scene_seed: int
    episode: int  # scene number within the task (the pairing key with scene_seed)
    mode: str  # "fg" | "raw"
    instruction: str
    guidance: float = 1.0
    pair: tuple[str, str] | None = None  # the ID variant pair this trial belongs to

    @property
    def trial_id(self) -> str:
        return (f"{self.task}/{self.variant}/{self.episode}/{self.mode}"
                f"/g{self.guidance:g}")


@dataclass
class TrialResult:
    """What one trial measured (one row of trials.parquet)."""

    spec: TrialSpec
    steps: int
    seconds: float
    success_end: bool
    success_once: bool
    subgoals: list[tuple[str, bool, bool]] = field(default_factory=list)  # name, done, critical
    credit: float = 0.0
    critical_done: bool = False
    followed: bool = False
    reading: str = ""  # what the factor detector read (e.g. "red_cube", "left", "-87.0")
    policy_seconds: float = 0.0
    env_seconds: float = 0.0
    error: str = ""
