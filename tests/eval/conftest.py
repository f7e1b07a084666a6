"""Sim tests: those marked ``sim`` need SAPIEN with a Vulkan driver; they skip without one."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _needs_vulkan(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("sim") is None:
        return
    from finevla_policy.sim.vulkan import vulkan_status

    ok, reason = vulkan_status()
    if not ok:
        pytest.skip(reason)
