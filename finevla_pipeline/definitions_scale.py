"""The pipeline's definitions plus the jobs that run beyond one machine (a separate code
location, ``-m finevla_pipeline.definitions_scale``, so the default one stays light).

- ``finevla_dask`` / ``dedupe_dask``: the per-source stages on a Dask cluster (dagster-dask;
  run configs in ``workflows/``, one run per source partition, dtw_distances takes a node);
- ``dedupe_k8s``: the dedupe stages, one Kubernetes pod per step (dagster-k8s).
"""

from __future__ import annotations

import functools

import dagster as dg

from finevla_pipeline import definitions as _base  # the module, not its loader (one per scope)


def _scale_jobs(partitions: dg.PartitionsDefinition) -> list[dg.UnresolvedAssetJobDefinition]:
    from dagster_dask import dask_executor
    from dagster_k8s import k8s_job_executor

    return [
        dg.define_asset_job(
            "finevla_dask", selection=_base.SOURCE_ASSETS, partitions_def=partitions,
            executor_def=dask_executor,
            description="finevla_main on a Dask cluster (dagster-dask)."),
        dg.define_asset_job(
            "dedupe_dask", selection=dg.AssetSelection.groups("dedupe"),
            partitions_def=partitions, executor_def=dask_executor,
            description="The dedupe stages on a Dask cluster."),
        dg.define_asset_job(
            "dedupe_k8s", selection=dg.AssetSelection.groups("dedupe"),
            partitions_def=partitions, executor_def=k8s_job_executor,
            description="The dedupe stages, one Kubernetes pod per step (dagster-k8s)."),
    ]


@functools.cache
def build_scale_defs() -> dg.Definitions:
    """The base definitions plus the scale jobs, built once per process."""
    from finevla_pipeline.assets.common import source_partitions_def

    return dg.Definitions.merge(
        _base.build_defs(), dg.Definitions(jobs=_scale_jobs(source_partitions_def())))


@dg.definitions
def load_scale_defs() -> dg.Definitions:
    """What ``dagster ... -m finevla_pipeline.definitions_scale`` loads (lazily)."""
    return build_scale_defs()
