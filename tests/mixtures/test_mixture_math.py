"""The mixture arithmetic on a hand-made pool (no simulator): sampling and pairing are exact
in expectation, the simulated-epoch check catches a wrong fraction, bad ratio syntax and a
missing verified table give clear errors."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import yaml
from conftest import synthetic_pool

from finevla_pipeline.config import ConfigError, load_config
from finevla_pipeline.mixtures.manifest import (
    MixtureError,
    build_manifest,
    expected_fg_fraction,
)
from finevla_pipeline.mixtures.pool import MissingInputError, episode_pool, in_bench_split
from finevla_pipeline.mixtures.ratios import RATIO_KEYS, parse_ratio
from finevla_pipeline.mixtures.sampling import (
    check_fraction,
    draw_epoch,
    draw_iid,
    observed_fg_fraction,
)
from finevla_pipeline.storage import DataRoot, write_parquet


@pytest.mark.parametrize("key", RATIO_KEYS)
@pytest.mark.parametrize("mode", ["sampling", "pairing"])
def test_exact_in_expectation(key: str, mode: str) -> None:
    ratio = parse_ratio(key)
    pool = synthetic_pool(n_episodes=12, fg_every=3)  # 4 of 12 episodes have FG
    m = build_manifest(pool, ratio, mode, "representatives")
    assert m["weight"].sum() == pytest.approx(1.0) and (m["weight"] > 0).all()
    # the weights give a/(a+b) exactly (pairing: among draws of FG episodes)
    assert expected_fg_fraction(m, mode) == pytest.approx(ratio.fg_fraction, abs=1e-12)
    if mode == "sampling":  # within each dataset every row is equally likely
        for kind in ("fg", "raw"):
            w = m.filter(pl.col("instruction_kind") == kind)["weight"]
            assert w.len() == 0 or w.max() == pytest.approx(w.min())
    else:  # every usable episode is drawn with probability 1/12
        per_ep = m.group_by("episode_id").agg(pl.col("weight").sum())["weight"]
        assert per_ep.len() == 12 and np.allclose(per_ep.to_numpy(), 1 / 12)
    # 200k independent draws agree with the weights within 4 standard errors
    n = 200_000
    obs = observed_fg_fraction(m, draw_iid(m, n, seed=7), mode)
    p = ratio.fg_fraction
    denom = n if mode == "sampling" else n * 4 / 12
    assert abs(obs - p) <= 4 * np.sqrt(p * (1 - p) / denom) + 1e-12
    # one systematic epoch is within 1/n of the configured fraction
    epoch = observed_fg_fraction(m, draw_epoch(m, 5000, seed=1), mode)
    assert abs(epoch - p) <= 2 / (5000 * (4 / 12 if mode == "pairing" else 1))


def test_pairing_keeps_trajectory_frequencies_sampling_does_not() -> None:
    pool = synthetic_pool(n_episodes=12, fg_every=3)
    ratio = parse_ratio("4:1")
    sampling = build_manifest(pool, ratio, "sampling", "representatives")
    pairing = build_manifest(pool, ratio, "pairing", "representatives")
    fg_eps = {f"synth/{i}" for i in range(0, 12, 3)}
    share = {name: float(m.filter(pl.col("episode_id").is_in(fg_eps))["weight"].sum())
             for name, m in (("sampling", sampling), ("pairing", pairing))}
    assert share["pairing"] == pytest.approx(4 / 12)
    assert share["sampling"] == pytest.approx(0.8 + 0.2 * 4 / 12)  # FG episodes oversampled
    assert observed_fg_fraction(pairing, np.arange(pairing.height), "pairing") == \
        pytest.approx(0.5)  # one fg and one raw row per FG episode (drawn once each)


def test_fg_set_representatives_vs_verified() -> None:
    pool = synthetic_pool(n_episodes=12, fg_every=2, propagated_every=4)  # 0,4,8 propagated
    reps = build_manifest(pool, parse_ratio("fg_only"), "sampling", "representatives")
    allv = build_manifest(pool, parse_ratio("fg_only"), "sampling", "verified")
    assert sorted(reps["episode_index"]) == [2, 6, 10]
    assert sorted(allv["episode_index"]) == [0, 2, 4, 6, 8, 10]
    assert set(allv["fg_provenance"]) == {"verified", "propagated"}


def test_check_catches_a_wrong_fraction() -> None:
    pool = synthetic_pool(n_episodes=30, fg_every=3)
    ratio = parse_ratio("1:2")
    good = build_manifest(pool, ratio, "sampling", "representatives")
    res = check_fraction(good, ratio, "sampling", seed=0)
    assert res.passed and abs(res.observed - 1 / 3) <= 0.02 and res.draws == \
        int(good.unique("episode_id")["length"].sum())
    # the 1:1 weights under the 1:2 key: observed 0.5, configured 0.333
    wrong = build_manifest(pool, parse_ratio("1:1"), "sampling", "representatives")
    bad = check_fraction(wrong, ratio, "sampling", seed=0)
    assert not bad.passed and bad.observed == pytest.approx(0.5, abs=0.01)
    # weights that are merely proportional to row counts (a common bug): 10 fg vs 30 raw
    naive = good.with_columns(weight=pl.lit(1.0 / good.height))
    assert not check_fraction(naive, ratio, "sampling", seed=0).passed
    # 3 points off fails, 1 point off passes (the 2-point tolerance)
    for delta, passes in ((0.03, False), (0.01, True)):
        fg = naive["instruction_kind"] == "fg"
        p = 1 / 3 + delta
        w = np.where(fg, p / fg.sum(), (1 - p) / (~fg).sum())
        assert check_fraction(good.with_columns(weight=pl.Series(w)), ratio, "sampling",
                              seed=0, epoch_draws=20_000).passed is passes


def test_check_pairing_per_trajectory() -> None:
    pool = synthetic_pool(n_episodes=12, fg_every=3)
    ratio = parse_ratio("1:1")
    m = build_manifest(pool, ratio, "pairing", "representatives")
    assert check_fraction(m, ratio, "pairing", seed=3).passed
    # read as a sampling mixture the overall FG share is 1/6, far from 1/2
    assert not check_fraction(m, ratio, "sampling", seed=3).passed


def test_draw_epoch_is_seeded() -> None:
    m = build_manifest(synthetic_pool(), parse_ratio("1:2"), "sampling", "representatives")
    a, b, c = (draw_epoch(m, 500, s) for s in (5, 5, 6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("bad", ["1-2", "1:0", "0:3", "a:b", "1:2:3", "", "raw"])
def test_bad_ratio_syntax(bad: str) -> None:
    with pytest.raises(ValueError, match=f"ratio {bad!r}"):
        parse_ratio(bad)


def test_bad_train_config_names_the_field(tmp_path) -> None:
    path = tmp_path / "finevla.yaml"
    base = {"sources": [{"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef"}]}
    for train, field, msg in (({"ratios": ["1:2", "2-1"]}, "train.ratios", "ratio '2-1'"),
                              ({"mode": "mixing"}, "train.mode", "sampling"),
                              ({"fg_set": "all"}, "train.fg_set", "representatives"),
                              ({"bench_split": {"fraction": 1.5}}, "train.bench_split.fraction",
                               "less than 1")):
        path.write_text(yaml.safe_dump({**base, "train": train}))
        with pytest.raises(ConfigError) as err:
            load_config(path)
        assert field in str(err.value) and msg in str(err.value), str(err.value)
    # train.sources is checked where it is used (a strict=False load validates each source
    # alone, where the others' names are unknown)
    path.write_text(yaml.safe_dump({**base, "train": {"sources": ["g1"]}}))
    with pytest.raises(ConfigError, match=r"train.sources: unknown source\(s\) \['g1'\]"):
        load_config(path).train_sources()
    assert [s.name for s in load_config(path, strict=False).sources] == ["sim"]


def _tables(cfg_path, root: DataRoot, source: str, n: int = 4) -> None:
    eids = [f"{source}/{i}" for i in range(n)]
    write_parquet(pl.DataFrame({"episode_id": eids, "episode_index": list(range(n)),
                                "task": ["pick it"] * n, "length": [50] * n,
                                "dataset_dir": [None] * n},
                               schema_overrides={"dataset_dir": pl.String}),
                  root.raw_index(source))
    write_parquet(pl.DataFrame({"episode_id": eids, "kept": [True, True, False, True],
                                "reason": [None, None, "too short", None]}),
                  root.canonical_episodes(source))


def test_missing_verified_table_names_source_and_asset(tmp_path) -> None:
    path = tmp_path / "finevla.yaml"
    path.write_text(yaml.safe_dump({
        "data_root": str(tmp_path / "data"), "train": {"bench_split": {"fraction": 0.0}},
        "sources": [{"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef"}]}))
    cfg = load_config(path)
    root = DataRoot(cfg.root)
    with pytest.raises(MissingInputError, match=r"raw/sim/index.parquet.*raw_episodes.*'sim'"):
        episode_pool(cfg)
    _tables(path, root, "sim")
    with pytest.raises(MissingInputError,
                       match=r"verified/sim.parquet: not found; materialize "
                             r"verified_annotations for source partition 'sim'"):
        episode_pool(cfg, need_fg=True)
    pool = episode_pool(cfg, need_fg=False)  # raw_only needs no FG table
    assert pool.filter(pl.col("episode_id") == "sim/2")["excluded"][0] == \
        "quality gate: too short"
    with pytest.raises(MixtureError, match="no episode has an FG instruction"):
        build_manifest(pool, parse_ratio("1:2"), "sampling", "representatives")
    raw = build_manifest(pool, parse_ratio("raw_only"), "sampling", "representatives")
    assert sorted(raw["episode_id"]) == ["sim/0", "sim/1", "sim/3"]


def test_bench_split_is_stable_and_about_the_fraction() -> None:
    ids = [f"s/{i}" for i in range(4000)]
    inside = [e for e in ids if in_bench_split(e, 0.1, "finevla-bench")]
    assert 0.08 < len(inside) / len(ids) < 0.12
    # membership of an episode does not depend on the others
    assert [e for e in ids[:100] if in_bench_split(e, 0.1, "finevla-bench")] == \
        [e for e in inside if int(e[2:]) < 100]
    assert not any(in_bench_split(e, 0.0, "x") for e in ids)


def test_sim_source_without_ground_truth_is_an_error(tmp_path) -> None:
    """The held-out variants come from a sim dataset's ground truth: no silent pass."""
    path = tmp_path / "finevla.yaml"
    path.write_text(yaml.safe_dump({
        "data_root": str(tmp_path / "data"),
        "sources": [{"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef"}]}))
    cfg = load_config(path)
    root = DataRoot(cfg.root)
    _tables(path, root, "sim")
    dataset = tmp_path / "dataset"
    dataset.mkdir()
    index = pl.read_parquet(root.raw_index("sim")).with_columns(
        dataset_dir=pl.lit(str(dataset)))
    write_parquet(index, root.raw_index("sim"))
    with pytest.raises(MissingInputError, match=r"ground_truth.parquet: not found; source "
                                                r"'sim' is generated"):
        episode_pool(cfg, need_fg=False)
