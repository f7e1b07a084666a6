"""Fixtures of the mixture tests.

``sim_dag``: a small ``sim_bimanual`` source (FineVLA-Arm-v1: variants ``left``, ``right``
and the OOD ``left_to_right_zone``, one episode each, state only) taken through the real DAG
(ingest, canonical, DTW, clusters, representatives, signal drafts, sim-oracle review,
verified table) once per session. ``synthetic_pool``: a hand-made episode pool (a stand-in
for pool.episode_pool, named as such) for the arithmetic tests that need no simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import dagster as dg
import polars as pl
import pytest
import yaml

SIM_SOURCE = "sim_bimanual"  # a partition of the repository's finevla.yaml


@dataclass(frozen=True)
class SimDag:
    config_path: Path
    data_root: Path


def write_sim_config(path: Path, data_root: Path, train: dict | None = None) -> Path:
    path.write_text(yaml.safe_dump({
        "data_root": str(data_root),
        "sources": [{"name": SIM_SOURCE, "format": "maniskill",
                     "preset": "maniskill_two_panda_eef",
                     "sim": {"tasks": ["FineVLA-Arm-v1"], "episodes_per_variant": 1,
                             "seed": 3, "cameras": []}}],
        "train": {"sources": [SIM_SOURCE], "bench_split": {"fraction": 0.0},
                  **(train or {})}}))
    return path


@pytest.fixture(scope="session")
def sim_dag(tmp_path_factory: pytest.TempPathFactory) -> SimDag:
    from finevla_policy.sim.vulkan import vulkan_status

    ok, why = vulkan_status()
    if not ok:
        pytest.skip(why)
    from finevla_pipeline.assets.annotate import ASSETS as ANNOTATE
    from finevla_pipeline.assets.common import FineVLAResource
    from finevla_pipeline.assets.dedupe import ASSETS as DEDUPE
    from finevla_pipeline.assets.ingest import ASSETS as INGEST
    from finevla_pipeline.assets.review import review_queue, verified_annotations

    tmp = tmp_path_factory.mktemp("mixtures_sim")
    cfg = write_sim_config(tmp / "finevla.yaml", tmp / "data")
    with dg.instance_for_test() as instance:
        res = dg.materialize([*INGEST, *DEDUPE, *ANNOTATE, review_queue, verified_annotations],
                             partition_key=SIM_SOURCE, instance=instance,
                             resources={"finevla": FineVLAResource(config_path=str(cfg))})
    assert res.success
    return SimDag(cfg, tmp / "data")


def synthetic_pool(n_episodes: int = 12, fg_every: int = 3, propagated_every: int = 0,
                   source: str = "synth") -> pl.DataFrame:
    """A hand-made pool: episode i has a verified FG instruction when i % fg_every == 0
    (``propagated`` when propagated_every divides i too), lengths 40 + 7 i."""
    from finevla_pipeline.mixtures.pool import POOL_SCHEMA

    rows = []
    for i in range(n_episodes):
        has = i % fg_every == 0
        prov = "propagated" if has and propagated_every and i % propagated_every == 0 \
            else "verified"
        rows.append({"episode_id": f"{source}/{i}", "source": source, "episode_index": i,
                     "length": 40 + 7 * i, "task": "pick it", "variant": None,
                     "raw_instruction": "pick it",
                     "fg_instruction": f"Reach object {i}. Grasp it. Lift it." if has else None,
                     "fg_provenance": prov if has else None, "excluded": None})
    return pl.DataFrame(rows, schema=POOL_SCHEMA)
