"""Flow matching over the action chunk.

Time convention (pinned by tests/policy/test_flow.py): **t = 0 is pure noise, t = 1 is the
data**. ``x_t = t * action + (1 - t) * noise``; the network predicts the velocity
``v = action - noise``; sampling integrates ``dx/dt = v`` from t = 0 to t = 1 in K steps
(``FlowConfig.solver``: Euler, one velocity per step, or the explicit midpoint rule, two;
the second-order rule keeps the sampled spread with far fewer evaluations, see
docs/evaluation.md "Speed"). (GR00T uses this direction; openpi's pi0 runs the other way.)
Training times are ``t = t_max * (1 - s)``, ``s ~ Beta(beta_a, beta_b)``: with the defaults
(1.5, 1) the noisy end gets more weight.

Inference does not call :meth:`FlowHead.velocity` per step: :meth:`FlowHead.prepare` caches,
once per chunk, everything that does not depend on the noisy chunk (the cross-attention keys
and values of the trunk tokens, the adaLN modulations of every evaluation time, the padding
mask; cond and uncond stacked into one batch for guidance), so a step runs only the DiT's
per-token work. ``tests/policy/test_flow_fast.py`` pins it to :meth:`velocity`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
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

    def cross_kv(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The cross-attention keys and values of the trunk tokens, [B, heads, S, d/heads]:
        they do not depend on the noisy chunk, so a sampler computes them once."""
        d = ctx.shape[-1]
        w, b = self.cross.in_proj_weight, self.cross.in_proj_bias
        k = F.linear(ctx, w[d:2 * d], b[d:2 * d])
        v = F.linear(ctx, w[2 * d:], b[2 * d:])
        return _split(k, self.cross.num_heads), _split(v, self.cross.num_heads)

    def fast(self, x: torch.Tensor, mod: tuple[torch.Tensor, ...], kv: tuple,
             mask: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` with the modulations ``mod`` (six [1, 1, d], the scales as
        ``1 + s``) and the keys/values ``kv`` precomputed; ``mask`` [B, 1, 1, S] is the
        additive attention mask (-inf on padding). Fused ops: one dispatch where forward
        has two (each costs more than the arithmetic at these sizes)."""
        sc1, b1, g1, sc2, b2, g2 = mod
        d = x.shape[-1]
        h = torch.addcmul(b1, F.layer_norm(x, (d,), eps=self.norm1.eps), sc1)
        x = torch.addcmul(x, g1, _self_attention(self.attn, h))
        q = F.linear(self.norm_x(x), self.cross.in_proj_weight[:d], self.cross.in_proj_bias[:d])
        att = F.scaled_dot_product_attention(_split(q, self.cross.num_heads), *kv,
                                             attn_mask=mask)
        x = x + self.cross.out_proj(_merge(att))
        h = torch.addcmul(b2, F.layer_norm(x, (d,), eps=self.norm2.eps), sc2)
        return torch.addcmul(x, g2, self.mlp(h))


def _split(x: torch.Tensor, heads: int) -> torch.Tensor:
    b, n, d = x.shape
    return x.view(b, n, heads, d // heads).transpose(1, 2)


def _merge(x: torch.Tensor) -> torch.Tensor:
    b, h, n, e = x.shape
    return x.transpose(1, 2).reshape(b, n, h * e)


def _self_attention(mha: nn.MultiheadAttention, h: torch.Tensor) -> torch.Tensor:
    """``mha(h, h, h)`` (no mask) through one fused projection and SDPA."""
    b, t, d = h.shape
    n = mha.num_heads
    qkv = F.linear(h, mha.in_proj_weight, mha.in_proj_bias).view(b, t, 3, n, d // n)
    q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)
    return mha.out_proj(_merge(F.scaled_dot_product_attention(q, k, v)))


@dataclass
class Conditioning:
    """What :meth:`FlowHead.prepare` caches for one chunk: per block the trunk's keys and
    values, the additive attention mask, the adaLN modulations per evaluation time, and
    ``split``: the batch size of the cond half when cond and uncond are stacked (0: cond
    only)."""

    kv: list[tuple[torch.Tensor, torch.Tensor]]
    mask: torch.Tensor
    mods: dict[float, tuple[list[tuple[torch.Tensor, ...]], tuple[torch.Tensor, torch.Tensor]]]
    split: int
    guidance: float


def _stack_trunks(cond: TrunkOutput, uncond: TrunkOutput) -> tuple[torch.Tensor, torch.Tensor]:
    """cond and uncond tokens in one batch, the shorter padded (pad = True there)."""
    s = max(cond.tokens.shape[1], uncond.tokens.shape[1])
    toks, pads = [], []
    for tr in (cond, uncond):
        extra = s - tr.tokens.shape[1]
        toks.append(F.pad(tr.tokens, (0, 0, 0, extra)))
        pads.append(F.pad(tr.pad, (0, extra), value=True))
    return torch.cat(toks), torch.cat(pads)


def _scales_plus_one(parts: tuple[torch.Tensor, ...], at: tuple[int, ...]) -> list:
    """adaLN modulations with the scales at positions ``at`` stored as ``1 + s``."""
    return [1 + p if i in at else p for i, p in enumerate(parts)]


def solver_times(solver: str, k: int) -> list[float]:
    """Every time the sampler evaluates the velocity at (Euler: i/k; midpoint: i/k and
    (i + 1/2)/k), in order."""
    if solver == "euler":
        return [i / k for i in range(k)]
    return [t for i in range(k) for t in (i / k, (i + 0.5) / k)]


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
        """Predicted velocity [B, H, Da] at noisy chunk x_t and time t [B] (training; the
        sampler uses the cached :meth:`prepare` / :meth:`fast_velocity`, pinned equal)."""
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

    def prepare(self, cond: TrunkOutput, uncond: TrunkOutput | None, guidance: float,
                times: list[float]) -> Conditioning:
        """Cache the chunk-independent work of every velocity evaluation at ``times``."""
        guided = uncond is not None and guidance != 1.0
        ctx, pad = _stack_trunks(cond, uncond) if guided else (cond.tokens, cond.pad)
        mask = torch.zeros(pad.shape, device=ctx.device).masked_fill(pad, float("-inf"))
        kv = [blk.cross_kv(ctx) for blk in self.blocks]
        uniq = list(dict.fromkeys(times))  # python floats: the keys the sampler looks up
        temb = self.time_mlp(timestep_embedding(torch.tensor(uniq, device=ctx.device),
                                                self.pos.shape[1]))
        per_block = [_scales_plus_one(blk.ada(temb)[:, None, None].chunk(6, dim=-1), (0, 3))
                     for blk in self.blocks]
        out = _scales_plus_one(self.ada_out(temb)[:, None, None].chunk(2, dim=-1), (1,))
        mods = {t: ([tuple(m[j] for m in pb) for pb in per_block], (out[0][j], out[1][j]))
                for j, t in enumerate(uniq)}
        return Conditioning(kv, mask[:, None, None, :], mods,
                            cond.tokens.shape[0] if guided else 0, float(guidance))

    def fast_velocity(self, x: torch.Tensor, t: float, c: Conditioning) -> torch.Tensor:
        """The (guided) velocity at ``x`` [B, H, Da] and scalar time ``t`` from the cache."""
        blocks_mod, (shift, scale) = c.mods[t]
        h = self.action_in(torch.cat([x, x]) if c.split else x) + self.pos[None]
        for blk, mod, kv in zip(self.blocks, blocks_mod, c.kv, strict=True):
            h = blk.fast(h, mod, kv, c.mask)
        v = self.out(torch.addcmul(shift, F.layer_norm(h, (h.shape[-1],), eps=self.norm_out.eps),
                                   scale))
        if not c.split:
            return v
        vc, vu = v[: c.split], v[c.split:]
        return vu + c.guidance * (vc - vu)

    @torch.inference_mode()
    def sample(self, cond, uncond, guidance, generator=None):
        b, h = cond.queries.shape[:2]
        x = torch.randn((b, h, self.out.out_features), generator=generator,
                        device=cond.queries.device)
        k, solver = self.cfg.num_steps, self.cfg.solver
        c = self.prepare(cond, uncond, guidance, solver_times(solver, k))
        return integrate(x, lambda y, t: self.fast_velocity(y, t, c), k, solver)


def integrate(x: torch.Tensor, field: Callable[[torch.Tensor, float], torch.Tensor], k: int,
              solver: str) -> torch.Tensor:
    """x(1) from x(0) = ``x`` along ``field(x, t)``, ``k`` steps of ``solver`` (the field is
    called at exactly the floats of :func:`solver_times`)."""
    times, dt = solver_times(solver, k), 1.0 / k
    if solver == "euler":
        for t in times:
            x = x + dt * field(x, t)
        return x
    for t, mid in zip(times[::2], times[1::2], strict=True):  # the slope at the half step
        x = x + dt * field(x + 0.5 * dt * field(x, t), mid)
    return x
