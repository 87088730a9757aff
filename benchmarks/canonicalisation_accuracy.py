"""Accuracy of canonicalisation on generated meshes in random raw poses, and a look at the real meshes.

For each category, ``--count`` generated meshes (``affordgen_ops.meshes.library``) are written to
files in a random raw pose (uniform SO(3) rotation, offset, and a unit for style ``units`` or a fit
into [-1, 1]^3 for style ``unit_box``), loaded back and canonicalised. The estimate is compared with
the sidecar's ground-truth ``raw_to_canonical``: the rotation error modulo the category's symmetries
about z (``conventions.SYMMETRIES_ABOUT_Z``), the scale error, and the keypoints' distance from where
the true transform puts them. The real meshes are canonicalised too, with a picture of each saved
for a person to look at.

    .venv/bin/python benchmarks/canonicalisation_accuracy.py --count 50 --seed 0

Prints markdown tables. Targets: rotation error median <= 5 deg and 90th percentile <= 15 deg, scale
error median <= 5 % (style ``units``; for ``unit_box`` the unit is unknowable and the error is bounded
by the category's size spread).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from affordgen_ops.canonicalisation import canonicalize, rotation_error_deg  # noqa: E402
from affordgen_ops.meshes.generators import GeneratedMesh, GeneratorError  # noqa: E402
from affordgen_ops.meshes.io import load_mesh  # noqa: E402
from affordgen_ops.meshes.library import RAW_STYLES, library_entry, write_generated  # noqa: E402
from affordgen_ops.previews import render_views_png  # noqa: E402
from affordgen_ops.sidecar import read_sidecar_for, transform_points  # noqa: E402
from affordgen_ops.storage import write_bytes_atomic  # noqa: E402

CATEGORIES = ("teapot", "mug", "knife", "saw", "handbag", "shoe")
REAL_MESHES = {
    "teapot_utah": "teapot",
    "mug_a": "mug",
    "mug_b": "mug",
    "mug_c": "mug",
    "knife_a": "knife",
    "knife_b": "knife",
}
TARGET_MEDIAN_DEG, TARGET_P90_DEG, TARGET_SCALE = 5.0, 15.0, 0.05


@dataclass
class Trial:
    rotation_deg: float
    scale_error: float
    unit_right: bool
    keypoint_mm: float
    seconds: float


def run_trial(gen: GeneratedMesh, seed: int, index: int, style: str, folder: Path) -> Trial:
    category = gen.category
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, RAW_STYLES.index(style), 0xBE7C]))
    path = write_generated(gen, folder / f"{category}_{index:03d}.obj", rng, style)
    sidecar = read_sidecar_for(path)
    truth = sidecar.raw_to_canonical
    true_scale = float(abs(np.linalg.det(truth[:3, :3])) ** (1 / 3))
    mesh = load_mesh(path)
    start = time.perf_counter()
    result = canonicalize(mesh, category)
    seconds = time.perf_counter() - start
    names = list(sidecar.keypoints)
    raw_points = np.array([sidecar.keypoints[k] for k in names])
    error = np.linalg.norm(transform_points(result.raw_to_canonical, raw_points) - transform_points(truth, raw_points),
                           axis=1)
    return Trial(
        rotation_deg=rotation_error_deg(result.rotation, truth[:3, :3] / true_scale, category),
        scale_error=abs(result.scale / true_scale - 1.0),
        unit_right=abs(result.scale / true_scale - 1.0) < 1e-3,
        keypoint_mm=float(np.median(error)) * 1000.0,
        seconds=seconds,
    )


def accuracy_table(count: int, seed: int, styles: list[str], categories: list[str]) -> str:
    rows = [
        "| category | style | meshes | rotation median (deg) | rotation p90 (deg) | rotation max (deg) "
        "| scale error median | scale error p90 | unit right | keypoint error median (mm) | time per mesh (s) "
        "| targets |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    with tempfile.TemporaryDirectory(prefix="canon_bench_") as tmp:
        for category in categories:
            trials: dict[str, list[Trial]] = {style: [] for style in styles}
            skipped = 0
            for index in range(count):
                try:
                    gen = library_entry(category, seed, index)
                except (GeneratorError, NotImplementedError, TypeError, AttributeError):
                    skipped += 1
                    continue
                for style in styles:
                    trials[style].append(run_trial(gen, seed, index, style, Path(tmp)))
            for style in styles:
                rows.append(_row(category, style, trials[style], skipped))
                print(rows[-1], file=sys.stderr, flush=True)
    return "\n".join(rows)


def _row(category: str, style: str, trials: list[Trial], skipped: int) -> str:
    if not trials:
        return f"| {category} | {style} | 0 | - | - | - | - | - | - | - | - | no generator yet |"
    rot = np.array([t.rotation_deg for t in trials])
    scale = np.array([t.scale_error for t in trials])
    median, p90 = float(np.median(rot)), float(np.percentile(rot, 90))
    scale_ok = style != "units" or float(np.median(scale)) <= TARGET_SCALE
    note = "met" if median <= TARGET_MEDIAN_DEG and p90 <= TARGET_P90_DEG and scale_ok else "MISSED"
    if style != "units":
        note += " (scale: nominal size)"
    if skipped:
        note += f"; {skipped} seeds failed to generate"
    unit = f"{np.mean([t.unit_right for t in trials]) * 100:.0f} %" if style == "units" else "n/a"
    return (
        f"| {category} | {style} | {len(trials)} | {median:.2f} | {p90:.2f} | {rot.max():.1f} "
        f"| {np.median(scale) * 100:.1f} % | {np.percentile(scale, 90) * 100:.1f} % | {unit} "
        f"| {np.median([t.keypoint_mm for t in trials]):.1f} | {np.mean([t.seconds for t in trials]):.2f} | {note} |"
    )


def real_table(real_dir: Path, images: Path | None) -> str:
    rows = [
        "| mesh | category | unit | scale (m/unit) | size (cm) | confidence | watertight (repaired) "
        "| components | faces | time (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, category in REAL_MESHES.items():
        path = real_dir / f"{name}.obj"
        if not path.exists():
            rows.append(f"| {name} | {category} | missing | | | | | | | |")
            continue
        result = canonicalize(load_mesh(path), category)
        q = result.quality
        size = " x ".join(f"{e * 100:.1f}" for e in q.extents_m)
        rows.append(
            f"| {name} | {category} | {result.unit} | {result.scale:.4g} | {size} | {result.confidence:.2f} "
            f"| {'yes' if q.watertight else 'no'} ({'yes' if q.repaired else 'no'}) | {q.components} | {q.faces} "
            f"| {result.seconds:.2f} |"
        )
        if images is not None:
            png = render_views_png(result.mesh, title=f"{name} ({category}), canonical: {result.unit}, "
                                   f"confidence {result.confidence:.2f}")
            write_bytes_atomic(images / f"real_{name}.png", png)
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=50, help="generated meshes per category and style")
    parser.add_argument("--seed", type=int, default=0, help="library seed (meshes and raw poses)")
    parser.add_argument("--categories", nargs="+", default=list(CATEGORIES), choices=CATEGORIES)
    parser.add_argument("--styles", nargs="+", default=list(RAW_STYLES), choices=RAW_STYLES)
    parser.add_argument("--real-dir", type=Path, default=REPO_ROOT / "data" / "real_meshes")
    parser.add_argument("--images", type=Path, default=REPO_ROOT / "docs" / "images",
                        help="where the real meshes' pictures go (docs/images/real_<name>.png)")
    parser.add_argument("--no-real", action="store_true", help="skip the real meshes")
    parser.add_argument("--real-only", action="store_true", help="only the real meshes (and their pictures)")
    args = parser.parse_args()

    if not args.real_only:
        print(f"## Generated meshes in random raw poses ({args.count} per category and style, seed {args.seed})\n")
        print(accuracy_table(args.count, args.seed, args.styles, args.categories))
    if not args.no_real and args.real_dir.is_dir():
        print("\n## Real meshes\n")
        print(real_table(args.real_dir, args.images))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
