"""``label_facts.propagation_outcome``: what the generated-suite bench reports per source
(propagated labels, contradicting ones, labels given across variants or retries, coverage,
representatives approved as written), on hand-made verified and clusters rows."""

from __future__ import annotations

import json

from gt_scenes import scenes

from finevla_pipeline.review import oracle
from finevla_pipeline.review.label_facts import propagation_outcome
from finevla_policy.sim.recording import episode_truth


def _label(scene: dict) -> str:
    t = oracle.truth_from_row(scene)
    return json.dumps({f"Step{k + 1}": oracle.render_gt_step(g, t)
                       for k, g in enumerate(t.steps)})


def _truths(names: list[str]) -> dict:
    sc = scenes()
    out = {}
    for i, n in enumerate(names):
        row = {**sc[n], "episode_id": f"sim/{i}", "episode_index": i}
        out[i] = episode_truth(row)
    return out


def test_outcome_counts_contradictions_cross_variant_labels_and_approvals() -> None:
    names = ["colour_red", "colour_red", "colour_blue", "colour_blue", "colour_red"]
    truths = _truths(names)
    red, blue = _label(scenes()["colour_red"]), _label(scenes()["colour_blue"])
    clusters = [{"episode_id": f"sim/{i}", "cluster": "c0" if i < 3 else "c1",
                 "is_representative": i in (0, 3)} for i in range(5)]
    verified = [
        {"episode_id": "sim/0", "episode_index": 0, "provenance": "verified",
         "reviewer": "sim-oracle", "decision": "approved", "steps_json": red,
         "representative_episode_id": None},
        {"episode_id": "sim/3", "episode_index": 3, "provenance": "verified",
         "reviewer": "sim-oracle", "decision": "corrected", "steps_json": blue,
         "representative_episode_id": None},
        # right: the same variant; wrong: the red label on a blue member
        {"episode_id": "sim/1", "episode_index": 1, "provenance": "propagated",
         "reviewer": "sim-oracle", "decision": "approved", "steps_json": red,
         "representative_episode_id": "sim/0"},
        {"episode_id": "sim/2", "episode_index": 2, "provenance": "propagated",
         "reviewer": "sim-oracle", "decision": "approved", "steps_json": red,
         "representative_episode_id": "sim/0"},
    ]
    out = propagation_outcome(verified, clusters, truths)
    assert (out["representatives"], out["members"], out["clusters"]) == (2, 3, 2)
    assert out["propagated"] == 2 and out["coverage"] == round(2 / 3, 3)
    assert out["contradicting"] == 1 and out["examples"][0].startswith("sim/2: target")
    assert out["other_variant_or_retry"] == 1
    assert (out["reps_reviewed"], out["reps_approved_as_written"]) == (2, 1)
    assert out["members_reviewed"] == 0
    # only the right propagation: nothing contradicts, nothing crosses a variant
    clean = propagation_outcome(verified[:3], clusters, truths)
    assert clean["contradicting"] == 0 and clean["other_variant_or_retry"] == 0
