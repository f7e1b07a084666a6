"""Point SAPIEN at a Vulkan driver it accepts, before ``sapien`` is imported.

``scripts/setup_vulkan.sh`` unpacks a newer Mesa lavapipe into ``third_party/mesa`` (Debian 12)
or reports that the system one is fine (Debian 13). :func:`configure` sets
``VK_ICD_FILENAMES`` to the project ICD when it exists and the variable is unset, and preloads
the project's libraries (libdrm, ...) that the driver needs newer than the system's: the
dynamic loader reads ``LD_LIBRARY_PATH`` only at process start, so setting it here would be
too late, but a library already loaded under its soname satisfies the driver's dependency.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform
import subprocess
import sys
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[2]
MESA_DIR = Path(os.environ.get("FINEVLA_MESA_DIR") or PROJECT_ROOT / "third_party" / "mesa")
SETUP_HINT = "run scripts/setup_vulkan.sh (or `make setup`) to fetch a Mesa lavapipe driver"


def _multiarch() -> str:
    return f"{platform.machine()}-linux-gnu"


def project_icd() -> Path | None:
    icd = MESA_DIR / "lvp_icd.json"
    return icd if icd.is_file() else None


def _preload_project_libs() -> list[str]:
    libdir = MESA_DIR / "root" / "usr" / "lib" / _multiarch()
    loaded = []
    for lib in sorted(libdir.glob("lib*.so.*")):
        if lib.name.startswith("libvulkan_"):
            continue
        if lib.suffixes[-1].isdigit() or lib.name.count(".so.") == 1:
            try:
                ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
                loaded.append(lib.name)
            except OSError as err:
                raise RuntimeError(f"cannot preload {lib} for the Vulkan driver: {err}") from err
    return loaded


@functools.cache
def configure() -> str | None:
    """Set ``VK_ICD_FILENAMES`` from the project folder if present. Returns the ICD in use.

    Must run before ``sapien`` is imported (``finevla_policy.sim`` modules call it first).
    An ICD already named in the environment wins.
    """
    if "sapien" in sys.modules and "VK_ICD_FILENAMES" not in os.environ:
        # too late to choose a driver for this process; say so rather than guess
        return None
    if os.environ.get("VK_ICD_FILENAMES"):
        icd = os.environ["VK_ICD_FILENAMES"]
        if project_icd() is not None and icd == str(project_icd()):
            _preload_project_libs()
        return icd
    icd = project_icd()
    if icd is None:
        return None
    os.environ["VK_ICD_FILENAMES"] = str(icd)
    _preload_project_libs()
    return str(icd)


_PROBE = (
    "import finevla_policy.sim.vulkan as v; v.configure();"
    "import sapien, sys;"
    "sapien.render.RenderSystem(); print('ok')"
)


@functools.cache
def vulkan_status() -> tuple[bool, str]:
    """(available, reason). Probes SAPIEN's renderer in a subprocess (a crash stays there)."""
    env = dict(os.environ)
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, check=False,
                             timeout=120, env=env, cwd=PROJECT_ROOT)
    except subprocess.TimeoutExpired:
        return False, "probing SAPIEN's Vulkan renderer timed out"
    if out.returncode == 0 and out.stdout.strip().endswith("ok"):
        return True, f"Vulkan ICD: {os.environ.get('VK_ICD_FILENAMES') or project_icd() or 'system'}"
    tail = (out.stderr or out.stdout).strip().splitlines()[-1:] or ["(no output)"]
    return False, f"no Vulkan driver SAPIEN accepts ({tail[0][:200]}); {SETUP_HINT}"
