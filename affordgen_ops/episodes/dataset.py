"""Episodes to one zarr store in DP3's layout (zarr format 2), streamed episode by episode.

Layout (what DP3's ``ReplayBuffer`` loader reads)::

    data/point_cloud  float32 (N, 1024, 3)  chunks (100, 1024, 3)
    data/state        float32 (N, 9)        the recorded joint positions: 7 arm joints (rad), 2 fingers (m)
    data/action       float32 (N, 8)        the recorded command: 7 joint targets (rad), gripper +1 open / -1 closed
    meta/episode_ends int64   (E,)          cumulative, exclusive

every array Blosc zstd level 3; the root's attributes hold the task, the recipe, the split's mesh keys,
the episode files with their provenance, and the state and action definitions. Exporting reads the
episode MCAPs only (never renders); its cost is linear in the frames. The store is written beside its
target and renamed onto it; a target that exists and is not an AffordGen store is refused.

Which episodes go in is a *method*'s choice (``SELECTORS``): ``affordgen`` takes ``meshes`` seen meshes
(``conventions.mesh_split``) x ``demos_per_mesh`` episodes each, both ordered by a stable hash, never by
listing order. Baselines register their own selector there.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.baselines.selection import BASELINE_SELECTORS
from affordgen_ops.conventions import DatasetRecipe, mesh_split
from affordgen_ops.demos import read_demo
from affordgen_ops.episodes.folder import read_record
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.camera import NUM_POINTS
from affordgen_ops.storage import atomic_directory, sha256_file

STORE_SCHEMA = "affordgen.dp3/1"
CHUNK_FRAMES = 100
STATE_DEFINITION = {
    "dim": 9, "source": "the recorded joint positions (trajectories column qpos)",
    "entries": ["panda_joint1..7 (rad)", "panda_finger_joint1 (m)", "panda_finger_joint2 (m)"],
}
ACTION_DEFINITION = {
    "dim": 8, "source": "the recorded command sent to pd_joint_pos (trajectories column action)",
    "entries": ["joint targets panda_joint1..7 (rad)", "gripper command (+1 open, -1 closed)"],
}


@dataclass(frozen=True)
class EpisodeRef:
    """One episode file of an episodes folder, with its provenance record."""

    folder: Path
    task: str
    mesh: str
    record: dict[str, Any]

    @property
    def path(self) -> Path:
        return self.folder / self.record["file"]


@dataclass
class DatasetSummary:
    store: Path
    episodes: int
    frames: int
    meshes: list[str]


def episode_refs(folders: Iterable[Path | str], task: str | None = None) -> list[EpisodeRef]:
    """Every episode of the given episodes folders (each must be one: ``episodes.json``)."""
    refs = []
    for folder in folders:
        record = read_record(Path(folder))
        if task is not None and record["task"] != task:
            raise AffordGenError(f"{folder}: episodes of {record['task']}, not {task}")
        refs += [EpisodeRef(Path(folder), record["task"], record["mesh"], e) for e in record["episodes"]]
    return refs


def _stable(*parts: object) -> str:
    return hashlib.sha256(":".join(map(str, parts)).encode()).hexdigest()


def select_affordgen(refs: list[EpisodeRef], recipe: DatasetRecipe, seed: int = 0) -> list[EpisodeRef]:
    """``recipe.meshes`` seen meshes x ``recipe.demos_per_mesh`` successful episodes, stable-hash ordered."""
    by_mesh: dict[str, list[EpisodeRef]] = {}
    for ref in refs:
        if ref.record.get("success", True) and mesh_split(ref.mesh) == "seen":
            by_mesh.setdefault(ref.mesh, []).append(ref)
    usable = sorted((m for m, r in by_mesh.items() if len(r) >= recipe.demos_per_mesh),
                    key=lambda m: _stable(seed, m))
    if len(usable) < recipe.meshes:
        raise AffordGenError(
            f"recipe {recipe.key} needs {recipe.meshes} seen meshes with {recipe.demos_per_mesh} successful "
            f"episodes each; {len(usable)} have that ({len(by_mesh)} seen meshes rendered)")
    out = []
    for mesh in usable[: recipe.meshes]:
        ordered = sorted(by_mesh[mesh], key=lambda r: _stable(seed, mesh, r.record["episode"]))
        out += ordered[: recipe.demos_per_mesh]
    return out


#: Which episodes a recipe's method puts in its training set. A baseline adds its own selector here.
SELECTORS: dict[str, Callable[[list[EpisodeRef], DatasetRecipe, int], list[EpisodeRef]]] = {
    "affordgen": select_affordgen,
    **BASELINE_SELECTORS,  # demogen, cpgen: affordgen_ops.baselines.selection
}


def select_for_recipe(refs: list[EpisodeRef], recipe: DatasetRecipe, seed: int = 0) -> list[EpisodeRef]:
    if recipe.method not in SELECTORS:
        raise AffordGenError(f"dataset method {recipe.method!r} is not implemented (have: {', '.join(SELECTORS)})")
    return SELECTORS[recipe.method](refs, recipe, seed)


def is_our_store(path: Path) -> bool:
    try:
        return json.loads((Path(path) / ".zattrs").read_text()).get("schema") == STORE_SCHEMA
    except (OSError, ValueError, AttributeError):
        return False


def check_target(store: Path) -> None:
    store = Path(store)
    if store.exists() and not is_our_store(store):
        raise AffordGenError(f"{store}: exists and is not an AffordGen DP3 store; remove it or choose another path")


def export_dataset(refs: list[EpisodeRef], store: Path | str, task: str, attributes: dict[str, Any] | None = None,
                   progress: Callable[[int, int], None] | None = None) -> DatasetSummary:
    """Write ``refs``' episodes, in order, into the zarr store ``store`` (see the module docstring)."""
    import numcodecs
    import zarr

    store = Path(store)
    check_target(store)
    if not refs:
        raise AffordGenError(f"{store.name}: no episodes to export")
    compressor = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)
    ends: list[int] = []
    files = []
    with atomic_directory(store) as tmp:
        root = zarr.open_group(zarr.DirectoryStore(str(tmp)), mode="w")
        data, meta = root.create_group("data"), root.create_group("meta")
        cloud = data.zeros("point_cloud", shape=(0, NUM_POINTS, 3), chunks=(CHUNK_FRAMES, NUM_POINTS, 3),
                           dtype="float32", compressor=compressor)
        state = data.zeros("state", shape=(0, 9), chunks=(CHUNK_FRAMES * 10, 9), dtype="float32",
                           compressor=compressor)
        action = data.zeros("action", shape=(0, 8), chunks=(CHUNK_FRAMES * 10, 8), dtype="float32",
                            compressor=compressor)
        total = 0
        for i, ref in enumerate(refs):
            if ref.task != task:
                raise AffordGenError(f"{ref.folder}: episodes of {ref.task}, not {task}")
            path = ref.path
            if not path.is_file():
                raise AffordGenError(f"{path.name}: listed in {ref.folder / 'episodes.json'} but missing")
            if ref.record.get("sha256") and sha256_file(path) != ref.record["sha256"]:
                raise AffordGenError(f"{path.name}: changed since it was rendered (its sha256 differs from the record)")
            demo = read_demo(path)
            if demo.points.shape[1:] != (NUM_POINTS, 3) or len(demo.points) != demo.num_steps:
                raise AffordGenError(f"{path.name}: clouds of shape {demo.points.shape}, expected (T, {NUM_POINTS}, 3)")
            cloud.append(demo.points.astype(np.float32))
            state.append(demo.qpos.astype(np.float32))
            action.append(demo.action.astype(np.float32))
            total += demo.num_steps
            ends.append(total)
            files.append({"folder": str(ref.folder), "mesh": ref.mesh, **ref.record})
            if progress is not None:
                progress(i + 1, len(refs))
        meta.array("episode_ends", np.asarray(ends, dtype=np.int64), chunks=(max(len(ends), 1),),
                   compressor=compressor)
        meshes = sorted({r.mesh for r in refs})
        root.attrs.update({
            "schema": STORE_SCHEMA, "task": task, "num_points": NUM_POINTS, "state": STATE_DEFINITION,
            "action": ACTION_DEFINITION, "split": {"seen": meshes}, "episodes": files, **(attributes or {}),
        })
    return DatasetSummary(store, len(refs), total, meshes)
