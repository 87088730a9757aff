"""The mesh library on disk: which files belong to a category, their partition keys and content hashes.

Layout: ``<library>/<category>/<any sub-folders>/<file>.<ext>`` with an optional sidecar beside each
file. Keys come from ``conventions.mesh_partition_key``; this module maps them back to files, and
keeps an incremental scan state (size, mtime, hash) so that a library of tens of thousands of files is
hashed in chunks and a file is hashed again only when its size or modification time changed.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from affordgen_ops.conventions import CATEGORIES, MESH_EXTENSIONS, SIDECAR_SUFFIX, mesh_partition_key
from affordgen_ops.errors import AffordGenError
from affordgen_ops.meshes.io import content_hash


@dataclass(frozen=True)
class MeshEntry:
    """One mesh file of the library."""

    category: str
    relative_path: str  #: POSIX path relative to the category folder
    path: Path
    key: str

    @property
    def sidecar(self) -> Path:
        return self.path.with_suffix(SIDECAR_SUFFIX)


def category_dir(library: Path, category: str) -> Path:
    if category not in CATEGORIES:
        raise AffordGenError(f"unknown category {category!r} (expected one of {', '.join(CATEGORIES)})")
    return Path(library) / category


def iter_mesh_files(library: Path, category: str) -> Iterator[MeshEntry]:
    """Every mesh file of a category, in sorted order (hidden files and temporary names skipped)."""
    root = category_dir(library, category)
    if not root.is_dir():
        return
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if name.startswith(".") or Path(name).suffix.lower().lstrip(".") not in MESH_EXTENSIONS:
                continue
            path = Path(dirpath) / name
            relative = path.relative_to(root).as_posix()
            yield MeshEntry(category, relative, path, mesh_partition_key(relative))


def list_meshes(library: Path, category: str) -> list[MeshEntry]:
    return list(iter_mesh_files(library, category))


def resolve_key(library: Path, category: str, key: str) -> MeshEntry:
    """The file behind a partition key; a clean key is found without scanning the folder."""
    root = category_dir(library, category)
    stem, _, rest = key.partition("-")
    if "-" not in rest:  # keys of the form "stem" or "stem-ext" name their file directly
        candidate = root / f"{stem}.{rest or 'obj'}"
        if candidate.is_file() and mesh_partition_key(f"{stem}.{rest or 'obj'}") == key:
            return MeshEntry(category, candidate.name, candidate, key)
    for entry in iter_mesh_files(library, category):
        if entry.key == key:
            return entry
    raise AffordGenError(f"no mesh file in {root} has partition key {key!r} (was it removed?)")


def entry_hash(entry: MeshEntry) -> str:
    """Content hash of a mesh and its sidecar: the same bytes never recompute, new bytes do."""
    return content_hash(entry.path, entry.sidecar)


@dataclass
class ScanState:
    """What an incremental scan remembers between calls: a position and per-key fingerprints.

    A fingerprint is ``"size:mtime_ns:hash"``; it is small enough to keep tens of thousands in a
    Dagster sensor cursor.
    """

    position: int = 0
    fingerprints: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"position": self.position, "fingerprints": self.fingerprints}

    @classmethod
    def from_json(cls, data: dict | None) -> ScanState:
        data = data or {}
        return cls(int(data.get("position", 0)), dict(data.get("fingerprints", {})))


@dataclass(frozen=True)
class ScanResult:
    new: list[tuple[MeshEntry, str]]  #: (entry, content hash) of files never seen before
    changed: list[tuple[MeshEntry, str]]  #: files whose content hash changed
    removed: list[str]  #: keys whose files are gone
    scanned: int  #: files looked at in this chunk
    total: int  #: files in the category
    state: ScanState


def scan_chunk(library: Path, category: str, state: ScanState, chunk_size: int = 500) -> ScanResult:
    """Look at up to ``chunk_size`` files from ``state.position`` on (wrapping), return what is new."""
    entries = list_meshes(library, category)
    total = len(entries)
    fingerprints = dict(state.fingerprints)
    present = {e.key for e in entries}
    removed = sorted(k for k in fingerprints if k not in present)
    for key in removed:
        del fingerprints[key]
    start = state.position % total if total else 0
    window = (entries[start:] + entries[:start])[: max(1, chunk_size)] if total else []
    new: list[tuple[MeshEntry, str]] = []
    changed: list[tuple[MeshEntry, str]] = []
    for entry in window:
        try:
            stat = entry.path.stat()
            sidecar_mtime = entry.sidecar.stat().st_mtime_ns if entry.sidecar.exists() else 0
        except OSError:
            continue
        stamp = f"{stat.st_size}:{stat.st_mtime_ns}:{sidecar_mtime}"
        previous = fingerprints.get(entry.key)
        if previous is not None and previous.rsplit(":", 1)[0] == stamp:
            continue
        digest = entry_hash(entry)[:16]
        fingerprints[entry.key] = f"{stamp}:{digest}"
        if previous is None:
            new.append((entry, digest))
        elif previous.rsplit(":", 1)[1] != digest:
            changed.append((entry, digest))
    next_position = (start + len(window)) % total if total else 0
    return ScanResult(new, changed, removed, len(window), total, ScanState(next_position, fingerprints))
