"""The resources assets read: where the mesh library and the large outputs live.

The folders come from the deployment (``pipelines.resources.default_resources`` reads
``AFFORDGEN_MESH_LIBRARY`` and ``AFFORDGEN_STORAGE_ROOT``); the defaults are the project's own
folders, so a notebook or a test can build them without a deployment.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import dagster as dg

from affordgen_ops.conventions import BUNDLED_MESH_LIBRARY, stage_dir
from affordgen_ops.errors import AffordGenError
from affordgen_ops.meshes.catalog import MeshEntry, resolve_key
from affordgen_ops.storage import (
    atomic_directory,
    fetch_directory,
    join_location,
    local_root,
    publish_directory,
    published_children,
    remove_published,
)

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def default_cache() -> Path:
    """Where a URL storage root keeps its local copies (fetched inputs, staged outputs): ``storage`` in the
    project's cache folder (``$AFFORDGEN_CACHE`` or ``<repo>/.cache/affordgen``, as the features' and hulls')."""
    root = os.environ.get("AFFORDGEN_CACHE")
    return (Path(root) if root else PROJECT_ROOT / ".cache" / "affordgen") / "storage"


class MeshLibrary(dg.ConfigurableResource):
    """The folder of mesh files, one sub-folder per category."""

    root: str = str(PROJECT_ROOT / BUNDLED_MESH_LIBRARY)

    @property
    def path(self) -> Path:
        return Path(self.root)

    def resolve(self, category: str, partition_key: str) -> MeshEntry:
        return resolve_key(self.path, category, partition_key)


