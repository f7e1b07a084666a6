"""The steerable policy network: FiLM-conditioned observation encoder, a bidirectional
transformer trunk over [instruction tokens, observation tokens, H action queries], and a
registered action head.

Language enters twice, so the policy cannot ignore it: the pooled instruction vector
FiLM-modulates every observation token, and the instruction's token states sit in the
trunk's sequence. With probability ``lang_dropout`` a training sample gets the learned
*null instruction* instead (one null token, a null pooled vector); at inference that null
branch is the unconditional model of classifier-free guidance.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import nn

from finevla_policy.config import PolicyConfig
from finevla_policy.heads import TrunkOutput, make_head
from finevla_policy.trunk import Trunk


@dataclass
class Batch:
    """state: Float[Tensor, "B Ds"] normalised; text: Float[Tensor, "B L 384"];
    text_mask: Bool[Tensor, "B L"] (True = token); pooled: Float[Tensor, "B 384"];
    action: Float[Tensor, "B H Da"] normalised targets; valid: Bool[Tensor, "B H"];
    images (camera path): UInt8[Tensor, "B C 3 S S"] frames (small_cnn) or
    Float16[Tensor, "B C P 1280"] cached frozen features (efficientnet_lite0), C cameras."""

    state: torch.Tensor
    text: torch.Tensor
    text_mask: torch.Tensor
    pooled: torch.Tensor
    action: torch.Tensor | None = None
    valid: torch.Tensor | None = None
    images: torch.Tensor | None = None

    def to(self, device: str | torch.device) -> Batch:
        return Batch(*(None if v is None else v.to(device) for v in
                       (self.state, self.text, self.text_mask, self.pooled, self.action,
                        self.valid, self.images)))


def state_groups(cfg: PolicyConfig) -> list[tuple[int, int]]:
    """Slices of the state vector that become one observation token each (the layout's
    groups in order; the whole vector when there is no layout)."""
    if not cfg.state_layout:
        return [(0, cfg.state_dim)]
    spans = sorted((int(a), int(b)) for a, b in cfg.state_layout.values())
    if spans[0][0] != 0 or spans[-1][1] != cfg.state_dim or any(
            s[1] != n[0] for s, n in itertools.pairwise(spans)):
        raise ValueError(f"state_layout {cfg.state_layout} does not tile [0, {cfg.state_dim})")
    return spans


class ObservationEncoder(nn.Module):
    """One token per state group: Linear -> FiLM(pooled instruction) -> GELU -> Linear."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.groups = state_groups(cfg)
        d = cfg.d_model
        self.inp = nn.ModuleList(nn.Linear(b - a, d) for a, b in self.groups)
        self.out = nn.ModuleList(nn.Linear(d, d) for _ in self.groups)
        self.film = nn.Linear(cfg.text_dim, 2 * d * len(self.groups))
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)
        self.act = nn.GELU()

    def forward(self, state: torch.Tensor, pooled: torch.Tensor) -> torch.Tensor:
        gb = self.film(pooled).view(state.shape[0], len(self.groups), 2, -1)
        toks = []
        for i, (a, b) in enumerate(self.groups):
            h = self.inp[i](state[:, a:b])
            h = h * (1 + gb[:, i, 0]) + gb[:, i, 1]
            toks.append(self.out[i](self.act(h)))
        return torch.stack(toks, dim=1)


class SmallCNN(nn.Module):
    """Trainable encoder of uint8 frames [N, 3, S, S] (S = 64..128): four stride-2 3x3
    convs (GroupNorm, GELU), then average-pooled to grid x grid cells ->
    [N, grid^2, width]. Pixels are scaled to [-1, 1] here, on the model's device."""

    def __init__(self, grid: int, width: int = 64) -> None:
        super().__init__()
        chans = [3, 16, 32, width, width]
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise(chans):
            layers += [nn.Conv2d(a, b, 3, stride=2, padding=1), nn.GroupNorm(min(8, b), b),
                       nn.GELU()]
        self.net = nn.Sequential(*layers)
        self.grid, self.width = grid, width

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = pixels.float() * (2.0 / 255.0) - 1.0
        f = nn.functional.adaptive_avg_pool2d(self.net(x), self.grid)
        return f.flatten(2).transpose(1, 2)


