"""The flow-matching time convention, pinned: t = 0 is noise, t = 1 is data; the sampler
integrates from 0 to 1; training times follow t_max * (1 - Beta(a, b))."""

from __future__ import annotations

import pytest
import torch

from finevla_policy.heads import TrunkOutput
from finevla_policy.heads.flow import FlowConfig, FlowHead, interpolate, sample_time


def test_interpolation_endpoints():
    action, noise = torch.randn(4, 3, 2), torch.randn(4, 3, 2)
    assert torch.equal(interpolate(action, noise, torch.zeros(4)), noise)
    assert torch.equal(interpolate(action, noise, torch.ones(4)), action)
    mid = interpolate(action, noise, torch.full((4,), 0.25))
    assert torch.allclose(mid, 0.25 * action + 0.75 * noise)


def test_time_distribution_moments():
    cfg = FlowConfig(beta_a=1.5, beta_b=1.0, t_max=0.999)
    t = sample_time(cfg, 200_000, torch.Generator().manual_seed(0)).double()
    a, b = cfg.beta_a, cfg.beta_b
    mean_s = a / (a + b)
    var_s = a * b / ((a + b) ** 2 * (a + b + 1))
    assert abs(t.mean().item() - cfg.t_max * (1 - mean_s)) < 3e-3
    assert abs(t.var().item() - cfg.t_max**2 * var_s) < 3e-3
    assert t.min() >= 0 and t.max() <= cfg.t_max
    t2 = sample_time(FlowConfig(beta_a=2.0, beta_b=3.0), 100_000, torch.Generator().manual_seed(1))
    assert abs(t2.double().mean().item() - 0.999 * (1 - 0.4)) < 3e-3


class _ConstantVelocity(FlowHead):
    """Test double: a velocity field that ignores its input and returns v, with the times it
    was called at recorded."""

    def fast_velocity(self, x, t, c):
        self.times.append(t)
        return torch.full_like(x, 0.5)


@pytest.mark.parametrize("solver,times", [
    ("euler", [0.0, 0.25, 0.5, 0.75]),
    ("midpoint", [0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875])])
def test_sampler_integrates_zero_to_one(solver, times):
    head = _ConstantVelocity(FlowConfig(num_steps=4, solver=solver), 8, 3, 2)
    head.times = []
    trunk = TrunkOutput(torch.zeros(2, 5, 8), torch.zeros(2, 5, dtype=torch.bool),
                        torch.zeros(2, 3, 8))
    x0 = torch.randn((2, 3, 2), generator=torch.Generator().manual_seed(7))
    out = head.sample(trunk, None, 1.0, torch.Generator().manual_seed(7))
    assert head.times == times  # starts at the noise end, never evaluates at t = 1
    assert torch.allclose(out, x0 + 0.5)  # x(1) = x(0) + integral of v over [0, 1]


def test_loss_target_is_action_minus_noise():
    """With velocity = exact (action - noise) the loss is zero: the regression target is
    the t = 0 -> 1 velocity."""

    class Oracle(FlowHead):
        def velocity(self, x_t, t, trunk):
            return self.target - self.noise

    head = Oracle(FlowConfig(), 8, 3, 2)
    gen = torch.Generator().manual_seed(3)
    head.target = torch.randn(2, 3, 2)
    head.noise = torch.randn((2, 3, 2), generator=torch.Generator().manual_seed(3))
    trunk = TrunkOutput(torch.zeros(2, 5, 8), torch.zeros(2, 5, dtype=torch.bool),
                        torch.zeros(2, 3, 8))
    loss = head.loss(trunk, head.target, torch.ones(2, 3, dtype=torch.bool), gen)
    assert loss.item() < 1e-12
