"""Action-head registry: ``PolicyConfig.head`` selects one by name.

Each head lives in ``heads/<name>/`` as ``configuration_<name>.py`` (a dataclass of its own
options, validated) and ``modeling_<name>.py`` (an :class:`ActionHead` subclass). A head
sees the trunk's output tokens and returns a loss in training and a chunk at inference.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

_REGISTRY: dict[str, str] = {
    "oft": "finevla_policy.heads.oft",
    "flow": "finevla_policy.heads.flow",
}


def head_names() -> list[str]:
    return sorted(_REGISTRY)


@dataclass
class TrunkOutput:
    """tokens: Float[Tensor, "B S d"] every trunk output token;
    pad: Bool[Tensor, "B S"] True on padding; queries: Float[Tensor, "B H d"] the H action
    query outputs (the last H tokens)."""

    tokens: torch.Tensor | None
    pad: torch.Tensor
    queries: torch.Tensor


class ActionHead(nn.Module):
    """Base class. ``target`` and the returned chunks are normalised actions [B, H, Da];
    ``valid`` is Bool[Tensor, "B H"] (False beyond the episode end: no loss there).

    ``uses_context_tokens``: whether the head reads ``TrunkOutput.tokens`` (every output
    token). A head that reads only the queries lets the trunk's last layer skip the
    instruction and observation rows (``tokens`` is then None)."""

    uses_context_tokens: bool = True

    def loss(self, trunk: TrunkOutput, target: torch.Tensor, valid: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        raise NotImplementedError

    def sample(self, cond: TrunkOutput, uncond: TrunkOutput | None, guidance: float,
               generator: torch.Generator | None = None) -> torch.Tensor:
        raise NotImplementedError


def _module(name: str):
    if name not in _REGISTRY:
        raise ValueError(f"unknown head {name!r}; registered heads: {head_names()}")
    return importlib.import_module(_REGISTRY[name])


def head_config(name: str, options: dict[str, Any]):
    """The head's validated configuration dataclass built from ``options``."""
    return _module(name).CONFIG_CLASS.from_dict(options)


def make_head(name: str, options: dict[str, Any], d_model: int, chunk_len: int,
              action_dim: int) -> ActionHead:
    mod = _module(name)
    return mod.HEAD_CLASS(head_config(name, options), d_model, chunk_len, action_dim)


def masked_mean(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean of x [B, H, D] over valid (B, H) positions and all D."""
    w = valid.to(x.dtype)[..., None].expand_as(x)
    return (x * w).sum() / w.sum().clamp(min=1.0)
