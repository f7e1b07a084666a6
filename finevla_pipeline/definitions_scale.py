"""The pipeline's definitions plus the jobs that run beyond one machine (a separate code
location, ``-m finevla_pipeline.definitions_scale``, so the default one stays light).

- ``finevla_dask`` / ``dedupe_dask``: the per-source stages on a Dask cluster (dagster-dask;
  run configs in ``workflows/``, one run per source partition, dtw_distances takes a node);
- ``dedupe_k8s``: the dedupe stages, one Kubernetes pod per step (dagster-k8s).
"""

from __future__ import annotations

import dagster as dg
from dagster_dask import dask_executor
from dagster_k8s import k8s_job_executor

from finevla_pipeline import definitions as _base  # a module: one Definitions at scope
from finevla_pipeline.assets.common import source_partitions
from finevla_pipeline.definitions import SOURCE_ASSETS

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

defs = dg.Definitions.merge(_base.defs, dg.Definitions(jobs=[finevla_dask, dedupe_dask, dedupe_k8s]))
