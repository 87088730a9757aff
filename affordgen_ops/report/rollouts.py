"""A few rollouts copied beside the report, as the MCAPs the evaluation recorded (they open in Foxglove).

Per evaluated recipe, from its unseen group (else its source group): the first successful rollout and the
first failed one, so the report shows what each method's policy does right and wrong on the same meshes.
A recording that moved with its storage root is found under its group folder
(``<group>/<mesh>/rollouts/<file>``); one that is gone is skipped.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from affordgen_ops.report.results import GroupResult
from affordgen_ops.report.tables import method_rows
from affordgen_ops.storage import atomic_path


def _locate(result: GroupResult, mesh: str, recorded: str) -> Path | None:
    path = Path(recorded)
    if path.is_file():
        return path
    moved = Path(result.path) / mesh / "rollouts" / path.name
    return moved if moved.is_file() else None


def pick_rollouts(task_results: dict[str, dict[str, GroupResult]], per_recipe: int = 2) -> list[tuple[str, Path]]:
    """(name in the report, recorded file): per recipe a success and a failure, ``per_recipe`` at most."""
    chosen: list[tuple[str, Path]] = []
    for _, recipe in method_rows(list(task_results)):
        groups = task_results[recipe]
        result = groups.get("unseen") or groups.get("source")
        if result is None:
            continue
        picked: list[dict] = []
        for wanted in (True, False):
            first = next((r for r in result.recordings if r["success"] is wanted), None)
            if first is not None:
                picked.append(first)
        for record in picked[:per_recipe]:
            path = _locate(result, record["mesh"], record["mcap"])
            if path is not None:
                outcome = "success" if record["success"] else "failure"
                chosen.append((f"{recipe}__{result.group}__{record['mesh']}__{outcome}__{path.name}", path))
    return chosen


def copy_rollouts(picked: list[tuple[str, Path]], out_dir: Path) -> list[Path]:
    """Copy each picked recording into ``out_dir`` under its report name (atomically)."""
    written = []
    for name, source in picked:
        target = Path(out_dir) / name
        with atomic_path(target) as tmp:
            shutil.copyfile(source, tmp)
        written.append(target)
    return written
