"""The sim ground truth is keyed by its own source's episode ids (``sim_bimanual/N``, not
``sim/N``), so everything that joins on ``episode_id`` finds its rows."""

from __future__ import annotations

import polars as pl
import pytest
import yaml

pytestmark = [pytest.mark.slow, pytest.mark.sim]


def test_ground_truth_of_a_second_sim_source_joins_on_episode_id(tmp_path) -> None:
    from finevla_pipeline.config import load_config
    from finevla_pipeline.sources import prepare_source
    from finevla_pipeline.storage import DataRoot, episode_id
    from finevla_policy.sim.recording import load_ground_truth

    cfg_path = tmp_path / "finevla.yaml"
    cfg_path.write_text(yaml.safe_dump({"data_root": "data", "sources": [
        {"name": "sim_two", "format": "maniskill", "preset": "maniskill_panda_eef",
         "sim": {"tasks": ["color"], "episodes_per_variant": 1, "seed": 3, "cameras": []}}]}))
    cfg = load_config(cfg_path)
    src = cfg.source("sim_two")
    ddir = prepare_source(cfg, src, DataRoot(cfg.root))
    truths = load_ground_truth(ddir)
    assert [t.episode_id for t in truths.values()] == ["sim_two/0", "sim_two/1"]
    assert {t.source for t in truths.values()} == {"sim_two"}
    # the pipeline's ids (raw index, clusters, drafts, verified) join every GT row
    ids = pl.DataFrame({"episode_id": [episode_id(src.name, i) for i in range(2)]})
    gt = pl.read_parquet(ddir / "ground_truth.parquet")
    assert ids.join(gt, on="episode_id", how="inner").height == 2
    # the recorded TCP tracks the oracle judges words against, one per episode
    from finevla_policy.sim.recording import load_tcp_tracks

    tracks = load_tcp_tracks(ddir)
    assert sorted(tracks) == [0, 1] and list(tracks[0]) == ["main"]
    tcp = tracks[0]["main"]
    assert tcp.shape == (truths[0].steps[-1].end, 7)
    assert abs(float((tcp[:, 3:] ** 2).sum(axis=1).max()) - 1.0) < 1e-3
