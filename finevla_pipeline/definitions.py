"""The one Dagster ``Definitions`` of the FineVLA pipeline.

Each module in ``finevla_pipeline.assets`` exposes ``ASSETS``, ``CHECKS`` and ``SENSORS``;
they are collected here together with the shared config resource.

Runs execute in-process by default (``executor=in_process_executor``): the multiprocess
executor starts a process per step that imports the code location again (~10 s a step on
2 cores, 173 s of wall for 59 s of work on an 8-episode partition). ``finevla_main_multiprocess``
keeps the process-per-step executor for large partitions, and the Dask/k8s jobs live in
``finevla_pipeline.definitions_scale`` so that loading this module never imports dask,
distributed or the kubernetes client.

Importing this module does no work: no config is read and no asset module is imported.
Dagster finds the ``@dg.definitions`` loader :func:`load_defs` and calls it when the code
location loads; ``from finevla_pipeline.definitions import defs`` (tests, scripts) builds the
same cached object through the module's ``__getattr__``.
"""

from __future__ import annotations

import functools
import importlib
from typing import Any

import dagster as dg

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


# finevla_main_multiprocess starts its step processes from a forkserver that imported, once,
# the code location's modules and what a step process needs to open the instance (SQLite
# storage, SQLAlchemy, alembic): a step process then starts without importing them again
# (Dagster's default start method, spawn, re-imports all of it per step: ~10 s a step on 2
# cores). Module names only: nothing is imported until the executor starts the server.
FORKSERVER_PRELOAD = [
    "dagster", "dagster._core.instance.factory", "dagster._core.storage.sqlite_storage",
    "dagster._core.storage.legacy_storage", "alembic", "finevla_pipeline.launcher",
    "polars", "numpy", "finevla_pipeline.definitions", *ASSET_MODULES]


def _jobs(partitions: dg.PartitionsDefinition) -> list[dg.UnresolvedAssetJobDefinition]:
    """The jobs of this code location (the per-source ones over ``partitions``)."""
    return [
        # the main job: every stage for one source partition (``make demo`` runs it per source)
        dg.define_asset_job(
            "finevla_main", selection=SOURCE_ASSETS, partitions_def=partitions,
            description="raw ingest -> canonical -> DTW -> clusters -> representatives -> "
                        "drafts -> review queue -> verified FG -> LeRobot export, for one "
                        "source."),
        dg.define_asset_job(
            "finevla_main_multiprocess", selection=SOURCE_ASSETS, partitions_def=partitions,
            executor_def=dg.multiprocess_executor.configured(
                {"start_method": {"forkserver": {"preload_modules": FORKSERVER_PRELOAD}}},
                name="multiprocess_forkserver"),
            description="finevla_main with one process per step (large partitions: steps "
                        "overlap), forked from a server that imported the code location once."),
        # the training mixtures, one run per ratio partition (reads every training source)
        dg.define_asset_job(
            "training_mixtures_job", selection=dg.AssetSelection.assets("training_mixtures"),
            description="FG:Raw training mixtures (one ratio partition) and their FG-fraction "
                        "check."),
        # policy training, one run per (ratio, head) partition of policy_checkpoints
        dg.define_asset_job(
            "policy_training_job", selection=dg.AssetSelection.assets("policy_checkpoints"),
            description="Train one steerable policy (ratio x head) on its training mixture."),
    ]


@functools.cache
def build_defs() -> dg.Definitions:
    """The code location's ``Definitions``, built once per process: this imports the asset
    modules and reads the config for the partitions (importing this module does neither)."""
    from finevla_pipeline.assets.common import FineVLAResource, source_partitions_def

    return dg.Definitions(
        assets=_collect("ASSETS"),
        asset_checks=_collect("CHECKS"),
        sensors=_collect("SENSORS"),
        jobs=_jobs(source_partitions_def()),
        resources={"finevla": FineVLAResource()},
        executor=dg.in_process_executor,
    )


@dg.definitions
def load_defs() -> dg.Definitions:
    """What ``dagster ... -m finevla_pipeline.definitions`` loads (lazily, on demand)."""
    return build_defs()


def __getattr__(name: str) -> Any:
    """``defs`` is :func:`build_defs` (lazy, PEP 562): ``from ... import defs`` still works."""
    if name == "defs":
        return build_defs()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
