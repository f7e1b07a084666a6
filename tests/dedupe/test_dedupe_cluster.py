"""Clustering, k selection edge cases, representatives, planted strategies (ARI)."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from dedupe_synth import EEF_FIELD_MAP, planted, planted_grasps, strategy_episode
from sklearn.metrics import adjusted_rand_score

from finevla_pipeline.config import DTWSpec
from finevla_pipeline.dedupe.cluster import (
    ClusterSpec,
    choose_cut,
    cluster_matrix,
    split_by_facts,
)
from finevla_pipeline.dedupe.pipeline import cluster_tasks, compute_task_matrices, fact_key
from finevla_pipeline.dedupe.representatives import member_table, n_representatives, quality_scores
from finevla_pipeline.dedupe.sequences import task_id, task_sequences


def test_choose_cut_rules() -> None:
    assert choose_cut(np.array([]))[0] is None
    assert choose_cut(np.array([3.0]))[0] is None  # 2 trajectories
    assert choose_cut(np.array([0.0, 0.0, 0.0]))[0] is None  # identical
    assert choose_cut(np.array([0.0, 0.0, 5.0]))[0] is None  # one positive height
    assert choose_cut(np.array([2.0, 2.0, 2.0]))[0] is None  # no positive gap
    assert choose_cut(np.array([1.0, 1.1, 10.0, 11.0]))[0] == 1  # gap 1.1 -> 10
    assert choose_cut(np.array([0.0, 1.0, 1.2, 9.0]))[0] == 2  # zero lower height ignored


def test_cluster_edge_cases() -> None:
    one = cluster_matrix(np.zeros((1, 1)))
    assert one.k == 1 and one.labels.tolist() == [0]
    two = cluster_matrix(np.array([[0.0, 4.0], [4.0, 0.0]]))
    assert two.k == 1 and two.labels.tolist() == [0, 0]
    same = cluster_matrix(np.zeros((5, 5)))
    assert same.k == 1 and "positive" in same.rule
    with pytest.raises(ValueError, match="no trajectories"):
        cluster_matrix(np.zeros((0, 0)))
    bad = np.zeros((3, 3))
    bad[0, 1] = np.nan
    with pytest.raises(ValueError, match=r"non-finite entry at \[0, 1\]"):
        cluster_matrix(bad)
    with pytest.raises(ValueError, match="symmetric"):
        cluster_matrix(np.array([[0.0, 1.0], [2.0, 0.0]]))


def test_ties_are_deterministic() -> None:
    # two groups of 3 with all-equal intra and inter distances: many tied merges
    M = np.full((6, 6), 5.0)
    for g in (range(3), range(3, 6)):
        for i in g:
            for j in g:
                M[i, j] = 1.0
    np.fill_diagonal(M, 0.0)
    a, b = cluster_matrix(M), cluster_matrix(M.copy())
    assert a.k == 2 and np.array_equal(a.labels, b.labels)
    assert a.labels.tolist() == [0, 0, 0, 1, 1, 1]


def test_blocks_recovered() -> None:
    rng = np.random.default_rng(0)
    truth = np.repeat([0, 1, 2], [5, 4, 3])
    M = np.where(truth[:, None] == truth[None, :], 1.0, 8.0) + rng.uniform(0, 0.3, (12, 12))
    M = (M + M.T) / 2
    np.fill_diagonal(M, 0.0)
    cl = cluster_matrix(M)
    assert cl.k == 3 and adjusted_rand_score(truth, cl.labels) == 1.0
    assert np.bincount(cl.labels).tolist() == [5, 4, 3]  # largest cluster first


def test_representatives_counts_and_distances() -> None:
    assert [n_representatives(s) for s in (1, 2, 9, 10, 50)] == [1, 2, 2, 3, 3]
    truth = np.repeat([0, 1, 2], [12, 3, 1])
    M = np.where(truth[:, None] == truth[None, :], 1.0, 9.0)
    M += np.random.default_rng(1).uniform(0, 0.5, M.shape)
    M = (M + M.T) / 2
    np.fill_diagonal(M, 0.0)
    ids = [f"s/{i}" for i in range(len(truth))]
    cl = cluster_matrix(M)
    df = member_table("t", "t-0", ids, M, cl, np.ones(len(ids)))
    assert df.height == len(ids)
    reps = df.filter(pl.col("is_representative")).group_by("cluster_size").len()
    assert dict(reps.iter_rows()) == {12: 3, 3: 2, 1: 1}
    for r in df.iter_rows(named=True):
        i = ids.index(r["episode_id"])
        assert r["rep_distances"] == [M[i, ids.index(e)] for e in r["rep_episode_ids"]]
        assert r["dist_to_rep"] == min(r["rep_distances"]) and r["dist_to_rep"] <= r["radius"]
        if r["is_representative"]:
            assert r["dist_to_rep"] == 0.0
    # the medoid wins rank 0 at equal quality
    top = df.filter(pl.col("rank") == 0)
    assert (top["episode_id"] == top["medoid_episode_id"]).all()


def test_quality_prefers_smooth_intact() -> None:
    q = quality_scores([
        {"video_status": "ok", "black_fraction": 0.0, "mean_sq_jerk": 1.0},
        {"video_status": "ok", "black_fraction": 0.0, "mean_sq_jerk": 10.0},
        {"video_status": "video_unreadable", "black_fraction": None, "mean_sq_jerk": 1.0},
        {"video_status": "ok", "black_fraction": 0.1, "mean_sq_jerk": None},
    ])
    assert q[0] > q[1] > q[2] and 0 <= q.min() and q.max() <= 1 and np.isfinite(q[3])


def test_task_id_is_safe_and_stable() -> None:
    a = task_id("Pick up the yellow bottle on the table.")
    assert a == task_id("Pick up the yellow bottle on the table.")
    assert a.startswith("pick_up_the_yellow_bottle") and "/" not in a and " " not in a
    assert task_id("Pick up the yellow bottle on the table!") != a
    assert task_id("???").startswith("task-")


@pytest.mark.parametrize("strategies,seed", [((0, 1, 2), 0), ((0, 1, 2, 3), 1),
                                             ((0, 1, 2, 3, 4), 2)])
def test_planted_strategies_recovered(strategies: tuple[int, ...], seed: int) -> None:
    frames, episodes, truth = planted(per=8, strategies=strategies, seed=seed)
    mats = compute_task_matrices(frames, episodes, EEF_FIELD_MAP, DTWSpec())
    assert len(mats) == 1
    members, summary = cluster_tasks(mats, episodes)
    pos = {e: i for i, e in enumerate(episodes["episode_id"].to_list())}
    pred = np.zeros(len(pos), np.int64)
    for r in members.iter_rows(named=True):
        pred[pos[r["episode_id"]]] = r["cluster_index"]
    ari = adjusted_rand_score(truth, pred)
    assert ari >= 0.95, (ari, summary)


def test_sequences_joint_normalisation_and_tasks() -> None:
    frames, episodes, _ = planted(per=3, strategies=(0, 1))
    episodes = episodes.with_columns(
        pl.when(pl.col("episode_index") % 2 == 0).then(pl.lit("task a"))
        .otherwise(pl.lit("task b")).alias("task"),
        (pl.col("episode_index") != 1).alias("kept"))
    ts = task_sequences(frames, episodes, EEF_FIELD_MAP, DTWSpec(w_grip=7.0))
    assert [t.task for t in ts] == ["task a", "task b"]
    assert "syn/1" not in ts[1].episode_ids  # rejected episodes are left out
    assert ts[0].cost.w_grip == 7.0 and ts[0].cost.dim == 8 and ts[0].role == "action"


def _labels(members: pl.DataFrame, episodes: pl.DataFrame) -> np.ndarray:
    pos = {e: i for i, e in enumerate(episodes["episode_id"].to_list())}
    pred = np.zeros(len(pos), np.int64)
    for r in members.iter_rows(named=True):
        pred[pos[r["episode_id"]]] = r["cluster_index"]
    return pred


def _matrix(frames: pl.DataFrame, episodes: pl.DataFrame, spec: DTWSpec | None = None
            ) -> np.ndarray:
    return compute_task_matrices(frames, episodes, EEF_FIELD_MAP, spec or DTWSpec())[0].distances


def test_choose_cut_duplicate_tolerance() -> None:
    # a near-zero duplicate merge (1e-8) is not the lower side of a gap
    h = np.array([1e-8, 1.0, 1.1, 1.2, 9.0])
    assert choose_cut(h)[0] == 0  # without tolerance: the 1e-8 -> 1.0 "gap" wins
    assert choose_cut(h, dup_tol=1e-6 * h.max())[0] == 3


def test_duplicates_never_change_k() -> None:
    """Exact copies merge at height 0 (the half-chord rotation term) and are ignored by the
    cut: one copy added to two planted groups of 8 keeps k = 2, ten copies of one sequence
    are one cluster, and copies never change k of the planted grasp strategies."""
    rng = np.random.default_rng(3)
    eps = [strategy_episode(rng, s) for s in (0, 1) for _ in range(8)]
    from dedupe_synth import canonical_tables
    for extra in (0, 1, 3):
        fr, ep = canonical_tables("syn", eps + [eps[0]] * extra, ["t"] * (16 + extra))
        for cut in ("paper", "nested"):
            assert cluster_matrix(_matrix(fr, ep), ClusterSpec(cut=cut)).k == 2, (extra, cut)
    fr, ep = canonical_tables("syn", [eps[5]] * 10, ["t"] * 10)
    M = _matrix(fr, ep)
    assert np.all(M == 0.0)
    assert cluster_matrix(M).k == 1 and cluster_matrix(M, ClusterSpec(cut="paper")).k == 1
    for seed in (0, 1):
        base = planted_grasps(per=6, kinds=("top", "side", "yaw", "retry"), seed=seed)
        dup = planted_grasps(per=6, kinds=("top", "side", "yaw", "retry"), seed=seed,
                             duplicates=4)
        assert cluster_matrix(_matrix(*base[:2])).k == cluster_matrix(_matrix(*dup[:2])).k


@pytest.mark.parametrize("kinds", [("top", "side", "yaw"), ("top", "side", "yaw", "retry")])
def test_nested_cut_finds_every_planted_strategy(kinds: tuple[str, ...]) -> None:
    """Planted grasp strategies, unevenly separated (45 deg yaw << side grasp << retry):
    the nested cut recovers them (ARI >= 0.95 on every seed); the paper's single cut
    merges the strategies under the retry split (benchmarks/bench_cluster_rules.py runs 20
    seeds: mean ARI 0.99 nested vs 0.32 paper with the retry)."""
    aris, aris_paper = [], []
    for seed in range(4):
        frames, episodes, truth = planted_grasps(per=10, kinds=kinds, seed=seed)
        members, summary = cluster_tasks(compute_task_matrices(
            frames, episodes, EEF_FIELD_MAP, DTWSpec()), episodes, spec=DTWSpec())
        aris.append(adjusted_rand_score(truth, _labels(members, episodes)))
        paper, _ = cluster_tasks(compute_task_matrices(
            frames, episodes, EEF_FIELD_MAP, DTWSpec()), episodes, spec=DTWSpec(cut="paper"))
        aris_paper.append(adjusted_rand_score(truth, _labels(paper, episodes)))
        assert summary[0]["k_paper"] == int(paper["cluster_index"].max()) + 1
    assert min(aris) >= 0.95, aris
    if "retry" in kinds:
        assert np.mean(aris_paper) < 0.5, aris_paper  # the under-split the nested cut fixes


def test_mds_embedding_is_finite_on_degenerate_matrices() -> None:
    """The cluster figure's MDS: a nearly one-dimensional matrix (which gave NaN with
    sklearn's own classical init) and an all-zero one (duplicates) embed to finite points
    that keep the 1-D order."""
    from finevla_pipeline.dedupe.plots import mds_embedding
    x = np.r_[np.linspace(0, 1, 8), [0.5 + 1e-9]]
    xy = mds_embedding(np.abs(x[:, None] - x[None, :]))
    assert np.isfinite(xy).all()
    main_axis = xy[:, int(np.argmax(xy.var(axis=0)))]
    assert abs(np.corrcoef(main_axis, x)[0, 1]) > 0.999
    assert np.array_equal(mds_embedding(np.zeros((5, 5))), np.zeros((5, 2)))


def test_split_by_facts_and_uniform_merge() -> None:
    dtw = np.array([0, 0, 0, 1, 1, 2, 2, 3])
    keys = ["a", "a", "b", "c", "c", "c", "c", None]
    lab, extra = split_by_facts(dtw, keys, merge_uniform=False)
    groups = {tuple(np.flatnonzero(lab == c)) for c in range(lab.max() + 1)}
    assert groups == {(0, 1), (2,), (3, 4), (5, 6), (7,)} and extra == 1
    # clusters 1 and 2 are both uniformly "c": one label fits them, they merge
    lab, extra = split_by_facts(dtw, keys)
    groups = {tuple(np.flatnonzero(lab == c)) for c in range(lab.max() + 1)}
    assert groups == {(0, 1), (2,), (3, 4, 5, 6), (7,)} and extra == 0
    assert lab.tolist() == [1, 1, 2, 0, 0, 0, 0, 3]  # by size, then first member
    # ... but only inside one parent (the paper cut they refine): across two, they stay
    parents = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    lab, _ = split_by_facts(dtw, keys, parents=parents)
    groups = {tuple(np.flatnonzero(lab == c)) for c in range(lab.max() + 1)}
    assert groups == {(0, 1), (2,), (3, 4), (5, 6), (7,)}
    with pytest.raises(ValueError, match="2 fact keys for 3 members"):
        split_by_facts(np.zeros(3), ["a", "b"])


def test_cluster_matrix_splits_by_facts() -> None:
    """Two groups the DTW cannot tell apart (one block of equal distances) but whose facts
    differ: the split follows the facts; ``split_facts=False`` and no keys leave one."""
    M = np.full((6, 6), 1.0)
    np.fill_diagonal(M, 0.0)
    keys = ["target=red cube"] * 3 + ["target=blue cube"] * 3
    assert cluster_matrix(M).k == 1
    cl = cluster_matrix(M, fact_keys=keys)
    assert cl.k == 2 and cl.labels.tolist() == [0, 0, 0, 1, 1, 1] and "signal facts" in cl.rule
    assert cluster_matrix(M, ClusterSpec(split_facts=False), keys).k == 1
    # two DTW blocks with one fact key each: the same key merges them, different keys not
    M2 = np.where(np.arange(6)[:, None] // 3 == np.arange(6)[None, :] // 3, 1.0, 9.0)
    np.fill_diagonal(M2, 0.0)
    assert cluster_matrix(M2, fact_keys=["arm=right"] * 6).k == 1
    assert cluster_matrix(M2, fact_keys=["arm=right"] * 3 + ["arm=left"] * 3).k == 2
    assert cluster_matrix(M2, ClusterSpec(merge_uniform=False), ["arm=right"] * 6).k == 2


class _F:  # stands in for review.label_facts.Facts (attributes only)
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_fact_key_zone_only_for_a_sided_arm() -> None:
    factors = ("target", "arm", "zone", "retry")
    main = _F(target="red cube", arm="main", zone="left", retry=False)
    assert fact_key(main, factors) == "target=red cube; arm=main; retry=False"
    assert fact_key(main, factors, zone_any_arm=True).endswith("zone=left; retry=False")
    left = _F(target="cube", arm="left", zone="right", retry=True)
    assert fact_key(left, factors) == "target=cube; arm=left; zone=right; retry=True"
    assert fact_key(_F(target="bar"), factors) == "target=bar"
    assert fact_key("signal annotator failed on x", factors) is None and fact_key(None, ()) is None


@pytest.mark.parametrize("kinds,seed", [(("top", "side", "yaw"), 11),
                                        (("top", "side", "yaw", "retry"), 15)])
def test_nested_min_height_keeps_a_strategys_slop_together(kinds, seed) -> None:
    """Seeds whose drawn yaw slop is bimodal: the relative gap inside one strategy passes
    ``nested_gap`` (the nested cut without a height floor splits it), but the split height
    stays far below ``nested_min_height``."""
    frames, episodes, truth = planted_grasps(per=10, kinds=kinds, seed=seed)
    M = _matrix(frames, episodes)
    assert adjusted_rand_score(truth, cluster_matrix(M).labels) == 1.0
    loose = cluster_matrix(M, ClusterSpec(nested_min_height=0.0))
    assert loose.k > len(kinds) and adjusted_rand_score(truth, loose.labels) < 0.95


def test_representatives_cover_distinct_facts() -> None:
    """Within the rank order, representatives prefer members with facts not yet covered (the
    gate then finds an agreeing one for more members); ranks stay 'representatives first'."""
    order = np.array([4, 0, 1, 2, 3])
    keys = ["zone=left", "zone=left", "zone=right", "zone=left", "zone=left"]
    from finevla_pipeline.dedupe.representatives import diverse_first
    assert diverse_first(order, 2, keys).tolist() == [4, 2, 0, 1, 3]
    assert diverse_first(order, 2, None).tolist() == order.tolist()
    assert diverse_first(order, 3, ["a"] * 5).tolist() == order.tolist()  # topped up by rank
    M = np.full((5, 5), 1.0)
    np.fill_diagonal(M, 0.0)
    cl = cluster_matrix(M)
    df = member_table("t", "t-0", [f"s/{i}" for i in range(5)], M, cl, np.ones(5),
                      rep_keys=["l", "l", "l", "r", "l"])
    reps = df.filter(pl.col("is_representative"))
    assert set(reps["episode_id"]) == {"s/0", "s/3"} and sorted(reps["rank"]) == [0, 1]

