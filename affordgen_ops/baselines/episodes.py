"""A baseline's point-cloud episodes: every mesh's parquet through the AffordGen renderer, unchanged.

``episodes.render.render_episodes`` renders each successful trajectory of a parquet (the robot and the
mesh from the recorded states, the goal's points from the source demonstration, 1024 points a step) into
an episodes folder; here each mesh of a baseline run gets one (``<out_dir>/<mesh name>/``), read back by
the dataset stage exactly as AffordGen's per-mesh folders are. A mesh without a successful trajectory has
nothing to render and gets no folder.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from affordgen_ops.baselines.generate import read_baseline_record
from affordgen_ops.errors import AffordGenError


def render_baseline_episodes(task: str, trajectories_dir: Path, source_demos_dir: Path, out_dir: Path,
                             config=None, progress: Callable[[int, dict[str, Any]], None] | None = None,
                             meshes_dir: Path | None = None) -> list:
    """Render every mesh of the baseline run in ``trajectories_dir`` into ``out_dir/<mesh>``; the summaries.

    The meshes are the files the parquets name, or ``meshes_dir/<mesh>/mesh.obj`` when it is given (the run's
    meshes folder fetched from a shared storage root: the recorded paths are the generating machine's).
    """
    from affordgen_ops.canonical_store import MESH_FILE
    from affordgen_ops.episodes.render import RenderConfig, render_episodes

    record = read_baseline_record(Path(trajectories_dir))
    if record["plan"]["task"] != task:
        raise AffordGenError(f"{trajectories_dir}: baseline trajectories of {record['plan']['task']}, not {task}")
    summaries = []
    for mesh in record["meshes"]:
        if mesh.get("error") or not mesh.get("successes"):
            continue
        parquet = Path(trajectories_dir) / mesh["parquet"]
        mesh_file = Path(meshes_dir) / mesh["name"] / MESH_FILE if meshes_dir is not None else None
        summaries.append(render_episodes(task, parquet, Path(source_demos_dir), Path(out_dir) / mesh["name"],
                                         config or RenderConfig(), mesh_file=mesh_file,
                                         mesh_content_hash=mesh.get("content_hash"), progress=progress))
    return summaries


def episode_folders(root: Path) -> list[Path]:
    """The episodes folders of one baseline run (``<root>/<mesh>/episodes.json``), in name order."""
    from affordgen_ops.episodes.folder import RECORD_NAME

    root = Path(root)
    return sorted(p for p in root.iterdir() if (p / RECORD_NAME).is_file()) if root.is_dir() else []
