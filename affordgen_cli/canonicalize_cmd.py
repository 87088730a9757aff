"""``affordgen canonicalize MESH --category C``: bring one mesh file into its category's canonical frame.

Prints the estimated 4x4 ``raw_to_canonical`` with the figures to judge it by (unit, scale, confidence,
watertightness, pieces, faces); ``--json`` prints them as one JSON object. ``--out DIR`` also writes
``DIR/<stem>.obj`` (canonical frame, metres) and ``DIR/<stem>.json`` (its sidecar, with the input
sidecar's keypoints mapped into the canonical frame). Bad input exits non-zero with one line on
stderr and writes nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.canonicalisation import (
    CanonicalisationConfig,
    CanonicalResult,
    canonicalize,
    pose_estimator_names,
    rotation_error_deg,
    write_canonical,
)
from affordgen_ops.conventions import CATEGORIES
from affordgen_ops.errors import MeshInputError
from affordgen_ops.meshes.io import load_mesh
from affordgen_ops.sidecar import read_sidecar_for, sidecar_path, transform_points


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("canonicalize", help="bring a mesh into its category's canonical frame",
                                   description=__doc__.split("\n\n")[0])
    parser.add_argument("mesh", type=Path, help="mesh file (obj, ply, stl, glb, gltf, off)")
    parser.add_argument("--category", required=True, choices=CATEGORIES)
    parser.add_argument("--out", type=Path, help="folder for <stem>.obj and <stem>.json (canonical frame)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    parser.add_argument("--estimator", default="geometric", choices=pose_estimator_names(),
                        help="pose estimator (default: geometric)")
    parser.add_argument("--size-min", type=float, help="override the category's smallest plausible diagonal (m)")
    parser.add_argument("--size-max", type=float, help="override the category's largest plausible diagonal (m)")
    parser.set_defaults(func=run_canonicalize)


def run_canonicalize(args: argparse.Namespace) -> int:
    mesh = load_mesh(args.mesh)
    sidecar = read_sidecar_for(args.mesh)
    if sidecar is not None and sidecar.category not in (None, args.category):
        raise MeshInputError(sidecar_path(args.mesh), f"sidecar says category {sidecar.category!r}, "
                             f"not {args.category!r}")
    config = CanonicalisationConfig(estimator=args.estimator)
    if args.size_min is not None or args.size_max is not None:
        config = config.with_size_range(args.category, args.size_min, args.size_max)
    result = canonicalize(mesh, args.category, config)

    report: dict[str, Any] = {"mesh": str(args.mesh), **result.summary()}
    keypoints_raw = sidecar.keypoints if sidecar else {}
    if keypoints_raw:
        report["keypoints"] = {k: transform_points(result.raw_to_canonical, v[None])[0].round(6).tolist()
                               for k, v in keypoints_raw.items()}
    if sidecar is not None and sidecar.raw_to_canonical is not None:
        report["sidecar_comparison"] = _compare(result, sidecar.raw_to_canonical)
    if args.out is not None:
        mesh_path, json_path = write_canonical(result, args.out, args.mesh.stem, keypoints_raw, source=str(args.mesh),
                                               generator=sidecar.generator if sidecar else None)
        report["outputs"] = {"mesh": str(mesh_path), "sidecar": str(json_path)}

    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(_human(report))
    return 0


def _compare(result: CanonicalResult, truth: np.ndarray) -> dict[str, float]:
    """How far the estimate is from the transform the input's sidecar already states."""
    truth = np.asarray(truth, dtype=float)
    true_scale = float(abs(np.linalg.det(truth[:3, :3])) ** (1 / 3))
    return {
        "rotation_error_deg": round(
            rotation_error_deg(result.rotation, truth[:3, :3] / true_scale, result.category), 3),
        "scale_ratio": round(result.scale / true_scale, 5),
    }


def _human(report: dict[str, Any]) -> str:
    extents = " x ".join(f"{e * 100:.1f}" for e in report["extents_m"])
    lines = [
        f"{report['mesh']}: {report['category']}, unit {report['unit']} (scale {report['scale']:.6g} m/unit), "
        f"{extents} cm, diagonal {report['bbox_diagonal_m']:.3f} m",
        f"  confidence {report['confidence']:.3f} (score margin over the best different orientation), "
        f"{report['seconds']:.2f} s",
        f"  {'watertight' if report['watertight'] else 'not watertight'} after repair"
        f"{' (repaired)' if report['repaired'] else ''}, {report['components']} component(s), {report['faces']} faces",
        "  raw_to_canonical:",
        *("    [" + ", ".join(f"{v + 0.0: .6g}" for v in row) + "]" for row in report["raw_to_canonical"]),
    ]
    if "sidecar_comparison" in report:
        c = report["sidecar_comparison"]
        lines.append(f"  vs sidecar: rotation error {c['rotation_error_deg']:.2f} deg, "
                     f"scale ratio {c['scale_ratio']:.4f}")
    if "outputs" in report:
        lines.append(f"  wrote {report['outputs']['mesh']} and {report['outputs']['sidecar']}")
    return "\n".join(lines)
