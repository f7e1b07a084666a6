from __future__ import annotations

import torch
from torch import nn

from finevla_policy.heads import ActionHead, TrunkOutput, masked_mean
from finevla_policy.heads.oft.configuration_oft import OFTConfig


class OFTHead(ActionHead):
    """Each of the H query outputs regresses its own action through a shared MLP; the chunk
    comes out in one pass. Guidance: ``uncond + w (cond - uncond)`` on the chunk."""

    uses_context_tokens = False

    def __init__(self, cfg: OFTConfig, d_model: int, chunk_len: int, action_dim: int) -> None:
        super().__init__()
        hidden = cfg.mlp_hidden or 2 * d_model
        layers: list[nn.Module] = [nn.LayerNorm(d_model)]
        width = d_model
        for _ in range(cfg.mlp_layers - 1):
            layers += [nn.Linear(width, hidden), nn.GELU()]
            width = hidden
        layers.append(nn.Linear(width, action_dim))
        self.mlp = nn.Sequential(*layers)

    def forward(self, trunk: TrunkOutput) -> torch.Tensor:
        return self.mlp(trunk.queries)

    def loss(self, trunk, target, valid, generator=None):
        return masked_mean((self(trunk) - target).abs(), valid)

    def sample(self, cond, uncond, guidance, generator=None):
        out = self(cond)
        if uncond is not None and guidance != 1.0:
            base = self(uncond)
            out = base + guidance * (out - base)
        return out
