"""``affordgen demo``: record source demonstrations with the scripted expert, import a user's, inspect one.

``affordgen demo record --task T --episodes N --seed S [--mesh M] --json`` runs the task's expert on
its source mesh (or on mesh file M: any mesh of the category with a sidecar of keypoints, canonicalised
on the way) and prints ``success_rate``, the per-episode outcomes and where the demos went.
``affordgen demo import DEMO --annotations A --out O`` checks a user's demonstration (an MCAP in the
AffordGen schema or a ManiSkill ``.h5`` trajectory) against its annotation file and writes it in the
schema. ``affordgen demo show DEMO`` summarises a recorded demonstration.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from affordgen_ops.conventions import TASKS


def default_out_dir(task: str) -> Path:
    """Where ``source_demos`` keeps the task's demonstrations (``<storage>/source_demos/<task>/demos``), so
    that the pipeline's generation replays what this command records: one folder per task."""
    from affordgen_ops.task_source import DEMOS_DIR
    from assets.task_assets import SOURCE_STAGE
    from pipelines.resources import default_resources

    return default_resources()["storage"].stage_dir(SOURCE_STAGE, TASKS[task].name) / DEMOS_DIR


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo", help="record, import or inspect source demonstrations", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="demo_command", required=True)

    rec = sub.add_parser("record", help="run the scripted expert and record MCAP demonstrations")
    rec.add_argument("--task", required=True, choices=list(TASKS))
    rec.add_argument("--episodes", type=int, default=1)
    rec.add_argument("--seed", type=int, default=0, help="seed of the first episode (the next ones count up)")
    rec.add_argument("--mesh", type=Path, help="mesh file of the task's category (default: its source mesh)")
    rec.add_argument("--out", type=Path,
                     help="output folder (default: the pipeline's, storage/source_demos/TASK/demos)")
    rec.add_argument("--no-point-cloud", action="store_true", help="skip rendering the camera (faster)")
    rec.add_argument("--json", action="store_true", help="print one JSON object")
    rec.set_defaults(func=run_record)

    imp = sub.add_parser("import", help="check a user's demonstration and annotations, write it in the schema")
    imp.add_argument("demo", type=Path, help=".mcap (AffordGen schema) or ManiSkill .h5 trajectory")
    imp.add_argument("--annotations", type=Path, required=True, help="annotation JSON (see docs/sim_tasks.md)")
    imp.add_argument("--out", type=Path, required=True, help="output .mcap")
    imp.add_argument("--mesh", type=Path, help="the demonstrated object's mesh file (with a sidecar of keypoints)")
    imp.add_argument("--json", action="store_true")
    imp.set_defaults(func=run_import)

    show = sub.add_parser("show", help="summarise a recorded demonstration")
    show.add_argument("demo", type=Path)
    show.add_argument("--json", action="store_true")
    show.set_defaults(func=run_show)


def run_record(args: argparse.Namespace) -> int:
    from affordgen_ops.experts import record_source_demos, summary_json

    out = args.out or default_out_dir(args.task)
    summary = record_source_demos(
        args.task,
        mesh_path=args.mesh,
        episodes=args.episodes,
        seed=args.seed,
        out_dir=out,
        point_cloud=not args.no_point_cloud,
    )
    if args.json:
        print(summary_json(summary))
    else:
        for ep in summary["episodes"]:
            status = "ok  " if ep["success"] else "FAIL"
            print(f"{status} seed {ep['seed']:4d}  {ep['steps']:4d} steps  {ep['wall_s']:6.1f} s  {ep['failure']}")
        print(
            f"{args.task}: success rate {summary['success_rate']:.0%} over {summary['num_episodes']} episodes; "
            f"demos in {summary['out_dir']}; source demo: {summary['source_demo']}"
        )
    return 0


def run_import(args: argparse.Namespace) -> int:
    from affordgen_ops.demos import import_demo, read_annotation_file
    from affordgen_ops.sim.assets import asset_from_mesh_file

    asset = None
    if args.mesh is not None:
        task = read_annotation_file(args.annotations)["task"]
        asset = asset_from_mesh_file(args.mesh, TASKS[task].category)
    demo = import_demo(args.demo, args.annotations, args.out, object_asset=asset)
    report = _describe(demo, args.out)
    print(
        json.dumps(report, indent=2)
        if args.json
        else f"imported {args.demo} -> {args.out}: "
        f"{report['num_steps']} steps, grasp at step {report['annotations']['segments'][0]['grasp_step']}"
    )
    return 0


def run_show(args: argparse.Namespace) -> int:
    from affordgen_ops.demos import read_demo

    report = _describe(read_demo(args.demo), args.demo)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(
            f"{args.demo}: {report['task']}, {report['num_steps']} steps at {report['control_freq']} Hz, "
            f"{report['points_per_frame']} points per frame, success={report['success']}"
        )
        if report["annotations"]:
            for seg in report["annotations"]["segments"]:
                print(
                    f"  object {seg['object_index']}: grasp at step {seg['grasp_step']}, "
                    f"skill [{seg['skill_start']}, {seg['skill_end']})"
                )
    return 0


def _describe(demo, path: Path) -> dict[str, Any]:
    return {
        "path": str(path),
        "task": demo.task,
        "num_steps": demo.num_steps,
        "control_freq": demo.control_freq,
        "num_objects": demo.num_objects,
        "points_per_frame": int(demo.points.shape[1]) if demo.points.ndim == 3 else 0,
        "success": demo.success,
        "seed": demo.seed,
        "mesh": demo.mesh.get("name"),
        "annotations": demo.annotations.to_json() if demo.annotations else None,
    }
