"""``affordgen meshes generate``: write procedural meshes with ground-truth sidecars into a library folder.

Example: ``affordgen meshes generate --category mug --count 20 --seed 0 --out data/meshes/mug``
writes ``mug_000.obj`` ... ``mug_019.obj`` (random raw poses) and their ``.json`` sidecars.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from affordgen_ops.conventions import CATEGORIES
from affordgen_ops.meshes.library import RAW_STYLES, check_library_args, write_library_entry


def register(subparsers: argparse._SubParsersAction) -> None:
    meshes = subparsers.add_parser("meshes", help="procedural mesh library")
    actions = meshes.add_subparsers(dest="meshes_command", required=True)
    gen = actions.add_parser("generate", help="generate meshes of one category with keypoint sidecars")
    gen.add_argument("--category", required=True, choices=CATEGORIES)
    gen.add_argument("--count", required=True, type=int, help="how many meshes")
    gen.add_argument("--seed", required=True, type=int, help="library seed (same seed, same files)")
    gen.add_argument("--out", required=True, type=Path, help="folder the files go into")
    gen.add_argument("--style", choices=RAW_STYLES, default="units",
                     help="raw pose: a random unit (units) or scaled into [-1, 1]^3 (unit_box)")
    gen.add_argument("--start-index", type=int, default=0, help="first file index (to extend a library)")
    gen.add_argument("--json", action="store_true", help="print the written paths as JSON")
    gen.set_defaults(func=run_generate)


def run_generate(args: argparse.Namespace) -> int:
    check_library_args(args.category, args.count, args.seed, args.start_index, args.style)
    indices = range(args.start_index, args.start_index + args.count)
    paths = []
    for index in tqdm(indices, desc=f"{args.category} meshes", unit="mesh", file=sys.stderr):
        paths.append(write_library_entry(args.category, args.seed, index, args.out, args.style))
    if args.json:
        print(json.dumps({"category": args.category, "meshes": [str(p) for p in paths]}, indent=2))
    else:
        for path in paths:
            print(path)
    return 0
