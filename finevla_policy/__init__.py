"""FineVLA steerable policy (encoders, heads, training, evaluation) and the sim suite.

Inference entry point::

    policy = load_policy("data/policies/1:2/oft")
    chunk = policy.predict_chunk(state, "pick up the red cube", guidance=1.0, seed=0)
    # a policy with a camera path also takes images={camera: rgb} (policy.cameras)
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from finevla_policy.inference import SteerablePolicy

__all__ = ["load_policy"]


def load_policy(path: str | Path, device: str = "cpu",
                text_cache_dir: str | Path | None = None) -> SteerablePolicy:
    """Load a checkpoint folder (model.safetensors, config.json, normalisation stats).
    ``text_cache_dir``: read/write instruction features there instead of keeping the
    encoder's output only in memory."""
    from finevla_policy.inference import SteerablePolicy

    cache = None if text_cache_dir is None else Path(text_cache_dir)
    return SteerablePolicy.load(Path(path), device=device, text_cache_dir=cache)
