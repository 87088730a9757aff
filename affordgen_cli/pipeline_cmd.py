"""``affordgen pipeline ...``: register the library's partitions and materialise them on the Dagster instance.

The work is in ``pipelines.commands`` (sync, run) and ``pipelines.demo`` (the main job's chain); this
module is the command line only. Every run is an ordinary run of the code location's jobs on the
instance under ``DAGSTER_HOME`` (the project's ``.dagster_home`` when unset), so ``dagster dev`` shows it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from affordgen_ops.conventions import CATEGORIES, TASKS


def _cmd_sync(args: argparse.Namespace) -> int:
    from pipelines.commands import ensure_dagster_home, sync_partitions

    ensure_dagster_home()
    import dagster as dg

    from pipelines.definitions import defs

    library = defs.resources["mesh_library"].path
    keys = sync_partitions(dg.DagsterInstance.get(), library, args.category)
    for category, category_keys in keys.items():
        print(f"{category}: {len(category_keys)} partitions")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from pipelines.commands import run_pipeline

    start = time.monotonic()
    summary = run_pipeline(args.category, tasks=args.task, force=args.force, progress=not args.no_progress,
                           log_level="INFO" if args.verbose else "CRITICAL", source_episodes=args.source_episodes)
    elapsed = time.monotonic() - start
    print(
        f"materialised {len(summary.succeeded)}, up to date {len(summary.skipped)}, "
        f"failed {len(summary.failed)} partitions in {elapsed:.1f} s (DAGSTER_HOME={os.environ['DAGSTER_HOME']})"
    )
    for name, line in summary.failed:
        print(f"  failed {name}: {line}", file=sys.stderr)
    return 1 if summary.failed else 0


def _cmd_demo(args: argparse.Namespace) -> int:
    os.environ.setdefault("AFFORDGEN_EXECUTOR", "in_process")  # before the Definitions load (pipelines.resources)
    from pipelines.demo import DEMO_PLANS, print_summary, run_demo

    plan = DEMO_PLANS["full" if args.full else "small"]
    if args.task:
        plan = plan.only(args.task)
    report = run_demo(plan, progress=not args.no_progress, log_level="INFO" if args.verbose else "CRITICAL")
    print_summary(report)
    return 0 if report.ok else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("pipeline", help="run the Dagster pipeline on the mesh library")
    commands = parser.add_subparsers(dest="pipeline_command", required=True)
    categories = {"nargs": "*", "default": list(CATEGORIES), "choices": list(CATEGORIES), "metavar": "CATEGORY"}

    sync = commands.add_parser("sync", help="register a partition for every mesh file")
    sync.add_argument("--category", **categories)
    sync.set_defaults(func=_cmd_sync)

    run = commands.add_parser("run", help="materialise every mesh partition short of generation (skipping "
                              "up-to-date ones)")
    run.add_argument("--category", **categories)
    run.add_argument("--task", nargs="*", choices=list(TASKS), default=None,
                     help="limit the per-task stages to these tasks (default: every task of the categories)")
    run.add_argument("--force", action="store_true", help="re-run partitions that are up to date")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--source-episodes", type=int, default=0,
                     help="expert episodes to record per task source (0: keep the recorded ones, record none)")
    run.add_argument("--verbose", action="store_true", help="print the runs' INFO logs too")
    run.set_defaults(func=_cmd_run)

    demo = commands.add_parser(
        "demo", help="the main job: record every task's source, generate sim-checked demonstrations on a few "
        "meshes per task, then every later stage the code location has; ends with a summary table")
    demo.add_argument("--full", action="store_true",
                      help="every mesh of the library, 10 poses each, 3 source episodes (hours on 2 cores)")
    demo.add_argument("--task", nargs="*", choices=list(TASKS), default=None, help="only these tasks")
    demo.add_argument("--no-progress", action="store_true", help="no progress bar")
    demo.add_argument("--verbose", action="store_true", help="print the runs' INFO logs too")
    demo.set_defaults(func=_cmd_demo)
