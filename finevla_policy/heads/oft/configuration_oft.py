from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


@dataclass
class OFTConfig:
    """mlp_hidden: width of the regression MLP (0 = 2 * d_model); mlp_layers >= 1."""

    mlp_hidden: int = 0
    mlp_layers: int = 2

    def __post_init__(self) -> None:
        if self.mlp_layers < 1:
            raise ValueError(f"oft: mlp_layers ({self.mlp_layers}) must be >= 1")
        if self.mlp_hidden < 0:
            raise ValueError(f"oft: mlp_hidden ({self.mlp_hidden}) must be >= 0")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OFTConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        if unknown := sorted(set(d) - names):
            raise ValueError(f"oft head: unknown option(s) {unknown}; known: {sorted(names)}")
        return cls(**d)
