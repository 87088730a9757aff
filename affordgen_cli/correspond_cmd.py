"""``affordgen correspond``: carry a source mesh's keypoints onto a target mesh.

Example::

    affordgen correspond --category mug --source-mesh data/meshes/mug/mug_000.obj \\
        --source-keypoints data/meshes/mug/mug_000.json --target-mesh data/real_meshes/mug_b.obj --json

K.json is a mesh sidecar (its ``keypoints`` object, in S's raw frame), so a generated mesh's sidecar
passes as it is. S and T are brought to their canonical frames by ``canonicalisation.canonicalize``
(``--poses sidecar`` uses the sidecars' ``raw_to_canonical`` instead). The JSON printed has
``keypoints``: name -> {``raw``, ``canonical``: [x, y, z], ``confidence``}; ``raw`` is in T's file frame.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from affordgen_ops.conventions import CATEGORIES
from affordgen_ops.correspondence.features import BACKENDS
from affordgen_ops.errors import AffordGenError, MeshInputError
from affordgen_ops.meshes.io import load_mesh
from affordgen_ops.sidecar import read_sidecar, read_sidecar_for, transform_points
from affordgen_ops.storage import write_bytes_atomic, write_json_atomic


def register(subparsers: argparse._SubParsersAction) -> None:
    from affordgen_ops.correspondence import CorrespondenceConfig

    defaults = CorrespondenceConfig()
    parser = subparsers.add_parser("correspond", help="transfer keypoints from a source mesh onto a target mesh")
    parser.add_argument("--category", required=True, choices=CATEGORIES, help="the target mesh's category")
    parser.add_argument("--source-mesh", required=True, type=Path, help="source mesh file (S)")
    parser.add_argument("--source-keypoints", required=True, type=Path,
                        help="sidecar JSON whose 'keypoints' are in S's raw frame (K.json)")
    parser.add_argument("--target-mesh", required=True, type=Path, help="target mesh file (T), any format")
    parser.add_argument("--source-category", choices=CATEGORIES,
                        help="S's category (default: K.json's 'category', else --category)")
    parser.add_argument("--poses", choices=("estimate", "sidecar"), default="estimate",
                        help="canonical poses: estimated by canonicalisation (default) or the sidecars' transforms")
    parser.add_argument("--backend", choices=BACKENDS, default=defaults.backend,
                        help=f"feature backend (default {defaults.backend})")
    parser.add_argument("--weights", type=Path, help="official-layout DINOv2 ViT-S/14 .pth for dinov2-file")
    parser.add_argument("--layer", type=int, default=defaults.layer, help=f"DINOv2 layer (default {defaults.layer})")
    parser.add_argument("--views", type=int, default=defaults.n_views,
                        help=f"camera views (default {defaults.n_views})")
    parser.add_argument("--image-size", type=int, default=defaults.image_size,
                        help=f"rendered image side, a multiple of 14 (default {defaults.image_size})")
    parser.add_argument("--neighbours", type=int, default=defaults.m_neighbours,
                        help=f"source surface points that vote per keypoint (default {defaults.m_neighbours})")
    parser.add_argument("--placement", choices=("vote", "anchors"),
                        help="final step: the feature vote, or the vote fused with the matched anchors' local fit "
                        "(default: the category's, anchors for knives)")
    parser.add_argument("--no-flips", action="store_true", help="trust the canonical poses: try no symmetry flips")
    parser.add_argument("--votes", action="store_true", help="include the per-view votes in the JSON")
    parser.add_argument("--png", type=Path, help="also write a picture of source and target with keypoints")
    parser.add_argument("--out", type=Path, help="also write the JSON to this file")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(func=run_correspond)


def _canonical(mesh_path: Path, category: str, poses: str, sidecar_transform: np.ndarray | None):
    """(canonical mesh, raw_to_canonical) of a mesh file."""
    mesh = load_mesh(mesh_path)
    if poses == "sidecar":
        if sidecar_transform is None:
            raise MeshInputError(mesh_path, "--poses sidecar needs a sidecar with 'raw_to_canonical'")
        canonical = mesh.copy()
        canonical.apply_transform(sidecar_transform)
        return canonical, np.asarray(sidecar_transform, dtype=float)
    from affordgen_ops.canonicalisation import canonicalize

    result = canonicalize(mesh, category)
    return result.mesh, np.asarray(result.raw_to_canonical, dtype=float)


def run_correspond(args: argparse.Namespace) -> int:
    from affordgen_ops.correspondence import (
        CorrespondenceConfig,
        config_for,
        correspondence_png,
        transfer_keypoints,
    )

    if args.backend == "dinov2-file" and args.weights is None:
        raise AffordGenError("--backend dinov2-file needs --weights PATH")
    for path in (args.source_mesh, args.source_keypoints, args.target_mesh):
        if not path.is_file():
            raise MeshInputError(path, "file not found")
    keypoint_file = read_sidecar(args.source_keypoints)
    if not keypoint_file.keypoints:
        raise MeshInputError(args.source_keypoints, "no 'keypoints' to transfer")
    source_category = args.source_category or keypoint_file.category or args.category
    if source_category not in CATEGORIES:
        raise MeshInputError(args.source_keypoints, f"unknown category {source_category!r}")
    config = config_for(source_category, args.category, CorrespondenceConfig(
        backend=args.backend, weights=str(args.weights) if args.weights else None, layer=args.layer,
        n_views=args.views, image_size=args.image_size, m_neighbours=args.neighbours, placement=args.placement,
        **({"flips": ("identity",)} if args.no_flips else {}),
    ))
    if config.n_views < 1 or config.m_neighbours < 1:
        raise AffordGenError("--views and --neighbours must be at least 1")
    if config.backend.startswith("dinov2") and config.image_size % 14:
        raise AffordGenError(f"--image-size must be a multiple of 14 for DINOv2, got {config.image_size}")

    source_mesh, source_to_canonical = _canonical(args.source_mesh, source_category, args.poses,
                                                  keypoint_file.raw_to_canonical)
    target_sidecar = read_sidecar_for(args.target_mesh) if args.poses == "sidecar" else None
    target_transform = None if target_sidecar is None else target_sidecar.raw_to_canonical
    target_mesh, target_to_canonical = _canonical(args.target_mesh, args.category, args.poses, target_transform)
    source_keypoints = {k: transform_points(source_to_canonical, v[None])[0]
                        for k, v in keypoint_file.keypoints.items()}
    result = transfer_keypoints(source_mesh, source_keypoints, target_mesh, config,
                                target_raw_to_canonical=target_to_canonical)
    record = result.to_json(votes=args.votes)
    record = {"source_mesh": str(args.source_mesh), "target_mesh": str(args.target_mesh),
              "category": args.category, "source_category": source_category, **record}
    if args.png is not None:
        picture = correspondence_png(source_mesh, source_keypoints, target_mesh,
                                     {k: v.canonical for k, v in result.keypoints.items()},
                                     title=f"{source_category} -> {args.category}")
        write_bytes_atomic(args.png, picture)
    if args.out is not None:
        write_json_atomic(args.out, record)
    if args.json:
        print(json.dumps(record, indent=2))
    else:
        print(f"{args.target_mesh.name}: flip {result.flip}, backend {result.backend}")
        print(f"{'keypoint':<16} {'raw (file frame)':<36} {'canonical (m)':<30} confidence")
        for name, kp in result.keypoints.items():
            raw = "[" + ", ".join(f"{c:.4g}" for c in kp.raw) + "]"
            canon = "[" + ", ".join(f"{c:.4f}" for c in kp.canonical) + "]"
            print(f"{name:<16} {raw:<36} {canon:<30} {kp.confidence:.2f}")
    return 0
