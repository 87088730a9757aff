"""The process environment AffordGen needs, set from inside Python: no ``source scripts/env.sh`` required.

``scripts/setup.sh`` writes ``affordgen_env.pth`` into the venv's site-packages; Python runs it at every
start-up of ``.venv/bin/python`` and of every console script of the venv (``affordgen``, ``dagster``,
``dg``, ``pytest``), and it calls :func:`configure`. What it sets (only where unset):

- **Vulkan for SAPIEN** when setup installed the software device in ``.vulkan/root`` (machines without a
  GPU). The dynamic loader reads ``LD_LIBRARY_PATH`` once, at process start, so exporting it here helps
  child processes only. For this process: ``VK_ICD_FILENAMES`` names ``.vulkan/lvp_icd.json``, whose
  ``library_path`` is absolute (the packaged json names the driver without a path);
  ``SAPIEN_VULKAN_LIBRARY_PATH`` makes SAPIEN ``dlopen`` the Vulkan loader that came with that driver
  (``sapien/_vulkan_tricks.py`` otherwise looks for ``libvulkan.so.1`` along ``LD_LIBRARY_PATH``); and the
  newer ``libdrm`` the driver needs is loaded first with ``RTLD_GLOBAL``, so the driver's own
  ``libdrm.so.2`` dependency resolves to it rather than to the system's older one.
- ``DAGSTER_HOME``: the project's ``.dagster_home`` (SQLite, telemetry off), so ``dagster`` and ``dg``
  see the partitions and runs the ``affordgen`` commands made.
- ``HF_HUB_OFFLINE=1``: nothing downloads at run time.

No third-party import, no file written: it runs before anything else in every process of the venv.
``AFFORDGEN_RUNTIME_ENV=0`` turns it off (setup's probe of the machine's own Vulkan device does).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
VULKAN_ROOT = PROJECT_ROOT / ".vulkan" / "root"
VULKAN_LIB_DIR = VULKAN_ROOT / "usr" / "lib" / "x86_64-linux-gnu"
PACKAGED_ICD = VULKAN_ROOT / "usr" / "share" / "vulkan" / "icd.d" / "lvp_icd.json"
#: The ICD json with an absolute ``library_path`` (written by :func:`write_absolute_icd` during setup).
ABSOLUTE_ICD = PROJECT_ROOT / ".vulkan" / "lvp_icd.json"
DAGSTER_HOME = PROJECT_ROOT / ".dagster_home"
#: Libraries of the software driver's packages loaded before the driver, in dependency order.
PRELOAD = ("libdrm.so.2", "libdrm_amdgpu.so.1")


def write_absolute_icd() -> Path:
    """Write ``.vulkan/lvp_icd.json``: the packaged ICD json with the driver's absolute path (setup runs it)."""
    record = json.loads(PACKAGED_ICD.read_text())
    record["ICD"]["library_path"] = str(VULKAN_LIB_DIR / Path(record["ICD"]["library_path"]).name)
    tmp = ABSOLUTE_ICD.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=4) + "\n")
    tmp.replace(ABSOLUTE_ICD)
    return ABSOLUTE_ICD


def _configure_vulkan(environ: os._Environ | dict) -> None:
    if not (ABSOLUTE_ICD.is_file() and PACKAGED_ICD.is_file()) or "VK_ICD_FILENAMES" in environ:
        return  # a GPU machine (no software driver installed), or the user chose a device
    environ["VK_ICD_FILENAMES"] = str(ABSOLUTE_ICD)
    environ.setdefault("SAPIEN_VULKAN_LIBRARY_PATH", str(VULKAN_LIB_DIR / "libvulkan.so.1"))
    paths = [p for p in environ.get("LD_LIBRARY_PATH", "").split(":") if p]
    if str(VULKAN_LIB_DIR) not in paths:
        environ["LD_LIBRARY_PATH"] = ":".join([str(VULKAN_LIB_DIR), *paths])
    for name in PRELOAD:
        library = VULKAN_LIB_DIR / name
        if library.exists():
            with contextlib.suppress(OSError):  # the driver then takes the system's; setup's probe would say
                ctypes.CDLL(str(library), mode=ctypes.RTLD_GLOBAL)


def configure(environ: os._Environ | dict | None = None) -> None:
    """Set what AffordGen's processes need where it is unset (see the module docstring)."""
    environ = os.environ if environ is None else environ
    if environ.get("AFFORDGEN_RUNTIME_ENV") == "0":
        return  # setup's probe of the machine's own Vulkan device must not see the software one
    _configure_vulkan(environ)
    environ.setdefault("DAGSTER_HOME", str(DAGSTER_HOME))
    environ.setdefault("HF_HUB_OFFLINE", "1")
