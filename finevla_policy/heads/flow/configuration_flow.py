from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

SOLVERS = ("midpoint", "euler")


@dataclass
class FlowConfig:
    """dit_layers / dit_heads: the DiT's depth and heads (width = d_model);
    num_steps: K integration steps at inference; solver: ``midpoint`` (two velocity
    evaluations per step, second order) or ``euler`` (one, first order); beta_a, beta_b,
    t_max: training time ``t = t_max * (1 - s)``, ``s ~ Beta(beta_a, beta_b)`` (t = 0 noise,
    t = 1 data). num_steps and solver only act at inference: a trained checkpoint can be
    sampled with other values (docs/evaluation.md "Speed" measures the trade-off)."""

    dit_layers: int = 2
    dit_heads: int = 4
    num_steps: int = 3
    solver: str = "midpoint"
    beta_a: float = 1.5
    beta_b: float = 1.0
    t_max: float = 0.999

    def __post_init__(self) -> None:
        if self.num_steps < 1:
            raise ValueError(f"flow: num_steps ({self.num_steps}) must be >= 1")
        if self.solver not in SOLVERS:
            raise ValueError(f"flow: solver {self.solver!r} is not one of {list(SOLVERS)}")
        if self.dit_layers < 1:
            raise ValueError(f"flow: dit_layers ({self.dit_layers}) must be >= 1")
        if self.beta_a <= 0 or self.beta_b <= 0:
            raise ValueError(f"flow: beta_a ({self.beta_a}) and beta_b ({self.beta_b}) "
                             "must be > 0")
        if not 0 < self.t_max <= 1:
            raise ValueError(f"flow: t_max ({self.t_max}) must be in (0, 1]")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FlowConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        if unknown := sorted(set(d) - names):
            raise ValueError(f"flow head: unknown option(s) {unknown}; known: {sorted(names)}")
        return cls(**d)
