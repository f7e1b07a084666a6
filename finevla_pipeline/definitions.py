"""The one Dagster ``Definitions`` of the FineVLA pipeline.

Each module in ``finevla_pipeline.assets`` exposes ``ASSETS``, ``CHECKS`` and ``SENSORS``;
they are collected here together with the shared config resource.
"""

from __future__ import annotations

import importlib

import dagster as dg
from dagster_dask import dask_executor
from dagster_k8s import k8s_job_executor

from finevla_pipeline.assets.common import FineVLAResource, source_partitions

ASSET_MODULES = [
    "finevla_pipeline.assets.ingest",
    "finevla_pipeline.assets.dedupe",
    "finevla_pipeline.assets.review",
    "finevla_pipeline.assets.annotate",
    "finevla_pipeline.assets.mixtures",
    "finevla_pipeline.assets.train",
    "finevla_pipeline.assets.evaluate",
    "finevla_pipeline.assets.bench",
    "finevla_pipeline.assets.report",
]


def _collect(attr: str) -> list:
    out: list = []
    for name in ASSET_MODULES:
        out.extend(getattr(importlib.import_module(name), attr, []))
    return out


# Groups whose assets are not partitioned per source (ratio, ratio x head, model, fan-in):
# the per-source jobs leave them out; each has its own job or is materialized by selection.
NON_SOURCE_GROUPS = ("train", "evaluate", "bench", "report")
SOURCE_ASSETS = dg.AssetSelection.all() - dg.AssetSelection.groups(*NON_SOURCE_GROUPS)

# The main job: every stage for one source partition (``make demo`` runs it per source).
finevla_main = dg.define_asset_job(
    "finevla_main", selection=SOURCE_ASSETS, partitions_def=source_partitions,
    description="raw ingest -> canonical -> DTW -> clusters -> representatives -> drafts "
                "-> review queue -> verified FG -> LeRobot export, for one source.")

# Beyond one machine: the same stages with Dagster's dask or k8s executor; run configs in
# workflows/ (one run per source partition, dtw_distances takes a whole node).
finevla_dask = dg.define_asset_job(
    "finevla_dask", selection=SOURCE_ASSETS, partitions_def=source_partitions,
    executor_def=dask_executor, description="finevla_main on a Dask cluster (dagster-dask).")
dedupe_dask = dg.define_asset_job(
    "dedupe_dask", selection=dg.AssetSelection.groups("dedupe"),
    partitions_def=source_partitions, executor_def=dask_executor,
    description="The dedupe stages on a Dask cluster.")
dedupe_k8s = dg.define_asset_job(
    "dedupe_k8s", selection=dg.AssetSelection.groups("dedupe"),
    partitions_def=source_partitions, executor_def=k8s_job_executor,
    description="The dedupe stages, one Kubernetes pod per step (dagster-k8s).")

# The training mixtures, one run per ratio partition (reads every training source's tables).
training_mixtures_job = dg.define_asset_job(
    "training_mixtures_job", selection=dg.AssetSelection.assets("training_mixtures"),
    description="FG:Raw training mixtures (one ratio partition) and their FG-fraction check.")

# Policy training, one run per (ratio, head) partition of policy_checkpoints.
policy_training_job = dg.define_asset_job(
    "policy_training_job", selection=dg.AssetSelection.assets("policy_checkpoints"),
    description="Train one steerable policy (ratio x head) on its training mixture.")

defs = dg.Definitions(
    assets=_collect("ASSETS"),
    asset_checks=_collect("CHECKS"),
    sensors=_collect("SENSORS"),
    jobs=[finevla_main, finevla_dask, dedupe_dask, dedupe_k8s, training_mixtures_job,
          policy_training_job],
    resources={"finevla": FineVLAResource()},
)
