"""Regenerate the bundled sample library ``data/meshes/<category>/`` and its contact sheet.

Five meshes per manipulated category (one of them the category's designated source mesh,
``conventions.default_source_key``) and two per goal category; shoes come as left/right pairs of one
shape (shoe_000 left, shoe_001 right, ...). Every file is in a random raw pose with a ground-truth
sidecar. Deterministic: running it again rewrites byte-identical files.

It also writes the manipulated meshes' CoACD collision hulls, ``data/collision/<category>/<key>.coacd.ply``,
made from each mesh's canonical form exactly as the pipeline makes it (``canonical_store``), so
simulating a bundled mesh needs no CoACD run (``affordgen_ops.sim.convex``; minutes per mesh). A file
whose header already names that canonical mesh's hash and the current parameters is kept
(``--force-collision`` recomputes it; CoACD with a fixed seed gives the same bytes).

    .venv/bin/python scripts/make_sample_data.py            # data/meshes, the contact sheet, data/collision
    .venv/bin/python scripts/make_sample_data.py --no-sheet --no-collision
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PolyCollection

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from affordgen_ops.conventions import BUNDLED_MESH_LIBRARY, GOAL_CATEGORIES, MANIPULATED_CATEGORIES  # noqa: E402
from affordgen_ops.meshes.generators import GeneratedMesh  # noqa: E402
from affordgen_ops.meshes.library import generate_library, library_entry  # noqa: E402
from affordgen_ops.storage import atomic_directory, write_bytes_atomic  # noqa: E402

#: The library seed of the bundled sample data.
SAMPLE_SEED = 0
COUNTS = {**dict.fromkeys(MANIPULATED_CATEGORIES, 5), **dict.fromkeys(GOAL_CATEGORIES, 2)}
#: Viewing direction per category for the contact sheet: (elevation, azimuth) in degrees.
VIEWS = {"knife": (70.0, -90.0), "saw": (70.0, -90.0), "shoe_rack": (20.0, -70.0)}
SHEET = ROOT / "docs" / "images" / "mesh_library.png"
COLLISION_DIR = Path("data") / "collision"


def write_samples(root: Path) -> list[tuple[str, list[Path]]]:
    written = []
    for category, count in COUNTS.items():
        target = root / BUNDLED_MESH_LIBRARY / category
        with atomic_directory(target) as tmp:
            generate_library(category, count, SAMPLE_SEED, tmp)
            _readable(tmp)
        written.append((category, sorted(target.glob(f"{category}_*.obj"))))
    return written


def _readable(folder: Path) -> None:
    """Temporary files are created private (0600); bundled data is meant to be read by everyone."""
    folder.chmod(0o755)
    for path in folder.iterdir():
        path.chmod(0o644)


def draw_mesh(ax: plt.Axes, gen: GeneratedMesh, elevation: float, azimuth: float) -> None:
    """An orthographic, back-face-culled, painter-sorted shaded view with keypoints as red dots."""
    el, az = np.radians(elevation), np.radians(azimuth)
    towards_camera = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross([0.0, 0.0, 1.0], towards_camera)
    right /= np.linalg.norm(right)
    up = np.cross(towards_camera, right)
    mesh = gen.mesh
    tris = mesh.triangles
    normals = mesh.face_normals
    facing = normals @ towards_camera > 0
    tris, normals = tris[facing], normals[facing]
    depth = (tris @ towards_camera).mean(axis=1)
    order = np.argsort(depth)
    light = towards_camera + 0.6 * up + 0.4 * right
    light /= np.linalg.norm(light)
    shade = 0.25 + 0.75 * np.clip(normals @ light, 0.0, 1.0)
    colours = np.clip(np.outer(shade[order], [0.62, 0.70, 0.84]), 0.0, 1.0)
    flat = np.stack([tris @ right, tris @ up], axis=-1)[order]
    ax.add_collection(PolyCollection(flat, facecolors=colours, edgecolors=colours, linewidths=0.1))
    for point in gen.keypoints.values():
        ax.plot(point @ right, point @ up, "o", color="#d62728", markersize=3.5, markeredgecolor="white",
                markeredgewidth=0.5)
    corners = np.array(np.meshgrid(*mesh.bounds.T)).T.reshape(-1, 3)
    xy = np.stack([corners @ right, corners @ up], axis=1)
    centre, half = (xy.min(axis=0) + xy.max(axis=0)) / 2, (xy.max(axis=0) - xy.min(axis=0)).max() / 2 * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.axis("off")


def contact_sheet(columns: int = 5) -> bytes:
    rows = list(COUNTS)
    fig, axes = plt.subplots(len(rows), columns, figsize=(1.9 * columns, 1.9 * len(rows)), dpi=90)
    for r, category in enumerate(rows):
        elevation, azimuth = VIEWS.get(category, (22.0, -62.0))
        for c in range(columns):
            ax = axes[r, c]
            ax.axis("off")
            if c >= COUNTS[category]:
                continue
            gen = library_entry(category, SAMPLE_SEED, c)
            draw_mesh(ax, gen, elevation, azimuth)
            side = f" {gen.params['side']}" if category == "shoe" else ""
            ax.set_title(f"{category}_{c:03d}{side}", fontsize=7)
    fig.suptitle("Bundled mesh library (canonical frame; red: ground-truth keypoints)", fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.985))
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    return buffer.getvalue()


def write_collision(root: Path, force: bool = False) -> list[tuple[str, str, str]]:
    """Each bundled manipulated mesh's decomposition, from its canonical mesh as the pipeline writes it."""
    import hashlib
    import tempfile
    import time

    from affordgen_ops.canonical_store import canonicalise_entry
    from affordgen_ops.conventions import source_keys
    from affordgen_ops.meshes.catalog import list_meshes
    from affordgen_ops.sim.convex import CACHE_SUFFIX, DEFAULT_DECOMPOSITION, decomposition_ply

    def demo_first(entry) -> tuple[int, str, str]:
        """The sources and the first meshes `make demo` simulates come first (4 mugs: its policy task's)."""
        others = [e.key for e in entries[entry.category] if e.key not in source_keys(entry.category)]
        early = entry.key in source_keys(entry.category) or entry.key in others[: 4 if entry.category == "mug" else 2]
        return (0 if early else 1, entry.category, entry.key)

    entries = {c: list_meshes(root / BUNDLED_MESH_LIBRARY, c) for c in MANIPULATED_CATEGORIES}
    done = []
    for entry in sorted((e for es in entries.values() for e in es), key=demo_first):
        target = root / COLLISION_DIR / entry.category / f"{entry.key}{CACHE_SUFFIX}"
        with tempfile.TemporaryDirectory() as tmp:
            mesh_path = canonicalise_entry(entry, Path(tmp) / "canonical").mesh_path
            header = DEFAULT_DECOMPOSITION.header(hashlib.sha256(mesh_path.read_bytes()).hexdigest())
            if not force and target.exists() and f"comment {header}\n".encode() in target.read_bytes()[:4096]:
                done.append((entry.category, entry.key, "kept"))
                continue
            start = time.monotonic()
            data = decomposition_ply(mesh_path)
        write_bytes_atomic(target, data)
        target.chmod(0o644)
        done.append((entry.category, entry.key, f"{time.monotonic() - start:.1f} s"))
        print(f"collision {entry.category}/{entry.key}: {done[-1][2]}", flush=True)
    return done


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="repository root to write into")
    parser.add_argument("--no-sheet", action="store_true", help="skip docs/images/mesh_library.png")
    parser.add_argument("--no-collision", action="store_true", help="skip data/collision (CoACD: minutes per mesh)")
    parser.add_argument("--force-collision", action="store_true", help="recompute every data/collision file")
    parser.add_argument("--collision-only", action="store_true", help="only data/collision (meshes as they are)")
    args = parser.parse_args()
    if args.collision_only:
        write_collision(args.root, force=args.force_collision)
        return 0
    written = write_samples(args.root)
    total = 0
    print("| category | files | bytes |")
    print("| --- | --- | --- |")
    for category, paths in written:
        size = sum(p.stat().st_size + p.with_suffix(".json").stat().st_size for p in paths)
        total += size
        print(f"| {category} | {len(paths)} | {size:,} |")
    print(f"| total | {sum(len(p) for _, p in written)} | {total:,} |")
    if not args.no_sheet:
        target = args.root / SHEET.relative_to(ROOT)
        write_bytes_atomic(target, contact_sheet())
        target.chmod(0o644)
        print(f"contact sheet: {target}")
    if not args.no_collision:
        write_collision(args.root, force=args.force_collision)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
