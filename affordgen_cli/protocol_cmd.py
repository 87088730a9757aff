"""``affordgen protocol``: the evaluation protocol of a preset, end to end, and its per-method success.

Examples::

    affordgen protocol --task mug-hang --preset cpu --json
    affordgen protocol --task mug-hang --preset cpu --eval-meshes my_mugs/ --eval-seed 3
    affordgen protocol --preset gpu --dry-run

It materialises, through the assets and as ordinary runs on the project's Dagster instance
(``pipelines.protocol``), each task's source demonstrations, meshes, trajectories and episodes, the
DemoGen-style and CPGen-style baselines' data, then per recipe the dataset, the policy and its closed-loop
evaluation, and the reports; up-to-date partitions are skipped. It prints, per method, the ``source`` and
``unseen`` success rates with their 95 % Wilson intervals (``--json``: one object). ``--eval-meshes DIR``
evaluates on that folder's meshes (with sidecars) as the unseen group. ``--dry-run`` prints the plan and
its expected wall time on this machine (``affordgen_ops.report.protocol.estimate``) and runs nothing.
Exit 1 when a run failed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from affordgen_ops.conventions import TASKS
from affordgen_ops.errors import AffordGenError


def register(subparsers: argparse._SubParsersAction) -> None:
    from affordgen_ops.report.protocol import PRESETS

    parser = subparsers.add_parser("protocol", help="generate, train and evaluate every method of a preset, "
                                   "then print per-method success", description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", required=True, choices=list(PRESETS),
                        help="; ".join(f"{n}: {p.description}" for n, p in PRESETS.items()))
    parser.add_argument("--task", nargs="*", choices=list(TASKS), default=None,
                        help="run these tasks at the preset's sizes (default: the preset's; cpu: mug-hang, gpu: all)")
    parser.add_argument("--eval-meshes", type=Path, help="a folder of meshes with sidecars: the unseen group")
    parser.add_argument("--eval-seed", type=int, default=0, help="evaluation seed (default 0)")
    parser.add_argument("--policy-steps", type=int, help="training steps per policy (default: the preset's)")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and the time estimate, run nothing")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--verbose", action="store_true", help="print the runs' INFO logs too")
    parser.set_defaults(func=run_protocol_command)


def _preset(args: argparse.Namespace):
    from affordgen_ops.report.protocol import get_preset

    preset = get_preset(args.preset)
    if args.task:  # another task than the preset's runs at the preset's sizes
        preset = preset.only(args.task)
    if args.policy_steps is not None:
        if args.policy_steps < 1:
            raise AffordGenError(f"--policy-steps must be at least 1, not {args.policy_steps}")
        from dataclasses import replace

        preset = replace(preset, policy_steps=args.policy_steps)
    if not 0 <= args.eval_seed < (1 << 40):
        raise AffordGenError(f"--eval-seed must lie in [0, 2**40), not {args.eval_seed}")
    if args.eval_meshes is not None and not args.eval_meshes.is_dir():
        raise AffordGenError(f"{args.eval_meshes}: not a folder of meshes")
    return preset


def _rate(cell: dict) -> str:
    if cell["status"] != "measured":
        return cell["status"] + (f" ({cell['detail']})" if cell.get("detail") else "")
    low, high = cell["interval_95"]
    return f"{cell['success_rate']:.3f} [{low:.3f}, {high:.3f}] ({cell['successes']}/{cell['rollouts']})"


def run_protocol_command(args: argparse.Namespace) -> int:
    preset = _preset(args)
    if args.dry_run:
        return _dry_run(args, preset)
    os.environ.setdefault("AFFORDGEN_EXECUTOR", "in_process")  # before the Definitions load (pipelines.resources)
    from pipelines.protocol import run_protocol

    def said(run) -> None:
        if not args.json and run.status in ("ran", "failed", "skipped"):
            extra = f": {run.detail}" if run.detail else ""
            print(f"{run.status:>10}  {run.label} ({run.seconds:.0f} s){extra}", file=sys.stderr, flush=True)

    result = run_protocol(preset, args.eval_seed, args.eval_meshes, progress=not args.no_progress and not args.json,
                          log_level="INFO" if args.verbose else "CRITICAL", on_run=said)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(f"## affordgen protocol --preset {preset.name} (eval seed {args.eval_seed}): "
              f"{sum(r.status == 'ran' for r in result.runs)} runs, "
              f"{sum(r.status == 'up to date' for r in result.runs)} up to date, {len(result.failed)} failed, "
              f"{result.seconds / 60:.1f} min\n")
        print("| task | method | recipe | source | unseen |\n| --- | --- | --- | ---: | ---: |")
        for row in result.rows():
            print(f"| {row['task']} | {row['label']} | {row['recipe']} | {_rate(row['source'])} | "
                  f"{_rate(row['unseen'])} |")
        print(f"\nunseen meshes: {', '.join(f'{t}: {d}' for t, d in result.eval_meshes.items())}")
        print(f"reports: {', '.join(result.reports.values())}")
        for run in result.failed:
            print(f"failed {run.label}: {run.detail}", file=sys.stderr)
    return 1 if result.failed else 0


def _library_counts(library: Path, preset) -> dict[str, int]:
    from affordgen_ops.meshes.catalog import list_meshes

    return {t: len(list_meshes(library, TASKS[t].category)) if (library / TASKS[t].category).is_dir() else 0
            for t in preset.tasks}


def _dry_run(args: argparse.Namespace, preset) -> int:
    from affordgen_ops.report.protocol import estimate, max_policy_steps
    from pipelines.protocol import plan_protocol
    from pipelines.resources import default_resources

    resources = default_resources()
    library, storage = Path(resources["mesh_library"].root), Path(resources["storage"].root)
    plan = plan_protocol(preset, library, storage, args.eval_seed, args.eval_meshes, strict=False)
    cost = estimate(preset, library_meshes=_library_counts(library, preset))
    fit = max_policy_steps(preset, 90)
    if args.json:
        print(json.dumps({"preset": preset.name, "tasks": list(preset.tasks), "recipes": list(preset.recipes),
                          "eval_meshes": plan.eval_meshes, "problems": plan.problems,
                          "runs": [{"label": r.label, "job": r.job, "partition": r.partition,
                                    "config": r.ops or {}} for r in plan.runs],
                          "estimate": cost.to_json(), "policy_steps_for_90_min": fit}, indent=2))
        return 0
    print(f"## affordgen protocol --preset {preset.name}: {preset.description}\n")
    print(f"recipes: {', '.join(preset.recipes)}; policy {preset.policy_preset}"
          f"{f', {preset.policy_steps} steps' if preset.policy_steps else ''}; {preset.poses} poses per mesh, "
          f"{preset.unseen_meshes} unseen meshes; evaluation seed {args.eval_seed}")
    print(f"unseen meshes: {', '.join(f'{t}: {d}' for t, d in plan.eval_meshes.items())}\n")
    for problem in plan.problems:
        print(f"cannot run yet: {problem}")
    print(f"{len(plan.runs)} runs (up-to-date ones are skipped when it runs):")
    for run in plan.runs:
        print(f"  {run.label}")
    print("\nexpected wall time on this machine (figures: affordgen_ops/report/protocol.py CPU_COSTS):\n")
    print(cost.markdown())
    if cost.low_s is not None:
        print(f"\nto end within 90 minutes at the low figures, each policy could train at most {fit} steps "
              f"(--policy-steps); the preset's are {preset.policy_steps}.")
    return 0
