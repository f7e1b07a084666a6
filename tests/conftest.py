"""Shared test fixtures: paths to the shared real data, temporary data roots and configs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data" / "real"
G1_V21 = SHARED_DATA / "g1_pick_bottle_v21"

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def g1_v21() -> Path:
    if not (G1_V21 / "meta" / "info.json").is_file():
        pytest.skip(f"real G1 data not found at {G1_V21} (needs a copy of shared/ at ../shared)")
    return G1_V21


@pytest.fixture
def dagster_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A real, empty Dagster instance directory with telemetry off."""
    home = tmp_path / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    monkeypatch.setenv("DAGSTER_HOME", str(home))
    return home


@pytest.fixture(autouse=True)
def _needs_vulkan(request: pytest.FixtureRequest) -> None:
    """Tests marked ``sim`` need SAPIEN with a Vulkan driver; they skip without one."""
    if request.node.get_closest_marker("sim") is None:
        return
    from finevla_policy.sim.vulkan import vulkan_status

    ok, reason = vulkan_status()
    if not ok:
        pytest.skip(reason)
