"""An episodes folder: ``episode_<n>.mcap`` files, ``episodes.json`` (the provenance record) and ``frame.png``.

Kept apart from the renderer so that reading a folder (the dataset export) imports nothing of it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from affordgen_ops.episodes.record import RECORD_SCHEMA
from affordgen_ops.errors import AffordGenError

RECORD_NAME = "episodes.json"
PICTURE_NAME = "frame.png"


def check_output_dir(out_dir: Path) -> None:
    """Refuse to replace a folder that is not an episodes folder (a user's ``--out`` that holds other files)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or (any(out_dir.iterdir()) and not _is_ours(out_dir))):
        raise AffordGenError(f"{out_dir}: exists and is not an episodes folder; choose another --out or remove it")


def _is_ours(out_dir: Path) -> bool:
    try:
        return json.loads((out_dir / RECORD_NAME).read_text()).get("schema") == RECORD_SCHEMA
    except (OSError, ValueError, AttributeError):
        return False


def read_record(out_dir: Path | str) -> dict[str, Any]:
    """An episodes folder's ``episodes.json``; one clear line when the folder is not one."""
    out_dir = Path(out_dir)
    if not _is_ours(out_dir):
        raise AffordGenError(f"{out_dir}: not an episodes folder (no {RECORD_NAME} of schema {RECORD_SCHEMA})")
    return json.loads((out_dir / RECORD_NAME).read_text())
