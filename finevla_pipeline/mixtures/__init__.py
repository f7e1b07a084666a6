"""FG:Raw training mixtures (SPEC §9): ``load_manifest(data_root, ratio)`` and friends.

Library code only (the asset is ``finevla_pipeline.assets.mixtures.training_mixtures``);
names are imported lazily so the config validator can import :mod:`.ratios` cheaply.
"""

from __future__ import annotations

from typing import Any

from finevla_pipeline.mixtures.ratios import RATIO_KEYS, Ratio, parse_ratio

_LAZY = {
    "load_manifest": "build", "load_stats": "build", "build_mixture": "build",
    "write_mixture": "build", "mixture_dir": "build", "manifest_path": "build",
    "bench_split": "pool", "is_bench": "pool", "episode_pool": "pool",
    "MissingInputError": "pool", "MixtureError": "manifest", "check_fraction": "sampling",
    "draw_epoch": "sampling",
}

__all__ = ["RATIO_KEYS", "MissingInputError", "MixtureError", "Ratio", "bench_split",
           "build_mixture", "check_fraction", "draw_epoch", "episode_pool", "is_bench",
           "load_manifest", "load_stats", "manifest_path", "mixture_dir", "parse_ratio",
           "write_mixture"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