class StorageRoot(dg.ConfigurableResource):
    """Root of every large output (meshes, parquet, MCAP, checkpoints), laid out by stage.

    ``root`` is a folder (as always) or an fsspec URL (``s3://``, ``gs://``, ``memory://``, ``file://``). A
    folder or ``file://`` is written in place by renames. Any other URL is shared storage: a stage still
    computes into a local folder under ``cache`` and ``output_dir`` / ``output_target`` publish it when it is
    finished; ``input_dir`` fetches a published folder into ``cache`` (docs/scale.md, "Shared storage").
    """

    root: str = str(PROJECT_ROOT / "storage")
    #: local copies for a URL root (empty: ``default_cache()``); a local root never uses it
    cache: str = ""

    @property
    def shared(self) -> bool:
        """True when the root is a URL that is not a local folder (so outputs are published, inputs fetched)."""
        return local_root(self.root) is None

    @property
    def cache_path(self) -> Path:
        return Path(self.cache) if self.cache else default_cache()

    def location(self, stage: str, scope: str, partition_key: str | None = None, *names: str) -> str:
        """Where a stage's folder (or a file in it) lives, as a path or URL: for metadata and messages."""
        parts = [stage, scope, *([partition_key] if partition_key is not None else []), *names]
        local = local_root(self.root)
        return str(Path(local, *parts)) if local is not None else join_location(self.root, *parts)

    def stage_dir(self, stage: str, scope: str, partition_key: str | None = None) -> Path:
        """The local folder of a stage on a local root; a shared root has none (``input_dir``, ``output_dir``)."""
        local = local_root(self.root)
        if local is None:
            raise AffordGenError(
                f"{self.location(stage, scope, partition_key)}: this stage reads and writes a local storage root "
                f"only (its shared-storage wiring is not done yet, docs/scale.md); use a folder or a file:// root")
        return stage_dir(local, stage, scope, partition_key)

    def input_dir(self, stage: str, scope: str, partition_key: str | None = None,
                  required: bool = True) -> Path | None:
        """A local folder holding a stage's published output, to read.

        A local root gives its own folder, as ``stage_dir`` (when ``required``, whether or not it exists, so
        the reader's own message names what is missing; otherwise ``None`` when it does not exist). A shared
        root fetches the complete published folder into the cache; one that is not published raises
        ``AffordGenError`` naming the URL when ``required``, else gives ``None``.
        """
        local = local_root(self.root)
        if local is not None:
            path = stage_dir(local, stage, scope, partition_key)
            return path if required or path.exists() else None
        url = self.location(stage, scope, partition_key)
        fetched = fetch_directory(url, self.cache_path / "fetched")
        if fetched is None and required:
            raise AffordGenError(f"{url}: not published (no completion marker); materialise {stage} for "
                                 f"{partition_key or scope} first")
        return fetched

    def input_dirs(self, stage: str, scope: str) -> list[Path]:
        """Local folders of every partition of a stage's scope there is, in name order (what a reader of a
        whole stage, such as the dataset over every mesh's episodes, iterates).

        A local root: the scope's sub-folders, read in place (hidden temporary ones left out). A shared root:
        every child of the scope's URL that is published, fetched into the cache; one without its completion
        marker (being published, or interrupted) is left out, as a missing folder is locally.
        """
        local = local_root(self.root)
        if local is not None:
            folder = stage_dir(local, stage, scope)
            return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")) \
                if folder.is_dir() else []
        found = (self.fetch(join_location(self.location(stage, scope), name))
                 for name in published_children(self.location(stage, scope)))
        return [p for p in found if p is not None]  # (one withdrawn between the listing and the fetch)

    def fetch(self, location: str) -> Path | None:
        """A local copy of the folder published at ``location`` (a path or URL under this root, for folders
        below a partition such as a policy's checkpoints); ``None`` when there is none."""
        return fetch_directory(location, self.cache_path / "fetched")

    def publish(self, folder: Path, location: str) -> None:
        """Publish the finished local ``folder`` at ``location`` (a URL under this root), leaving ``folder``
        where it is; a local root renames a copy into place (``publish_directory``)."""
        publish_directory(folder, location)

    def remove(self, location: str) -> None:
        """Remove the folder at ``location``: a shared root withdraws each completion marker first, so no
        reader accepts a half-removed folder."""
        local = local_root(location)
        if local is not None:
            shutil.rmtree(local, ignore_errors=True)
            return
        remove_published(location)

    @contextlib.contextmanager
    def scratch(self) -> Iterator[Path]:
        """A private local folder for work a stage does not publish as its output (removed after)."""
        with self._staging() as staging:
            yield staging

    @contextlib.contextmanager
    def output_dir(self, stage: str, scope: str, partition_key: str | None = None) -> Iterator[Path]:
        """An empty local folder to write a stage's output into; it becomes the stage's folder as a whole
        only if the block succeeds (a local root: ``atomic_directory``; a shared root: published)."""
        local = local_root(self.root)
        if local is not None:
            with atomic_directory(stage_dir(local, stage, scope, partition_key)) as tmp:
                yield tmp
            return
        with self._staging() as staging:
            folder = staging / (partition_key or scope)
            folder.mkdir()
            yield folder
            publish_directory(folder, self.location(stage, scope, partition_key), cache=self.cache_path / "fetched")

    @contextlib.contextmanager
    def output_target(self, stage: str, scope: str, partition_key: str | None = None) -> Iterator[Path]:
        """The folder path to hand a library function that writes its folder atomically itself: the stage's
        own folder on a local root; on a shared root a local one, published if the block succeeds."""
        local = local_root(self.root)
        if local is not None:
            yield stage_dir(local, stage, scope, partition_key)
            return
        with self._staging() as staging:
            folder = staging / (partition_key or scope)
            yield folder
            if not folder.is_dir():
                raise AffordGenError(f"{self.location(stage, scope, partition_key)}: nothing written to publish")
            publish_directory(folder, self.location(stage, scope, partition_key), cache=self.cache_path / "fetched")

    @contextlib.contextmanager
    def _staging(self) -> Iterator[Path]:
        """A private local folder under the cache (same filesystem as the fetched copies), removed after."""
        parent = self.cache_path / "staging"
        parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix="publish-", dir=parent))
        try:
            yield staging
        finally:
            shutil.rmtree(staging, ignore_errors=True)