class ImageTokens(nn.Module):
    """grid^2 tokens per camera: features (cached frozen EfficientNet-Lite0 cells, or the
    trainable SmallCNN's) -> Linear -> FiLM(pooled instruction, zero-initialised) -> GELU ->
    Linear, plus a learned embedding per (camera, cell)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        from finevla_policy.vision import EFFICIENTNET_DIM

        d, cells = cfg.d_model, cfg.image_grid ** 2
        self.cnn = SmallCNN(cfg.image_grid) if cfg.image_encoder == "small_cnn" else None
        width = self.cnn.width if self.cnn is not None else EFFICIENTNET_DIM
        self.inp = nn.Linear(width, d)
        self.film = nn.Linear(cfg.text_dim, 2 * d)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)
        self.out = nn.Linear(d, d)
        self.pos = nn.Parameter(torch.randn(len(cfg.cameras) * cells, d) * 0.02)
        self.act = nn.GELU()

    def forward(self, images: torch.Tensor, pooled: torch.Tensor) -> torch.Tensor:
        b = images.shape[0]
        if self.cnn is not None:
            feats = self.cnn(images.flatten(0, 1))  # [B*C, P, w]
        else:
            feats = images.flatten(0, 1).float()
        h = self.inp(feats).view(b, -1, self.inp.out_features)  # [B, C*P, d]
        gamma, beta = self.film(pooled)[:, None].chunk(2, dim=-1)
        h = h * (1 + gamma) + beta
        return self.out(self.act(h)) + self.pos[None]


class TextResampler(nn.Module):
    """``slots`` learned queries attend over the frozen token states (multi-head, keys and
    values = the LayerNormed 384-d states, no projection of the L tokens), then one Linear
    to d_model: the trunk sees ``slots`` instruction tokens instead of up to 128, which
    keeps its sequence short for ~100-word FG instructions."""

    def __init__(self, text_dim: int, d: int, slots: int, head_dim: int = 64) -> None:
        super().__init__()
        if text_dim % head_dim:
            raise ValueError(f"text_dim ({text_dim}) is not a multiple of {head_dim}")
        self.heads, self.head_dim = text_dim // head_dim, head_dim
        self.query = nn.Parameter(torch.randn(slots, self.heads, head_dim) * 0.02)
        # no affine: the frozen states need no gradient, so autograd skips the B x L part
        self.norm = nn.LayerNorm(text_dim, elementwise_affine=False)
        self.out = nn.Linear(text_dim, d)

    def forward(self, text: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, n, _ = text.shape
        kv = self.norm(text).view(b, n, self.heads, self.head_dim)
        scores = torch.einsum("shd,blhd->bhsl", self.query, kv) / self.head_dim**0.5
        scores = scores.masked_fill(~mask[:, None, None, :], -1e4)
        out = torch.einsum("bhsl,blhd->bshd", scores.softmax(-1), kv)
        return self.out(out.reshape(b, out.shape[1], -1))


class SteerableModel(nn.Module):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        if cfg.text_slots:
            self.resampler = TextResampler(cfg.text_dim, d, cfg.text_slots)
        else:
            self.text_proj = nn.Linear(cfg.text_dim, d)
        self.null_token = nn.Parameter(torch.randn(d) * 0.02)
        self.null_pooled = nn.Parameter(torch.zeros(cfg.text_dim))
        self.obs = ObservationEncoder(cfg)
        # camera path: image tokens join the observation tokens (own type embedding)
        self.images = ImageTokens(cfg) if cfg.cameras else None
        if self.images is not None:
            self.image_type = nn.Parameter(torch.randn(d) * 0.02)
        n_obs = len(self.obs.groups)
        self.type_emb = nn.Parameter(torch.randn(3, d) * 0.02)  # text, obs, query
        self.obs_pos = nn.Parameter(torch.randn(n_obs, d) * 0.02)
        self.queries = nn.Parameter(torch.randn(cfg.chunk_len, d) * 0.02)
        self.trunk = Trunk(d, cfg.n_heads, cfg.ff_mult * d, cfg.dropout, cfg.n_layers)
        self.norm = nn.LayerNorm(d)
        self.head = make_head(cfg.head, cfg.head_options, d, cfg.chunk_len, cfg.action_dim)

    def encode(self, batch: Batch, drop: torch.Tensor | None = None) -> TrunkOutput:
        """Trunk outputs; ``drop`` (Bool[B]) swaps in the null instruction (applied to every
        row, a no-op where False: no host sync to ask whether any row drops)."""
        text, mask, pooled = batch.text, batch.text_mask, batch.pooled
        if drop is not None:
            text, mask, pooled = self._apply_null(text, mask, pooled, drop)
        b = batch.state.shape[0]
        null_at = ~mask.any(dim=1)  # rows that are the null instruction
        if self.cfg.text_slots:
            t = self.resampler(text, mask)
            tmask = torch.ones(t.shape[:2], dtype=torch.bool, device=t.device)
        else:
            t, tmask = self.text_proj(text), mask
        first = torch.zeros_like(tmask)
        first[:, 0] = null_at
        t = torch.where(first[..., None], self.null_token.expand_as(t), t)
        mask = torch.where(null_at[:, None], first, tmask)
        pooled = torch.where(null_at[:, None], self.null_pooled.expand_as(pooled), pooled)
        obs = self._observation_tokens(batch, pooled)
        ctx = torch.cat([t + self.type_emb[0], obs], 1)
        ctx_pad = torch.cat([~mask, mask.new_zeros(b, obs.shape[1])], dim=1)
        keep = self.head.uses_context_tokens
        out_ctx, out_q = self.trunk(ctx, ctx_pad, self.queries + self.type_emb[2], keep)
        pad = torch.cat([ctx_pad, mask.new_zeros(b, self.cfg.chunk_len)], dim=1)
        if not keep:
            return TrunkOutput(None, pad, self.norm(out_q))
        out = self.norm(torch.cat([out_ctx, out_q], 1))
        return TrunkOutput(out, pad, out[:, -self.cfg.chunk_len:])

    def _observation_tokens(self, batch: Batch, pooled: torch.Tensor) -> torch.Tensor:
        """State-group tokens, then (camera path) the image tokens, both FiLMed."""
        obs = self.obs(batch.state, pooled) + self.obs_pos[None] + self.type_emb[1]
        if self.images is None:
            return obs
        if batch.images is None:
            raise ValueError(f"the policy sees cameras {self.cfg.cameras}: the batch has "
                             "no images")
        img = self.images(batch.images, pooled) + self.image_type
        return torch.cat([obs, img], dim=1)

    @staticmethod
    def _apply_null(text, mask, pooled, drop):
        keep = ~drop
        return (text * keep[:, None, None], mask & keep[:, None], pooled * keep[:, None])

    def null_batch(self, batch: Batch) -> Batch:
        """The same observations with the null instruction (for guidance)."""
        b = batch.state.shape[0]
        drop = torch.ones(b, dtype=torch.bool, device=batch.state.device)
        text, mask, pooled = self._apply_null(batch.text[:, :1], batch.text_mask[:, :1],
                                              batch.pooled, drop)
        return Batch(batch.state, text, mask, pooled, images=batch.images)

    def loss(self, batch: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        drop = None
        if self.training and self.cfg.lang_dropout > 0:
            u = torch.rand(batch.state.shape[0], generator=generator,
                           device=batch.state.device)
            drop = u < self.cfg.lang_dropout
        return self.head.loss(self.encode(batch, drop), batch.action, batch.valid, generator)

    @torch.no_grad()
    def sample(self, batch: Batch, guidance: float = 1.0,
               generator: torch.Generator | None = None) -> torch.Tensor:
        cond = self.encode(batch)
        uncond = self.encode(self.null_batch(batch)) if guidance != 1.0 else None
        return self.head.sample(cond, uncond, guidance, generator)


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
