"""``affordgen episodes render``: point-cloud training episodes from a trajectories parquet.

Example::

    affordgen episodes render --task knife-cut \
        --trajectories storage/generate/knife_cut/knife_001/trajectories.parquet \
        --out storage/episodes_cli/knife_001 --render-source-clouds --json

Every successful trajectory becomes ``<out>/episode_<n>.mcap`` (robot and mesh rendered from the recorded
states by the CPU ray caster, goal points from the source demonstration, 1024 points), with
``episodes.json`` (provenance) and ``frame.png``. ``--json`` prints ``episodes``, ``frames``,
``frames_per_s`` and ``files``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from affordgen_ops.conventions import TASKS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("episodes", help="render point-cloud training episodes",
                                   description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="episodes_command", required=True)
    render = commands.add_parser("render", help="render a trajectories parquet's successful trajectories")
    render.add_argument("--task", required=True, choices=list(TASKS))
    render.add_argument("--trajectories", required=True, type=Path, help="a trajectories.parquet")
    render.add_argument("--out", required=True, type=Path, help="episodes folder to write (replaced as a whole)")
    render.add_argument("--source", type=Path,
                        help="folder of the source demonstrations (default <storage>/source_demos/<task>/demos)")
    render.add_argument("--mesh", type=Path, help="the canonical mesh simulated (default: the parquet's record)")
    render.add_argument("--storage", type=Path, help="storage root (default $AFFORDGEN_STORAGE_ROOT or ./storage)")
    render.add_argument("--seed", type=int, default=0, help="seed of the goal-frame draws")
    render.add_argument("--include-failures", action="store_true", help="render failed trajectories too (marked)")
    render.add_argument("--render-source-clouds", action="store_true",
                        help="give a source demonstration recorded without point clouds its camera clouds "
                             "(SAPIEN replay of its states) instead of failing")
    render.add_argument("--goal-draw", choices=("uniform", "unoccluded"), default="uniform",
                        help="outside the skill, the goal's source frame: drawn from every frame outside the source's "
                             "skill (the paper) or only from those showing at least the median number of goal points")
    render.add_argument("--no-goal-occlusion", action="store_true",
                        help="keep goal points that the rendered robot or object hides")
    render.add_argument("--pixel-stride", type=int, default=2,
                        help="cast every n-th camera pixel each way (default 2; 1: every pixel)")
    render.add_argument("--json", action="store_true", help="print one JSON object")
    render.set_defaults(func=run_render)


def _source_folder(args: argparse.Namespace) -> Path:
    from affordgen_ops.task_source import DEMOS_DIR
    from affordgen_ops.trajectories.targets import default_storage_root

    if args.source is not None:
        return args.source / DEMOS_DIR if (args.source / DEMOS_DIR).is_dir() else args.source
    return Path(args.storage or default_storage_root()) / "source_demos" / args.task / DEMOS_DIR


def run_render(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from affordgen_ops.episodes.render import RenderConfig, render_episodes
    from affordgen_ops.trajectories.store import read_episodes

    expected = sum(bool(e.get("success")) or args.include_failures for e in read_episodes(args.trajectories))
    config = RenderConfig(include_failures=args.include_failures, occlude_goal=not args.no_goal_occlusion,
                          seed=args.seed, render_source_clouds=args.render_source_clouds, goal_draw=args.goal_draw,
                          pixel_stride=args.pixel_stride)
    with tqdm(total=expected, desc=f"{args.task} episodes", unit="episode", file=sys.stderr,
              disable=None) as bar:
        summary = render_episodes(args.task, args.trajectories, _source_folder(args), args.out, config,
                                  mesh_file=args.mesh, progress=lambda i, record: bar.update(1))
    out = {"episodes": len(summary.episodes), "frames": summary.frames,
           "frames_per_s": round(summary.frames_per_s, 1), "files": [str(p) for p in summary.files],
           "out": str(summary.out_dir), "seconds": round(summary.seconds, 2),
           "timings_s": {k: round(v, 3) for k, v in summary.timings_s.items()}}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{out['episodes']} episodes, {out['frames']} frames ({out['frames_per_s']} frames/s) in {out['out']}")
    return 0
