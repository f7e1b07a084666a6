"""S among decided trials with its cluster-bootstrap interval over scene seeds, its mean over
pairs and factors, and the paired difference between two checkpoints, on constructed trial
tables with known answers (learning-free)."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest

from finevla_policy.eval.stats import (
    paired_bootstrap_decided,
    reads_a_variant,
    steerability,
    steerability_decided,
    summarize,
)

PAIR = ("red", "blue")
TURN = {"cw": "-88.5", "ccw": "91.0", None: "3.2"}  # what rotation_angle_deg reads
READ = {"red": "red_cube", "blue": "blue_cube", None: "None"}


def _trials(did_a: list, did_b: list, task: str = "FineVLA-Color-v1", pair=PAIR,
            factor: str = "colour", mode: str = "fg", read: dict | None = None) -> pl.DataFrame:
    """One trial per scene and variant; ``did_x[e]`` is the variant the policy executed in
    scene ``e`` when asked ``pair[x]`` (``None``: it failed, the detector read nothing)."""
    rows = []
    for e, dids in enumerate(zip(did_a, did_b)):
        for v, did in zip(pair, dids):
            rows.append({"trial_id": f"{task}/{v}/{e}/{mode}/g1", "task": task,
                         "task_name": task.split("-")[1].lower(), "variant": v,
                         "factor": factor, "ood": False, "episode": e, "scene_seed": 100 + e,
                         "mode": mode, "guidance": 1.0, "instruction": v,
                         "pair": "|".join(pair), "steps": 10, "seconds": 1.0,
                         "success_end": did == v, "success_once": did == v,
                         "credit": float(did == v), "critical_done": did == v,
                         "followed": did == v, "reading": (read or READ).get(did, str(did)),
                         "subgoals": "[]", "policy_seconds": 0.1, "env_seconds": 0.9,
                         "error": ""})
    return pl.DataFrame(rows)


def test_perfect_on_decided_but_half_failing_is_1_with_a_tight_interval():
    # asked red it lifts red, asked blue it lifts blue, but in half the trials it lifts nothing
    t = _trials(["red", None] * 5, [None, "blue"] * 5)
    plain = steerability(t, PAIR, np.random.default_rng(0))
    d = steerability_decided(t, PAIR)
    assert plain["S"] == pytest.approx(0.0)
    assert d["S"] == 1.0 and d["lo"] == 1.0 and d["hi"] == 1.0
    assert (d["n"], d["n_a"], d["n_b"], d["scenes"], d["reason"]) == (10, 5, 5, 10, None)
    assert 0 < d["undefined_share"] < 0.01  # the rare resample with no red-decided scene


def test_language_blind_interval_covers_0():
    rng = np.random.default_rng(3)
    did = rng.choice(["red", "blue"], size=16).tolist()  # its choice depends on the scene only
    d = steerability_decided(_trials(did, did), PAIR)
    assert d["S"] == 0.0 and d["lo"] == 0.0 == d["hi"]  # in every resample, exactly
    # a coin flip per trial, not per scene: S varies from resample to resample around 0
    a, b = (rng.choice(["red", "blue"], size=40).tolist() for _ in range(2))
    d = steerability_decided(_trials(a, b), PAIR)
    assert abs(d["S"]) < 0.3 and d["lo"] < 0 < d["hi"] and d["hi"] - d["lo"] < 1.0
    # ... and one that also fails a third of its trials: plain S well below 0, decided ~0
    a, b = ([None if i % 3 == 0 else x for i, x in enumerate(v)] for v in (a, b))
    t = _trials(a, b)
    assert steerability(t, PAIR, np.random.default_rng(0))["S"] < -0.3
    d = steerability_decided(t, PAIR)
    assert abs(d["S"]) < 0.35 and d["lo"] < 0 < d["hi"]


def test_a_variant_with_no_decided_trial_is_undefined_with_the_reason():
    t = _trials(["red"] * 4, [None] * 4)
    d = steerability_decided(t, PAIR)
    assert np.isnan(d["S"]) and d["lo"] is None and d["hi"] is None
    assert "'blue'" in d["reason"] and "'red'" not in d["reason"]
    (g,) = summarize(t)["groups"]
    ci = g["S_decided_mean_ci"]
    assert ci["mean"] is None and ci["lo"] is None and "no pair" in ci["reason"]
    assert ci["excluded"] == [{"task": "color", "reason": d["reason"]}]


def test_bootstrap_is_seeded_and_resamples_whole_scenes():
    rng = np.random.default_rng(7)
    did_a = rng.choice(["red", "blue", None], size=12, p=[0.6, 0.2, 0.2]).tolist()
    did_b = ["blue", "red"] + [None] * 10  # asked blue, decided in 2 scenes of 12
    t = _trials(did_a, did_b)
    one = steerability_decided(t, PAIR, n_boot=300, seed=5, keep_boot=True)
    two = steerability_decided(t, PAIR, n_boot=300, seed=5, keep_boot=True)
    other = steerability_decided(t, PAIR, n_boot=300, seed=6, keep_boot=True)
    assert np.array_equal(one["boot"], two["boot"], equal_nan=True)
    assert not np.array_equal(one["boot"], other["boot"], equal_nan=True)
    # the same resamples drawn by hand: scenes with replacement, S from their decided trials
    idx = np.random.default_rng(5).integers(0, 12, size=(300, 12))
    refs = []
    for draw in idx[:60]:
        part = pl.concat([t.filter(pl.col("episode") == int(e)) for e in draw])
        refs.append(steerability_decided(part, PAIR, n_boot=1)["S"])
    refs = np.array(refs)
    defined = ~np.isnan(refs)
    assert 0 < (~defined).sum() and one["undefined_share"] > 0  # some draws miss a variant
    assert one["boot"][:60][defined] == pytest.approx(refs[defined])
    # ... and those are redrawn from the defined resamples (S conditioned on being defined)
    assert not np.isnan(one["boot"]).any()
    for v in one["boot"][:60][~defined]:  # a copy of a defined resample: it occurs twice+
        assert (one["boot"] == v).sum() >= 2
    assert (one["lo"], one["hi"]) == pytest.approx(
        tuple(np.quantile(one["boot"], [0.025, 0.975])))


def test_summary_has_intervals_per_pair_factor_and_group():
    steer = _trials(["red", None] * 4, [None, "blue"] * 4)
    blind = _trials(["cw", "ccw"] * 4, ["cw", "ccw"] * 4, task="FineVLA-Rotate-v1",
                    pair=("cw", "ccw"), factor="rotation", read=TURN)
    dead = _trials([None] * 4, ["placed"] * 4, task="FineVLA-Pose-v1",
                   pair=("upright", "lying"), factor="pose")
    s = summarize(pl.concat([steer, blind, dead]))
    json.dumps(s)  # no resample arrays left in summary.json
    (g,) = s["groups"]
    rows = {r["task_name"]: r["steerability_decided"] for r in g["tasks"]}
    assert rows["color"]["S"] == 1.0 and rows["rotate"]["S"] == 0.0
    assert rows["pose"]["reason"] and rows["pose"]["lo"] is None
    assert g["factors"]["colour"]["S_decided"]["lo"] == 1.0
    assert g["factors"]["pose"]["S_decided"]["mean"] is None
    ci = g["S_decided_mean_ci"]
    assert ci["mean"] == pytest.approx(0.5) == g["S_decided_mean"]
    assert ci["pairs"] == 2 and [e["task"] for e in ci["excluded"]] == ["pose"]
    assert ci["lo"] <= 0.5 <= ci["hi"] and ci["hi"] - ci["lo"] < 0.6
    assert g["S_mean"] < g["S_decided_mean"]  # plain S pays for the failed trials


def test_paired_difference_between_checkpoints():
    rng = np.random.default_rng(11)
    blind_did = rng.choice(["red", "blue"], size=20).tolist()
    a = _trials(blind_did, blind_did)                       # ignores the instruction
    b = _trials(["red", None] * 10, ["blue", None] * 10)     # follows it when it acts
    d = paired_bootstrap_decided(a, b)
    assert d["diff"] == pytest.approx(1.0) and d["lo"] > 0.5 and d["p_le_0"] == 0.0
    assert d["pairs"] == 1 and d["scenes"] == 20 and d["excluded"] == []
    same = paired_bootstrap_decided(a, a)
    assert same["diff"] == 0.0 and same["lo"] == 0.0 == same["hi"]
    assert paired_bootstrap_decided(a, b, seed=1) == paired_bootstrap_decided(a, b, seed=1)
    none = paired_bootstrap_decided(a, _trials([None] * 20, ["blue"] * 20))
    assert none["diff"] is None and "'red'" in none["excluded"][0]["reason"]
    assert paired_bootstrap_decided(a, b, mode="raw")["pairs"] == 0  # only the asked mode


def test_decided_means_the_reading_is_one_of_the_pair():
    yes = [("colour", "blue_cube", PAIR), ("approach", "left", ("top", "left")),
           ("rotation", "-45.0", ("cw", "ccw")), ("rotation", "120.4", ("cw", "ccw")),
           ("pose", "lying", ("upright", "lying")), ("arm", "left->left_zone", ("left", "right"))]
    no = [("colour", "None", PAIR), ("approach", "right", ("top", "left")),
          ("approach", "None", ("top", "left")), ("rotation", "-44.9", ("cw", "ccw")),
          ("rotation", "3.2", ("cw", "ccw")), ("pose", "not lifted", ("upright", "lying")),
          ("pose", "tilted", ("upright", "lying")), ("arm", "left->None", ("left", "right")),
          ("colour", None, PAIR), ("colour", "", PAIR)]
    assert all(reads_a_variant(*x) for x in yes)
    assert not any(reads_a_variant(*x) for x in no)


def test_a_policy_that_never_lifts_the_bar_is_undecided_not_minus_1():
    # pose: the detector reads "not lifted"; rotation: the bar wobbles by a few degrees
    pose = _trials([None] * 6, [None] * 6, task="FineVLA-Pose-v1", pair=("upright", "lying"),
                   factor="pose", read={None: "not lifted"})
    turn = _trials([None] * 6, ["ccw"] * 6, task="FineVLA-Rotate-v1", pair=("cw", "ccw"),
                   factor="rotation", read=TURN)
    assert steerability(pose, ("upright", "lying"), np.random.default_rng(0))["S"] == -1.0
    d = steerability_decided(pose, ("upright", "lying"))
    assert np.isnan(d["S"]) and d["n"] == 0 and "'upright', 'lying'" in d["reason"]
    d = steerability_decided(turn, ("cw", "ccw"))
    assert (d["n_a"], d["n_b"]) == (0, 6) and "'cw'" in d["reason"]


def test_the_mean_over_pairs_averages_the_same_pairs_in_every_resample():
    # colour: follows when it acts, but the blue variant is decided in 1 scene of 6, so a
    # third of the resamples draw no decided blue trial; rotation: blind, exactly 0
    rare = _trials(["red"] * 6, ["blue"] + [None] * 5)
    blind = _trials(["cw", "ccw"] * 3, ["cw", "ccw"] * 3, task="FineVLA-Rotate-v1",
                    pair=("cw", "ccw"), factor="rotation", read=TURN)
    (g,) = summarize(pl.concat([rare, blind]))["groups"]
    rows = {r["task_name"]: r["steerability_decided"] for r in g["tasks"]}
    assert rows["color"]["undefined_share"] == pytest.approx((5 / 6) ** 6, abs=0.05)
    ci = g["S_decided_mean_ci"]
    assert ci["mean"] == 0.5 and ci["lo"] == 0.5 == ci["hi"]  # never a mean of rotation alone
