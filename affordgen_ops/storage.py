"""Atomic file writes: a reader never sees a half-written output, a crash leaves nothing behind.

Every stage writes through these helpers (temporary name in the same folder, then ``os.replace``). A storage
root that is an fsspec URL is served by the publish/fetch layer at the end (docs/scale.md, "Shared storage").
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from affordgen_ops.errors import AffordGenError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` only if the block succeeds."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes_atomic(target: Path, data: bytes) -> Path:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def write_json_atomic(target: Path, obj: Any) -> Path:
    return write_bytes_atomic(target, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


@contextlib.contextmanager
def atomic_directory(target: Path) -> Iterator[Path]:
    """Yield a fresh temporary folder; it replaces ``target`` as a whole only if the block succeeds."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if target.exists():
            old = target.with_name(f".{target.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --------------------------------------------------------------------------------------------
# Shared storage: a root that is an fsspec URL (s3://, gs://, memory://, file://)
# --------------------------------------------------------------------------------------------
#
# Simulators, renderers and zarr need local files, so every stage keeps computing into a local folder;
# this layer publishes the finished folder to the root and fetches inputs from it into a local cache.
# A plain path and ``file://`` keep the rename above (atomic on one POSIX filesystem). Object stores have
# no rename: there the files go up first and a completion marker, holding the manifest (name, size and
# SHA-256 of every file), goes up last; a reader accepts a folder only through its marker and only if
# every file it downloaded matches the manifest and the marker is still the same afterwards.

#: Written last into a published folder; a folder without it is not there for a reader.
COMPLETE_MARKER = "_AFFORDGEN_COMPLETE.json"
_MANIFEST_FORMAT = 1


_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def is_url(root: str | Path) -> bool:
    """True for an fsspec URL (``scheme://...``); a plain path (``storage/``, ``C:\\x``) is none."""
    return isinstance(root, str) and bool(_URL.match(root))


def local_root(root: str | Path) -> Path | None:
    """The local folder a root names: a plain path or a ``file://`` URL; ``None`` for any other URL."""
    if not is_url(root):
        return Path(root)
    protocol = str(root).split("://", 1)[0]
    if protocol in ("file", "local"):
        from upath import UPath

        return Path(UPath(str(root)).path)
    return None


def join_location(root: str | Path, *parts: str) -> str:
    """``root/part/...`` as a string: a path for a plain root, a URL otherwise."""
    if not is_url(root):
        return str(Path(root, *parts))
    from upath import UPath

    return str(UPath(str(root)).joinpath(*parts))


def _remote(url: str):
    """The fsspec filesystem of ``url`` and the path inside it (universal_pathlib resolves both)."""
    from upath import UPath

    path = UPath(url)
    return path.fs, path.path


def sha256_file(path: Path | str) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks (the one file hash every stage uses)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def manifest_of(folder: Path) -> dict[str, Any]:
    """Every file under ``folder`` (relative POSIX names) with its size and SHA-256, and a fresh publish id."""
    files = {}
    for path in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        rel = path.relative_to(folder).as_posix()
        if rel == COMPLETE_MARKER:
            continue
        files[rel] = {"size": path.stat().st_size, "sha256": sha256_file(path)}
    return {"format": _MANIFEST_FORMAT, "publish_id": uuid.uuid4().hex, "files": files}


def read_marker(url: str) -> dict[str, Any] | None:
    """The manifest of the folder published at ``url``, or ``None`` when none is complete there."""
    fs, path = _remote(url)
    marker = f"{path.rstrip('/')}/{COMPLETE_MARKER}"
    try:
        data = fs.cat_file(marker)
    except FileNotFoundError:
        return None
    try:
        manifest = json.loads(data)
        if manifest.get("format") != _MANIFEST_FORMAT or not isinstance(manifest.get("files"), dict):
            raise ValueError("unknown format")
    except ValueError as exc:
        raise AffordGenError(f"{url}/{COMPLETE_MARKER}: not a completion marker this code reads ({exc})") from None
    return manifest


def published_children(url: str) -> list[str]:
    """The names of the published folders directly under ``url`` (those with a completion marker), in name
    order; none when nothing is there."""
    fs, path = _remote(url)
    try:
        entries = fs.ls(path, detail=True)
    except FileNotFoundError:
        return []
    names = sorted({e["name"].rstrip("/").rsplit("/", 1)[-1] for e in entries if e.get("type") == "directory"})
    return [n for n in names if read_marker(join_location(url, n)) is not None]


def remove_published(url: str) -> None:
    """Remove the folder at ``url``, every completion marker in it first, so that no reader accepts a
    half-removed folder."""
    fs, path = _remote(url)
    base = path.rstrip("/")
    if not fs.exists(base):
        return
    for marker in sorted((m for m in fs.find(base) if m.endswith("/" + COMPLETE_MARKER)), key=len):
        fs.rm_file(marker)  # every folder inside stops being published before any of its files goes
    fs.rm(base, recursive=True)


def _replace_directory(source: Path, target: Path) -> None:
    """Copy the finished folder ``source`` onto ``target`` through ``atomic_directory`` (one rename at the end)."""
    with atomic_directory(target) as tmp:
        shutil.copytree(source, tmp, dirs_exist_ok=True)


def publish_directory(folder: Path, url: str, cache: Path | None = None,
                      progress: Callable[[str], None] | None = None) -> dict[str, Any] | None:
    """Make the finished local ``folder`` the folder at ``url``, as a whole or (for a reader) not at all.

    A plain path or ``file://``: one rename, as ``atomic_directory``. Any other URL: the previous marker is
    withdrawn first (a reader then sees nothing, never a mix), files the new folder lacks are removed, every
    file is uploaded, and the marker with the manifest goes up last. Returns that manifest (``None`` locally).
    An interrupted publish leaves no marker, so nothing a reader accepts. With ``cache`` (on the same
    filesystem as ``folder``) the published folder is moved there as the fetched copy of this publish, so
    the next stage on this machine reads it without downloading it again. ``progress`` is called with each
    file's name once it is uploaded (large folders take a while; an exception from it stops the publish).
    """
    folder = Path(folder)
    local = local_root(url)
    if local is not None:
        _replace_directory(folder, local)
        return None
    manifest = manifest_of(folder)
    fs, path = _remote(url)
    base = path.rstrip("/")
    marker = f"{base}/{COMPLETE_MARKER}"
    if fs.exists(marker):
        fs.rm_file(marker)
    if fs.exists(base):
        for stale in fs.find(base):
            rel = stale[len(base):].lstrip("/")
            if rel not in manifest["files"]:
                fs.rm_file(stale)
    for rel in manifest["files"]:
        fs.makedirs(f"{base}/{rel}".rsplit("/", 1)[0], exist_ok=True)
        fs.put_file(str(folder / rel), f"{base}/{rel}")
        if progress is not None:
            progress(rel)
    fs.pipe_file(marker, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())
    if cache is not None:
        target = _cache_folder(Path(cache), url, manifest["publish_id"])
        _drop_earlier_publishes(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        (folder / COMPLETE_MARKER).write_text(json.dumps(manifest, sort_keys=True) + "\n")
        os.replace(folder, target)
    return manifest


def _cache_folder(cache: Path, url: str, publish_id: str) -> Path:
    """``<cache>/<hash of the URL>-<publish id>/<last name of the URL>``: a new publish is a new folder."""
    digest = hashlib.sha256(url.rstrip("/").encode("utf-8")).hexdigest()[:16]
    return Path(cache) / f"{digest}-{publish_id[:16]}" / (url.rstrip("/").rsplit("/", 1)[-1] or "root")


def _drop_earlier_publishes(target: Path) -> None:
    """Remove the cached copies of earlier publishes of the URL ``target`` caches."""
    for old in target.parent.parent.glob(target.parent.name.split("-")[0] + "-*"):
        if old != target.parent:
            shutil.rmtree(old, ignore_errors=True)


def fetch_directory(url: str, cache: Path) -> Path | None:
    """A local copy of the folder published at ``url`` (``None`` when none is complete there).

    A plain path or ``file://`` is its own copy. Otherwise the folder is downloaded once per publish into
    ``cache`` (keyed by the URL and the marker's publish id), each file checked against the manifest, and
    the marker read again at the end: a folder published again meanwhile raises ``AffordGenError`` rather
    than giving a mix of the two.
    """
    local = local_root(url)
    if local is not None:
        return local if local.exists() else None
    manifest = read_marker(url)
    if manifest is None:
        return None
    target = _cache_folder(Path(cache), url, manifest["publish_id"])
    if (target / COMPLETE_MARKER).is_file():
        return target
    fs, path = _remote(url)
    base = path.rstrip("/")
    _drop_earlier_publishes(target)
    with atomic_directory(target) as tmp:
        for rel, info in manifest["files"].items():
            local_file = tmp / rel
            local_file.parent.mkdir(parents=True, exist_ok=True)
            try:
                fs.get_file(f"{base}/{rel}", str(local_file))
            except FileNotFoundError:
                raise AffordGenError(f"{url}/{rel}: listed in the completion marker but gone (published "
                                     f"again while being read?); run again") from None
            if local_file.stat().st_size != info["size"] or sha256_file(local_file) != info["sha256"]:
                raise AffordGenError(f"{url}/{rel}: does not match its completion marker (published again "
                                     f"while being read?); run again")
        again = read_marker(url)
        if again is None or again["publish_id"] != manifest["publish_id"]:
            raise AffordGenError(f"{url}: published again while being read; run again")
        (tmp / COMPLETE_MARKER).write_text(json.dumps(manifest, sort_keys=True) + "\n")
    return target


def write_location_bytes(location: str | Path, data: bytes) -> str:
    """Write one file at a path or URL whole: locally by rename, on an object store by one upload.

    A single object upload (S3, GCS, Azure) appears whole or not at all; fsspec's other backends make no
    such promise (docs/scale.md, "Shared storage").
    """
    local = local_root(location)
    if local is not None:
        return str(write_bytes_atomic(local, data))
    fs, path = _remote(str(location))
    fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
    fs.pipe_file(path, data)
    return str(location)


def read_location_bytes(location: str | Path) -> bytes:
    """The bytes of one file at a path or URL (``AffordGenError`` naming it when it is not there)."""
    local = local_root(location)
    try:
        if local is not None:
            return local.read_bytes()
        fs, path = _remote(str(location))
        return fs.cat_file(path)
    except FileNotFoundError:
        raise AffordGenError(f"{location}: no such file") from None
