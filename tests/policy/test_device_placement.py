"""Device placement without a GPU: the model's training loss and its sampler run with every
parameter, buffer and input on PyTorch's ``meta`` device, which enforces the rule a CUDA
run needs (every tensor of an op on one device; 0-dim CPU scalars allowed). A tensor made on
the CPU inside ``encode``, ``loss`` or ``sample`` fails here as it would on ``cuda``. What
this cannot show (speed, numerics, a CPU generator handed to a CUDA op) is left to a run on
a GPU: docs/training.md "Devices"."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from finevla_policy.config import preset
from finevla_policy.model import Batch, SteerableModel

B, L, TEXT = 3, 5, 384
META = torch.device("meta")


def _model(head: str, camera: str = "none") -> SteerableModel:
    pcfg, _ = preset("smoke", head)
    extra = {} if camera == "none" else {"cameras": ["base_camera"], "image_encoder": camera,
                                         "image_size": 64}
    pcfg = dataclasses.replace(pcfg, state_dim=7, action_dim=4, lang_dropout=0.5,
                               state_layout={"proprio": [0, 4], "object": [4, 7]}, **extra)
    return SteerableModel(pcfg)


def _batch(model: SteerableModel, camera: str) -> Batch:
    cfg = model.cfg
    images = None
    if camera == "small_cnn":
        images = torch.zeros(B, 1, 3, 64, 64, dtype=torch.uint8)
    elif camera == "efficientnet_lite0":
        images = torch.zeros(B, 1, cfg.image_grid ** 2, 1280, dtype=torch.float16)
    mask = torch.ones(B, L, dtype=torch.bool)
    mask[0] = False  # one row is the null instruction
    return Batch(torch.zeros(B, cfg.state_dim), torch.zeros(B, L, TEXT), mask,
                 torch.zeros(B, TEXT), torch.zeros(B, cfg.chunk_len, cfg.action_dim),
                 torch.ones(B, cfg.chunk_len, dtype=torch.bool), images)


@pytest.fixture
def meta_beta_time(monkeypatch):
    """The flow head draws its Beta time by the inverse CDF in SciPy (a CPU round trip that
    a CUDA tensor survives, ``.cpu()`` then ``.to(device)``, but a meta tensor cannot: it has
    no values). This test double keeps the draw on the caller's device."""
    from finevla_policy.heads.flow import modeling_flow

    def on_device(cfg, n, generator=None, device="cpu"):
        return torch.rand(n, generator=generator, device=device)

    monkeypatch.setattr(modeling_flow, "sample_time", on_device)


@pytest.mark.parametrize(("head", "camera"), [("oft", "none"), ("flow", "none"),
                                              ("oft", "small_cnn"),
                                              ("flow", "efficientnet_lite0")])
def test_loss_and_sampling_stay_on_the_model_device(head, camera, meta_beta_time):
    model = _model(head, camera)
    cpu_batch = _batch(model, camera)
    ref = model.train().loss(cpu_batch, torch.Generator().manual_seed(0))
    assert ref.device.type == "cpu" and torch.isfinite(ref)  # the same code runs on the CPU
    model = model.to(META).train()
    assert {p.device for p in model.parameters()} == {META}
    batch = cpu_batch.to(META)
    loss = model.loss(batch, torch.Generator().manual_seed(0))
    assert loss.device == META and loss.shape == ()
    loss.backward()
    assert all(p.grad is None or p.grad.device == META for p in model.parameters())
    model.eval()
    for guidance in (1.0, 2.0):  # 2.0: classifier-free guidance adds the null instruction
        chunk = model.sample(batch, guidance, torch.Generator().manual_seed(0))
        assert chunk.device == META and chunk.shape == (B, model.cfg.chunk_len, 4)


def test_a_cpu_tensor_inside_the_model_is_caught():
    # the check itself: the same model with one buffer left on the CPU fails on meta
    model = _model("oft").to(META)
    model.register_buffer("stray", torch.ones(B, 1))
    forward = model.obs.forward

    def leaky(state, pooled):
        return forward(state, pooled) * model.stray[:, :, None]

    model.obs.forward = leaky
    model.stray = torch.ones(B, 1)  # on the CPU, as a forgotten .to(device) would leave it
    with pytest.raises((RuntimeError, NotImplementedError), match="device"):
        model.eval().sample(_batch(model, "none").to(META), 1.0)
