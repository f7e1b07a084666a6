"""FineVLA steerable policy (encoders, heads, training, evaluation) and the sim suite.

Inference entry point::

    policy = load_policy("data/policies/1:2/oft")
    chunk = policy.predict_chunk(state, "pick up the red cube", guidance=1.0, seed=0)
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from finevla_policy.inference import SteerablePolicy

__all__ = ["load_policy"]


def load_policy(path: str | Path, device: str = "cpu") -> "SteerablePolicy":
    """Load a checkpoint folder (model.safetensors, config.json, normalisation stats)."""
    from finevla_policy.inference import SteerablePolicy

    return SteerablePolicy.load(Path(path), device=device)
