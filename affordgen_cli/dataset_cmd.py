"""``affordgen dataset export``: episodes folders to one zarr store in DP3's layout.

Example::

    affordgen dataset export --task knife-cut --episodes storage/episodes_cli/knife_001 --out knife.zarr --json

Every successful episode of the folders, in the order given, goes into ``data/point_cloud`` (N, 1024, 3),
``data/state`` (N, 9), ``data/action`` (N, 8) and ``meta/episode_ends``; ``--json`` prints ``episodes``,
``frames`` and ``store``. A target that exists and is not an AffordGen store is refused.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from affordgen_ops.conventions import TASKS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("dataset", help="export training datasets", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="dataset_command", required=True)
    export = commands.add_parser("export", help="episodes folders to a DP3 zarr store")
    export.add_argument("--task", required=True, choices=list(TASKS))
    export.add_argument("--episodes", required=True, type=Path, nargs="+", help="episodes folders")
    export.add_argument("--out", required=True, type=Path, help="the store, e.g. dataset.zarr")
    export.add_argument("--include-failures", action="store_true", help="export failed episodes too")
    export.add_argument("--json", action="store_true", help="print one JSON object")
    export.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from affordgen_ops.episodes.dataset import check_target, episode_refs, export_dataset

    check_target(args.out)
    refs = [r for r in episode_refs(args.episodes, args.task) if args.include_failures or r.record.get("success")]
    with tqdm(total=len(refs), desc=f"{args.task} dataset", unit="episode", file=sys.stderr, disable=None) as bar:
        summary = export_dataset(refs, args.out, args.task, {"source": "affordgen dataset export"},
                                 progress=lambda i, n: bar.update(1))
    out = {"episodes": summary.episodes, "frames": summary.frames, "store": str(summary.store),
           "meshes": summary.meshes}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{out['episodes']} episodes, {out['frames']} frames in {out['store']}")
    return 0
