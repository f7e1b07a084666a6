"""Same seed -> bit-identical weights; an interrupted run resumed == the uninterrupted one."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import smooth_set

from finevla_policy.checkpoint import load_weights
from finevla_policy.config import preset
from finevla_policy.train import train_policy

STEPS = 12


def _cfg(head, **train):
    return preset("smoke", head, train={"steps": STEPS, "val_every": 4, "warmup_steps": 2,
                                        "checkpoint_every": 100, **train})


def _weights(folder):
    return load_weights(folder / "model.safetensors")


def _same(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("head", ["oft", "flow"])
def test_same_seed_bit_identical(tmp_path, text_cache_dir, head):
    ts = smooth_set(n_eps=4)
    for run in ("a", "b"):
        train_policy(ts, tmp_path / run, *_cfg(head), text_cache_dir, progress=False)
    assert _same(_weights(tmp_path / "a"), _weights(tmp_path / "b"))
    assert (tmp_path / "a" / "loss.csv").read_text() == (tmp_path / "b" / "loss.csv").read_text()
    train_policy(ts, tmp_path / "c", *_cfg(head, seed=1), text_cache_dir, progress=False)
    assert not _same(_weights(tmp_path / "a"), _weights(tmp_path / "c"))


@pytest.mark.parametrize("head", ["oft", "flow"])
def test_resume_equals_uninterrupted(tmp_path, text_cache_dir, head):
    ts = smooth_set(n_eps=4)
    full = train_policy(ts, tmp_path / "full", *_cfg(head), text_cache_dir, progress=False)
    part = train_policy(ts, tmp_path / "cut", *_cfg(head), text_cache_dir, progress=False,
                        stop_after=STEPS // 2 + 1)
    assert part.steps == STEPS // 2 + 1
    assert not _same(_weights(tmp_path / "full"), _weights(tmp_path / "cut"))
    done = train_policy(ts, tmp_path / "cut", *_cfg(head), text_cache_dir, progress=False,
                        resume=True)
    assert done.steps == full.steps == STEPS
    assert _same(_weights(tmp_path / "full"), _weights(tmp_path / "cut"))
    assert (tmp_path / "full" / "loss.csv").read_text() == (
        tmp_path / "cut" / "loss.csv").read_text()
