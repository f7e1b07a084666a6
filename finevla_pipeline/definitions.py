"""The one Dagster ``Definitions`` of the FineVLA pipeline.

Each module in ``finevla_pipeline.assets`` exposes ``ASSETS``, ``CHECKS`` and ``SENSORS``;
they are collected here together with the shared config resource.
"""

from __future__ import annotations

import importlib

import dagster as dg

from finevla_pipeline.assets.common import FineVLAResource

ASSET_MODULES = [
    "finevla_pipeline.assets.ingest",
    "finevla_pipeline.assets.dedupe",
    "finevla_pipeline.assets.review",
    "finevla_pipeline.assets.annotate",
]


def _collect(attr: str) -> list:
    out: list = []
    for name in ASSET_MODULES:
        out.extend(getattr(importlib.import_module(name), attr, []))
    return out


defs = dg.Definitions(
    assets=_collect("ASSETS"),
    asset_checks=_collect("CHECKS"),
    sensors=_collect("SENSORS"),
    jobs=[],
    resources={"finevla": FineVLAResource()},
)
