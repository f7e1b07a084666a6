"""The flow head's cached sampler is the same function as the training-time velocity, and the
inference solver it uses by default keeps a distribution's spread.

* ``prepare`` + ``fast_velocity`` (keys/values and modulations cached once per chunk, cond and
  uncond stacked) against a plain loop over :meth:`FlowHead.velocity`, on random weights
  (not the zero-initialised ones, which would make every velocity 0), with padded trunk
  tokens and an uncond branch of another length.
* The solvers against the exact velocity field of a 1-D Gaussian (closed form, a test double
  of a perfectly trained network): Euler loses spread at few steps, the midpoint rule does not.
* A trained policy sampled with the default solver recovers a known 1-D distribution.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from finevla_policy.heads import TrunkOutput
from finevla_policy.heads.flow import FlowConfig, FlowHead
from finevla_policy.heads.flow.modeling_flow import integrate, solver_times


def _random_head(solver: str, steps: int, d: int = 32, h: int = 4, da: int = 3) -> FlowHead:
    head = FlowHead(FlowConfig(num_steps=steps, solver=solver), d, h, da)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in head.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.2)
    return head.eval()


def _trunk(b: int, s: int, pad_from: int | None, seed: int, d: int = 32) -> TrunkOutput:
    gen = torch.Generator().manual_seed(seed)
    pad = torch.zeros(b, s, dtype=torch.bool)
    if pad_from is not None:
        pad[:, pad_from:] = True
    return TrunkOutput(torch.randn(b, s, d, generator=gen), pad, torch.randn(b, 4, d, generator=gen))


def _reference(head: FlowHead, cond, uncond, guidance, seed) -> torch.Tensor:
    """The sampler written plainly: every evaluation through ``velocity``."""
    b, h = cond.queries.shape[:2]
    x = torch.randn((b, h, head.out.out_features), generator=torch.Generator().manual_seed(seed))

    def field(y, t):
        tt = torch.full((b,), t)
        v = head.velocity(y, tt, cond)
        if uncond is None or guidance == 1.0:
            return v
        vu = head.velocity(y, tt, uncond)
        return vu + guidance * (v - vu)

    with torch.no_grad():
        return integrate(x, field, head.cfg.num_steps, head.cfg.solver)


@pytest.mark.parametrize("solver,steps", [("euler", 10), ("midpoint", 3)])
@pytest.mark.parametrize("guidance", [1.0, 2.5])
def test_cached_sampler_equals_velocity_loop(solver, steps, guidance):
    head = _random_head(solver, steps)
    cond = _trunk(3, 9, pad_from=6, seed=1)  # three padded tokens at the end
    uncond = _trunk(3, 5, pad_from=None, seed=2)  # the null instruction: a shorter sequence
    fast = head.sample(cond, uncond, guidance, torch.Generator().manual_seed(5))
    ref = _reference(head, cond, uncond, guidance, 5)
    assert ref.abs().max() > 0.1  # a real, non-trivial field
    assert torch.allclose(fast, ref, atol=2e-5), (fast - ref).abs().max()
    other = head.sample(cond, uncond, guidance, torch.Generator().manual_seed(6))
    assert not torch.allclose(fast, other)


def test_padding_is_masked_in_the_cached_sampler():
    """Changing the padded trunk tokens must not change the chunk."""
    head = _random_head("midpoint", 2)
    cond = _trunk(2, 7, pad_from=4, seed=3)
    moved = TrunkOutput(cond.tokens.clone(), cond.pad, cond.queries)
    moved.tokens[:, 4:] += 100.0
    a = head.sample(cond, None, 1.0, torch.Generator().manual_seed(0))
    b = head.sample(moved, None, 1.0, torch.Generator().manual_seed(0))
    assert torch.allclose(a, b, atol=1e-6)


class _ExactGaussianField(FlowHead):
    """Test double: the exact marginal velocity of x_t = t a + (1 - t) n, a ~ N(mu, sd^2),
    n ~ N(0, 1): E[a - n | x_t = x] = mu + c(t) (x - t mu), c = (t sd^2 - (1 - t)) / var_t."""

    mu, sd = 0.7, 0.3

    def fast_velocity(self, x, t, c):
        var = t * t * self.sd**2 + (1 - t) ** 2
        return self.mu + (t * self.sd**2 - (1 - t)) / var * (x - t * self.mu)


def _exact_draws(solver: str, steps: int) -> torch.Tensor:
    head = _ExactGaussianField(FlowConfig(num_steps=steps, solver=solver), 8, 1, 1)
    trunk = TrunkOutput(torch.zeros(20_000, 2, 8), torch.zeros(20_000, 2, dtype=torch.bool),
                        torch.zeros(20_000, 1, 8))
    return head.sample(trunk, None, 1.0, torch.Generator().manual_seed(0)).double()


def test_midpoint_keeps_the_spread_euler_loses_it():
    sd = _ExactGaussianField.sd
    cfg = FlowConfig()  # the defaults
    default = _exact_draws(cfg.solver, cfg.num_steps)
    euler = _exact_draws("euler", len(solver_times(cfg.solver, cfg.num_steps)))  # same cost
    assert abs(default.mean().item() - 0.7) < 0.01
    assert abs(default.std().item() - sd) < 0.015, default.std()
    assert euler.std().item() < sd - 0.06, euler.std()  # the same evaluations, first order


def test_default_solver_recovers_a_learned_1d_distribution(tmp_path, text_cache_dir):
    """As tests/policy/test_learning.py's moments test, sampled with the default solver
    and step count (what the evaluation runs) instead of 20 Euler steps."""
    from finevla_policy import load_policy
    from finevla_policy.config import preset
    from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet
    from finevla_policy.train import train_policy

    rng = np.random.default_rng(3)
    mu, sd, n = 0.7, 0.3, 600
    eps = [EpisodeArrays("toy/0", np.zeros((n, 1), np.float32),
                         rng.normal(mu, sd, (n, 1)).astype(np.float32))]
    ts = TrainingSet(eps, [ManifestRow(0, "move", 1.0)], {}, ["a"], "toy")
    p, t = preset("smoke", "flow", policy={"lang_dropout": 0.0, "chunk_len": 1, "exec_horizon": 1},
                  train={"warmup_steps": 10, "val_fraction": 0.0, "batch_size": 32, "lr": 3e-3,
                         "steps": 500, "checkpoint_every": 500})
    assert p.head_options == {}  # the defaults of FlowConfig
    train_policy(ts, tmp_path / "flow", p, t, text_cache_dir, progress=False)
    policy = load_policy(tmp_path / "flow", text_cache_dir=text_cache_dir)
    draws = policy.predict_chunk(np.zeros((2000, 1), np.float32), ["move"] * 2000, seed=1)
    m, s = float(draws.mean()), float(draws.std())
    assert abs(m - mu) < 0.05, (m, s)
    assert abs(s - sd) < 0.06, (m, s)
