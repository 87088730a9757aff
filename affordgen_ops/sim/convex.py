"""Convex decomposition of a canonical mesh (CoACD), computed once and cached beside the mesh file.

PhysX simulates a dynamic body only as a union of convex hulls. One hull per mesh would fill a mug's
handle hole and a bag's handle loop, so nothing could hang; CoACD splits the mesh into approximately
convex parts that keep such holes open (about 11 mm free radius for a 25 mm hole, measured in
probes). It takes seconds to minutes per mesh, so the hulls are written next to the mesh as
``<mesh file>.coacd.ply`` -- the name and header SAPIEN's own builder uses -- with the mesh's hash and
the parameters in the header: a changed mesh or changed parameters recompute, nothing else does.

The bundled library's decompositions ship in ``data/collision/<category>/<key>.coacd.ply``
(``scripts/make_sample_data.py`` regenerates them): a canonical mesh whose hash and parameters match
one of them gets a copy of it instead of a CoACD run, so ``make demo`` spends no minutes on CoACD.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path

import numpy as np
import trimesh

from affordgen_ops.errors import MeshInputError
from affordgen_ops.storage import write_bytes_atomic

CACHE_SUFFIX = ".coacd.ply"
_HULL_ID = "hull"  # PLY face property naming the hull a triangle belongs to

log = logging.getLogger(__name__)

#: Decompositions shipped with the bundled library (found by header: mesh hash + parameters).
SHIPPED_DIR = Path(__file__).resolve().parents[2] / "data" / "collision"


@dataclass(frozen=True)
class DecompositionConfig:
    """CoACD settings. Preprocessing off: 4-10x faster and thinner hulls at the same hole clearance."""

    threshold: float = 0.05  #: concavity threshold; 0.05 kept a mug handle's hole open in probes
    max_convex_hull: int = -1
    preprocess_mode: str = "off"
    resolution: int = 2000
    mcts_iterations: int = 150
    seed: int = 0

    def header(self, mesh_hash: str) -> str:
        params = ", ".join(f"{k}={v}" for k, v in sorted(asdict(self).items()))
        return f"affordgen-coacd mesh_sha256={mesh_hash}, {params}"


DEFAULT_DECOMPOSITION = DecompositionConfig()


def cache_path(mesh_path: Path) -> Path:
    mesh_path = Path(mesh_path)
    return mesh_path.with_name(mesh_path.name + CACHE_SUFFIX)


def _file_hash(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _read_cache(path: Path, header: str) -> list[trimesh.Trimesh] | None:
    """The cached hulls if ``path`` holds a decomposition made with ``header``, else ``None``."""
    if not path.exists():
        return None
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if f"comment {header}\n".encode() not in head:
        return None
    hulls = _split_hulls(path)
    return hulls or None


def _split_hulls(path: Path) -> list[trimesh.Trimesh]:
    """Hulls stored one after another in one PLY: each is its own connected vertex set."""
    mesh = trimesh.load(path, force="mesh", process=False)
    parts = mesh.split(only_watertight=False)
    return [trimesh.Trimesh(p.vertices, p.faces, process=True) for p in parts if len(p.faces) >= 4]


def _header_line(path: Path) -> bytes:
    with open(path, "rb") as fh:
        head = fh.read(4096)
    return next((line for line in head.split(b"\n") if line.startswith(b"comment affordgen-coacd ")), b"")


@cache
def _shipped_index(directory: Path) -> dict[bytes, Path]:
    """Header line -> shipped decomposition file (a few dozen small reads, once per process)."""
    return {_header_line(p): p for p in sorted(directory.glob("*/*" + CACHE_SUFFIX))} if directory.is_dir() else {}


def _shipped_decomposition(header: str) -> Path | None:
    return _shipped_index(SHIPPED_DIR).get(f"comment {header}".encode())


def decompose(mesh: trimesh.Trimesh, config: DecompositionConfig = DEFAULT_DECOMPOSITION) -> list[trimesh.Trimesh]:
    """Run CoACD on ``mesh``; return its convex parts (each a closed convex hull)."""
    import coacd

    coacd.set_log_level("error")
    result = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)),
        threshold=config.threshold,
        max_convex_hull=config.max_convex_hull,
        preprocess_mode=config.preprocess_mode,
        resolution=config.resolution,
        mcts_iterations=config.mcts_iterations,
        seed=config.seed,
    )
    hulls = [trimesh.Trimesh(v, f, process=True).convex_hull for v, f in result]
    return [h for h in hulls if h.volume > 1e-12]


def convex_parts(
    mesh_path: Path, config: DecompositionConfig = DEFAULT_DECOMPOSITION
) -> tuple[Path, list[trimesh.Trimesh]]:
    """The cached decomposition of ``mesh_path`` (computed and written on first use): (cache file, hulls)."""
    mesh_path = Path(mesh_path)
    if not mesh_path.exists():
        raise MeshInputError(mesh_path, "mesh file does not exist")
    header = config.header(_file_hash(mesh_path))
    out = cache_path(mesh_path)
    hulls = _read_cache(out, header)
    if hulls is not None:
        return out, hulls
    shipped = _shipped_decomposition(header)
    if shipped is not None:
        write_bytes_atomic(out, shipped.read_bytes())
        return out, _split_hulls(out)
    write_bytes_atomic(out, decomposition_ply(mesh_path, config))
    return out, _split_hulls(out)


def decomposition_ply(mesh_path: Path, config: DecompositionConfig = DEFAULT_DECOMPOSITION) -> bytes:
    """CoACD on ``mesh_path`` now (no cache): the PLY bytes ``convex_parts`` caches, header included."""
    mesh_path = Path(mesh_path)
    header = config.header(_file_hash(mesh_path))
    mesh = trimesh.load(mesh_path, force="mesh", process=True)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshInputError(mesh_path, "no triangles to decompose")
    log.info("CoACD on %s (%d faces)", mesh_path.name, len(mesh.faces))
    hulls = decompose(mesh, config)
    if not hulls:
        raise MeshInputError(mesh_path, "convex decomposition produced no hulls")
    return _hulls_ply(hulls, header)


def _hulls_ply(hulls: list[trimesh.Trimesh], header: str) -> bytes:
    """One binary PLY of all hulls (vertices never shared between hulls), header comment first."""
    combined = trimesh.util.concatenate(hulls)
    data = combined.export(file_type="ply", encoding="binary")
    first, second, rest = data.split(b"\n", 2)
    return b"\n".join([first, second, f"comment {header}".encode(), rest])
