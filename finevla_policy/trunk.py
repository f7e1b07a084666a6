"""The policy's bidirectional transformer trunk over [instruction tokens, observation
tokens, H action queries].

It computes what torch's pre-norm ``nn.TransformerEncoder`` computes (the layers *are*
``nn.TransformerEncoderLayer`` modules: same parameters, same state-dict names, same
initialisation), with two savings that change no output:

- The action queries enter the first layer as the same learned vectors in every sample, so
  their LayerNorm and Q/K/V projections are computed once per batch instead of once per
  sample.
- When the head reads only the query outputs (``ActionHead.uses_context_tokens`` False: OFT),
  the last layer computes queries, attention outputs and the feed-forward for the H query
  rows only; every row still gives its keys and values. The context rows' last-layer
  outputs are never used, so they are not computed.

On the cpu preset (2 layers, 26 tokens, 16 of them queries) this is about a quarter of the
trunk's multiply-adds. ``tests/policy/test_trunk.py`` pins the equality with torch's encoder
(outputs and gradients).
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn import functional as F


class Trunk(nn.Module):
    def __init__(self, d: int, n_heads: int, ff: int, dropout: float, n_layers: int) -> None:
        super().__init__()
        layer = nn.TransformerEncoderLayer(d, n_heads, ff, dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        # deep copies, like nn.TransformerEncoder: every layer starts from the same weights
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(n_layers))

    def forward(self, ctx: torch.Tensor, ctx_pad: torch.Tensor, queries: torch.Tensor,
                keep_context: bool = True) -> tuple[torch.Tensor | None, torch.Tensor]:
        """ctx: Float[B, C, d] instruction + observation tokens; ctx_pad: Bool[B, C] (True =
        padding); queries: Float[H, d], the same for every sample. Returns (context outputs
        Float[B, C, d], or None when ``keep_context`` is False; query outputs Float[B, H, d])."""
        b = ctx.shape[0]
        bias = torch.zeros(ctx_pad.shape, dtype=ctx.dtype, device=ctx.device)
        bias = bias.masked_fill(ctx_pad, float("-inf"))
        bias = torch.cat([bias, bias.new_zeros(b, queries.shape[0])], 1)[:, None, None, :]
        x_ctx, x_q = ctx, queries
        for i, layer in enumerate(self.layers):
            q_only = not keep_context and i == len(self.layers) - 1
            x_ctx, x_q = self._layer(layer, x_ctx, x_q, bias, q_only)
        return x_ctx, x_q

    def _layer(self, layer: nn.TransformerEncoderLayer, x_ctx, x_q, bias, q_only: bool):
        b, c, d = x_ctx.shape
        shared = x_q.dim() == 2  # [H, d]: the first layer's queries, identical per sample
        att = layer.self_attn
        w, wb = att.in_proj_weight, att.in_proj_bias
        h_ctx = layer.norm1(x_ctx)
        qkv_q = F.linear(layer.norm1(x_q), w, wb)
        if shared:
            qkv_q = qkv_q.expand(b, -1, -1)
        if q_only:  # keys and values of the context rows, no queries
            kv_ctx = F.linear(h_ctx, w[d:], wb[d:])
            q = qkv_q[..., :d]
        else:
            qkv_ctx = F.linear(h_ctx, w, wb)
            kv_ctx = qkv_ctx[..., d:]
            q = torch.cat([qkv_ctx[..., :d], qkv_q[..., :d]], 1)
        k = torch.cat([kv_ctx[..., :d], qkv_q[..., d:2 * d]], 1)
        v = torch.cat([kv_ctx[..., d:], qkv_q[..., 2 * d:]], 1)
        a = att.out_proj(self._attend(q, k, v, bias, att.num_heads, att.dropout))
        x_q_rows = x_q.expand(b, -1, -1) if shared else x_q
        x = (x_q_rows if q_only else torch.cat([x_ctx, x_q_rows], 1)) + layer.dropout1(a)
        x = x + layer.dropout2(layer.linear2(layer.dropout(layer.activation(
            layer.linear1(layer.norm2(x))))))
        return (None, x) if q_only else (x[:, :c], x[:, c:])

    def _attend(self, q, k, v, bias, heads: int, p: float) -> torch.Tensor:
        """Multi-head scaled dot-product attention (the math form: for a few dozen tokens it
        is faster on the CPU than the fused kernel). q: [B, Lq, d]; k, v: [B, S, d];
        bias: [B, 1, 1, S] additive (-inf on padding)."""
        b, lq, d = q.shape
        hd = d // heads
        q = q.view(b, lq, heads, hd).transpose(1, 2)
        k = k.view(b, -1, heads, hd).transpose(1, 2)
        v = v.view(b, -1, heads, hd).transpose(1, 2)
        w = torch.softmax(q @ k.transpose(-2, -1) * hd ** -0.5 + bias, dim=-1)
        if p > 0 and self.training:
            w = F.dropout(w, p)
        return (w @ v).transpose(1, 2).reshape(b, lq, d)
