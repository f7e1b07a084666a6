"""The env <-> canonical conversions the policy_evaluations asset builds from a field map
agree with the pipeline's canonicalizer (what training saw) in both directions."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from finevla_pipeline.assets.evaluate import sim_adapter
from finevla_pipeline.canonical.canonicalize import canonicalize_episode
from finevla_pipeline.config import load_preset


def _recorded(arms: int, T: int, rng) -> dict[str, np.ndarray]:
    state, action = [], []
    for _ in range(arms):
        q = Rotation.random(T, random_state=rng).as_quat()
        q[q[:, 3] < 0] *= -1
        tq = Rotation.random(T, random_state=rng).as_quat()
        tq[tq[:, 3] < 0] *= -1
        state.append(np.concatenate([rng.normal(size=(T, 7)), rng.normal(size=(T, 3)), q,
                                     rng.uniform(0, 0.04, (T, 1))], axis=1))
        action.append(np.concatenate([rng.normal(size=(T, 3)), tq,
                                      rng.choice([0.0, 0.04], (T, 1))], axis=1))
    return {"observation.state": np.concatenate(state, 1), "action": np.concatenate(action, 1)}


@pytest.mark.parametrize("preset,arms", [("maniskill_panda_eef", 1),
                                         ("maniskill_two_panda_eef", 2)])
def test_adapter_matches_the_canonicalizer(preset, arms):
    fm = load_preset(preset)
    rng = np.random.default_rng(3)
    vec = _recorded(arms, 5, rng)
    ep = canonicalize_episode(vec, fm, episode_id="sim/0")
    adapter = pickle.loads(pickle.dumps(sim_adapter(fm)))  # crosses the process pool
    env_state = rng.normal(size=14).astype(np.float32)
    for t in range(5):
        want_state = np.concatenate([ep.state[s.name][t] for s in fm.slices if s.state]
                                    + [env_state])
        got = adapter.state_fn(vec["observation.state"][t], env_state)
        np.testing.assert_allclose(got, want_state, atol=1e-5)
        canon_action = np.concatenate([ep.action[s.name][t] for s in fm.slices if s.action])
        back = adapter.action_fn(canon_action, got)
        np.testing.assert_allclose(back, vec["action"][t], atol=1e-6)


def test_adapter_names_a_wrong_action_width():
    adapter = sim_adapter(load_preset("maniskill_panda_eef"))
    with pytest.raises(ValueError, match="action width: expected 8"):
        adapter.action_fn(np.r_[np.zeros(6), 1.0, 0.0, 0.0], np.zeros(29))
