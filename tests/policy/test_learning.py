"""Learning is real: overfitting, steerability in miniature, the flow sampler's moments.

Tiny sizes (smoke preset, d32) so each test takes seconds on one core.
"""

from __future__ import annotations

import numpy as np
import pytest
from policy_helpers import opposite_instructions_set, smooth_set

from finevla_policy import load_policy
from finevla_policy.config import preset
from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet
from finevla_policy.train import train_policy

FAST = {"warmup_steps": 10, "val_fraction": 0.0, "batch_size": 32, "lr": 3e-3}


def _train(ts, tmp_path, cache, head, steps, policy=None, train=None):
    p, t = preset("smoke", head, policy={"lang_dropout": 0.0, **(policy or {})},
                  train={**FAST, "steps": steps, "checkpoint_every": steps, **(train or {})})
    res = train_policy(ts, tmp_path / head, p, t, cache, progress=False)
    return res, load_policy(tmp_path / head, text_cache_dir=cache)


def _chunk_l1(policy, ts: TrainingSet) -> float:
    """Mean L1 (canonical units) of predicted vs true chunks over every in-range frame."""
    errs = []
    h = policy.chunk_len
    for r in ts.rows:
        ep = ts.episodes[r.episode]
        starts = np.arange(len(ep.state) - h + 1)
        pred = policy.predict_chunk(ep.state[starts], [r.instruction] * len(starts), seed=0)
        true = np.stack([ep.action[s:s + h] for s in starts])
        errs.append(np.abs(pred - true).mean())
    return float(np.mean(errs))


@pytest.mark.parametrize("head,steps,tol", [("oft", 300, 0.06), ("flow", 400, 0.08)])
def test_head_overfits_tiny_dataset(tmp_path, text_cache_dir, head, steps, tol):
    ts = smooth_set()
    spread = float(np.mean([np.abs(e.action - e.action.mean(0)).mean() for e in ts.episodes]))
    res, policy = _train(ts, tmp_path, text_cache_dir, head, steps)
    l1 = _chunk_l1(policy, ts)
    assert l1 < tol, f"{head}: chunk L1 {l1:.4f} (action spread {spread:.3f})"
    assert l1 < 0.25 * spread
    assert res.train_loss < res_first_loss(tmp_path / head) * 0.2


def res_first_loss(folder) -> float:
    lines = (folder / "loss.csv").read_text().splitlines()[1:6]
    return float(np.mean([float(x.split(",")[1]) for x in lines]))


@pytest.mark.parametrize("head", ["oft", "flow"])
def test_opposite_instructions_give_opposite_chunks(tmp_path, text_cache_dir, head):
    ts = opposite_instructions_set()
    _, policy = _train(ts, tmp_path, text_cache_dir, head, 250 if head == "oft" else 350)
    state = ts.episodes[0].state[3]
    left = policy.predict_chunk(state, "push the cube to the left", seed=0)
    right = policy.predict_chunk(state, "push the cube to the right", seed=0)
    assert (left < -0.6).all() and (right > 0.6).all(), (left.mean(), right.mean())
    # the same state from the other episode, instruction swapped: the instruction decides
    swapped = policy.predict_chunk(ts.episodes[1].state[3], "push the cube to the left", seed=0)
    assert np.abs(swapped - left).max() < 0.3
    assert np.abs(swapped - ts.episodes[1].action[3:3 + policy.chunk_len]).min() > 1.0


def test_flow_sampler_recovers_1d_distribution(tmp_path, text_cache_dir):
    rng = np.random.default_rng(3)
    mu, sd, n = 0.7, 0.3, 600
    eps = [EpisodeArrays("toy/0", np.zeros((n, 1), np.float32),
                         rng.normal(mu, sd, (n, 1)).astype(np.float32))]
    ts = TrainingSet(eps, [ManifestRow(0, "move", 1.0)], {}, ["a"], "toy")
    _, policy = _train(ts, tmp_path, text_cache_dir, "flow", 500,
                       policy={"chunk_len": 1, "exec_horizon": 1,
                               "head_options": {"num_steps": 20}})
    draws = policy.predict_chunk(np.zeros((2000, 1), np.float32), ["move"] * 2000, seed=1)
    m, s = float(draws.mean()), float(draws.std())
    assert abs(m - mu) < 0.05, (m, s)
    assert abs(s - sd) < 0.06, (m, s)
