"""The trunk computes what torch's pre-norm nn.TransformerEncoder computes over
[context, queries] (outputs and gradients), with the shared-query and query-only savings;
its state dict is torch's, so checkpoints of either load into the other."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from finevla_policy.trunk import Trunk

D, HEADS, FF, LAYERS, B, C, H = 32, 4, 64, 3, 5, 7, 6


def _pair(seed: int = 0):
    torch.manual_seed(seed)
    ref = nn.TransformerEncoder(
        nn.TransformerEncoderLayer(D, HEADS, FF, 0.0, activation="gelu", batch_first=True,
                                   norm_first=True), LAYERS, enable_nested_tensor=False)
    for p in ref.parameters():  # distinct layers (the clones start equal)
        nn.init.normal_(p, std=0.2)
    ours = Trunk(D, HEADS, FF, 0.0, LAYERS)
    ours.load_state_dict(ref.state_dict(), strict=True)
    return ref, ours


def _inputs():
    g = torch.Generator().manual_seed(1)
    ctx = torch.randn(B, C, D, generator=g, requires_grad=True)
    pad = torch.zeros(B, C, dtype=torch.bool)
    pad[1, 2:5] = True  # padding inside the context of two samples
    pad[3, 0] = True
    q = torch.randn(H, D, generator=g, requires_grad=True)
    return ctx, pad, q


def _ref_out(ref, ctx, pad, q):
    seq = torch.cat([ctx, q[None].expand(B, -1, -1)], 1)
    full_pad = torch.cat([pad, torch.zeros(B, H, dtype=torch.bool)], 1)
    return ref(seq, src_key_padding_mask=full_pad)


@pytest.mark.parametrize("keep_context", [True, False])
def test_trunk_equals_torch_encoder(keep_context):
    ref, ours = _pair()
    ref.train(), ours.train()
    ctx, pad, q = _inputs()
    want = _ref_out(ref, ctx, pad, q)
    got_ctx, got_q = ours(ctx, pad, q, keep_context)
    torch.testing.assert_close(got_q, want[:, C:], atol=1e-5, rtol=1e-5)
    if keep_context:
        keep = ~pad  # padded rows' outputs are never read downstream
        torch.testing.assert_close(got_ctx[keep], want[:, :C][keep], atol=1e-5, rtol=1e-5)
    else:
        assert got_ctx is None
    # gradients of a loss on the query outputs: parameters, context and the shared queries
    w = torch.randn(B, H, D, generator=torch.Generator().manual_seed(2))
    (want[:, C:] * w).sum().backward()
    ref_grads = [p.grad.clone() for p in ref.parameters()] + [ctx.grad.clone(), q.grad.clone()]
    ctx.grad, q.grad = None, None
    (got_q * w).sum().backward()
    our_grads = [p.grad for p in ours.parameters()] + [ctx.grad, q.grad]
    assert len(ref_grads) == len(our_grads)
    for a, b in zip(ref_grads, our_grads, strict=True):
        torch.testing.assert_close(b, a, atol=1e-4, rtol=1e-4)


def test_trunk_respects_padding_and_the_queries_see_the_context():
    _, ours = _pair()
    ours.eval()
    ctx, pad, q = _inputs()
    with torch.no_grad():
        _, base = ours(ctx, pad, q, False)
        changed = ctx.detach().clone()
        kick = torch.randn(D, generator=torch.Generator().manual_seed(3)) * 3
        changed[1, 3] += kick  # a padded row: no effect
        _, same = ours(changed, pad, q, False)
        changed[1, 0] += kick  # a real row: the queries' outputs move
        _, moved = ours(changed, pad, q, False)
    torch.testing.assert_close(same, base)
    assert (moved[1] - base[1]).abs().max() > 1e-2
    torch.testing.assert_close(moved[0], base[0])  # other samples untouched


def test_state_dict_is_torch_encoders():
    ref, ours = _pair()
    assert list(ours.state_dict()) == list(ref.state_dict())
    back = nn.TransformerEncoder(
        nn.TransformerEncoderLayer(D, HEADS, FF, 0.0, activation="gelu", batch_first=True,
                                   norm_first=True), LAYERS, enable_nested_tensor=False)
    back.load_state_dict(ours.state_dict(), strict=True)
