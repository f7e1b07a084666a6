"""Flow matching over the action chunk.

Time convention (pinned by tests/policy/test_flow.py): **t = 0 is pure noise, t = 1 is the
data**. ``x_t = t * action + (1 - t) * noise``; the network predicts the velocity
``v = action - noise``; sampling integrates ``dx/dt = v`` from t = 0 to t = 1 with K Euler
steps. (GR00T uses this direction; openpi's pi0 runs the other way.) Training times are
``t = t_max * (1 - s)``, ``s ~ Beta(beta_a, beta_b)``: with the defaults (1.5, 1) the noisy
end gets more weight.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from finevla_policy.heads import ActionHead, TrunkOutput, masked_mean
from finevla_policy.heads.flow.configuration_flow import FlowConfig


def interpolate(action: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """x_t for t of shape [B] (t = 0 -> noise, t = 1 -> action)."""
    t = t.view(-1, *([1] * (action.ndim - 1)))
    return t * action + (1.0 - t) * noise


def sample_time(cfg: FlowConfig, n: int, generator: torch.Generator | None = None,
                device: str | torch.device = "cpu") -> torch.Tensor:
    """Training times [n] in [0, t_max]: ``t_max * (1 - s)``, s ~ Beta(a, b); drawn by
    inverse transform of uniforms from ``generator`` so the run is reproducible."""
    u = torch.rand(n, generator=generator, device=device, dtype=torch.float64)
    s = _beta_icdf(u, cfg.beta_a, cfg.beta_b)
    return (cfg.t_max * (1.0 - s)).float()


def _beta_icdf(u: torch.Tensor, a: float, b: float, iters: int = 60) -> torch.Tensor:
    """Beta(a, b) quantile by bisection on the regularised incomplete beta (scipy-free,
    deterministic, float64). Exact closed forms for b == 1 or a == 1."""
    if b == 1.0:
        return u.pow(1.0 / a)
    if a == 1.0:
        return 1.0 - (1.0 - u).pow(1.0 / b)
    from scipy.special import betaincinv

    return torch.from_numpy(betaincinv(a, b, u.cpu().numpy())).to(u.device)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
    args = (t.float() * 1000.0)[:, None] * freqs[None]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


class DiTBlock(nn.Module):
    """adaLN-zero self-attention + cross-attention to the trunk + MLP."""

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm_x = nn.LayerNorm(d)
        self.cross = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d))
        self.ada = nn.Linear(d, 6 * d)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)

    def forward(self, x, temb, ctx, ctx_pad):
        s1, b1, g1, s2, b2, g2 = self.ada(temb)[:, None].chunk(6, dim=-1)
        h = self.norm1(x) * (1 + s1) + b1
        x = x + g1 * self.attn(h, h, h, need_weights=False)[0]
        h = self.norm_x(x)
        x = x + self.cross(h, ctx, ctx, key_padding_mask=ctx_pad, need_weights=False)[0]
        h = self.norm2(x) * (1 + s2) + b2
        return x + g2 * self.mlp(h)


class FlowHead(ActionHead):
    def __init__(self, cfg: FlowConfig, d_model: int, chunk_len: int, action_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        d = d_model
        self.action_in = nn.Linear(action_dim, d)
        self.pos = nn.Parameter(torch.randn(chunk_len, d) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(DiTBlock(d, cfg.dit_heads) for _ in range(cfg.dit_layers))
        self.norm_out = nn.LayerNorm(d, elementwise_affine=False)
        self.ada_out = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, action_dim)
        for m in (self.ada_out, self.out):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def velocity(self, x_t: torch.Tensor, t: torch.Tensor, trunk: TrunkOutput) -> torch.Tensor:
        """Predicted velocity [B, H, Da] at noisy chunk x_t and time t [B]."""
        temb = self.time_mlp(timestep_embedding(t, self.pos.shape[1]))
        x = self.action_in(x_t) + self.pos[None]
        for blk in self.blocks:
            x = blk(x, temb, trunk.tokens, trunk.pad)
        shift, scale = self.ada_out(temb)[:, None].chunk(2, dim=-1)
        return self.out(self.norm_out(x) * (1 + scale) + shift)

    def loss(self, trunk, target, valid, generator=None):
        b = target.shape[0]
        noise = torch.randn(target.shape, generator=generator, device=target.device)
        t = sample_time(self.cfg, b, generator, target.device)
        v = self.velocity(interpolate(target, noise, t), t, trunk)
        return masked_mean((v - (target - noise)).pow(2), valid)

    def sample(self, cond, uncond, guidance, generator=None):
        b, h = cond.queries.shape[:2]
        x = torch.randn((b, h, self.out.out_features), generator=generator,
                        device=cond.queries.device)
        k = self.cfg.num_steps
        for i in range(k):
            t = torch.full((b,), i / k, device=x.device)
            v = self.velocity(x, t, cond)
            if uncond is not None and guidance != 1.0:
                vu = self.velocity(x, t, uncond)
                v = vu + guidance * (v - vu)
            x = x + v / k
        return x
