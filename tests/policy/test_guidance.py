"""Classifier-free guidance and the null instruction."""

from __future__ import annotations

import numpy as np
from policy_helpers import opposite_instructions_set

from finevla_policy import load_policy
from finevla_policy.config import preset
from finevla_policy.train import train_policy


def test_guidance_extrapolates_and_seed_reproduces(tmp_path, text_cache_dir):
    ts = opposite_instructions_set()
    for head in ("oft", "flow"):
        p, t = preset("smoke", head, policy={"lang_dropout": 0.5},
                      train={"steps": 6, "warmup_steps": 1, "val_fraction": 0.0})
        train_policy(ts, tmp_path / head, p, t, text_cache_dir, progress=False)
    oft = load_policy(tmp_path / "oft", text_cache_dir=text_cache_dir)
    s, text = ts.episodes[0].state[0], "push the cube to the left"
    c0, c1, c3 = (oft.predict_chunk(s, text, guidance=w) for w in (0.0, 1.0, 3.0))
    assert not np.allclose(c0, c1)  # the null instruction is a different condition
    assert np.allclose(c3 - c1, 2 * (c1 - c0), atol=1e-4)  # uncond + w (cond - uncond)
    flow = load_policy(tmp_path / "flow", text_cache_dir=text_cache_dir)
    a = flow.predict_chunk(s, text, guidance=2.0, seed=5)
    assert np.array_equal(a, flow.predict_chunk(s, text, guidance=2.0, seed=5))
    assert not np.array_equal(a, flow.predict_chunk(s, text, guidance=2.0, seed=6))
    assert not np.allclose(a, flow.predict_chunk(s, text, guidance=1.0, seed=5))
    batch = flow.predict_chunk(np.stack([s, s]), [text, "push the cube to the right"], seed=0)
    assert batch.shape == (2, flow.chunk_len, flow.action_dim)
