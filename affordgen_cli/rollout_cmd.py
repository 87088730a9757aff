"""``affordgen policy rollout``: closed-loop success of one policy on any meshes of its task's category.

Example::

    affordgen policy rollout --task mug-hang --checkpoint storage/policy/mug_hang/affordgen_4x5 \\
        --mesh data/meshes/mug/mug_003.obj --mesh my_mug.obj --poses 10 --seed 0 --json

Each mesh gets ``--poses`` rollouts from start poses drawn in the task's ranges by the evaluation seed
(``conventions.evaluation_seed``: disjoint from every generation seed), observed through the training
path (front camera, crop, farthest point sampling) and judged by physics (``sim.success.physical_*``);
a mesh whose sidecar has ground-truth keypoints is also scored with them (``keypoint_success``).
``--replay DEMO.mcap`` evaluates a recorded demonstration's actions open-loop instead of a checkpoint.
Per mesh, ``<out>/<mesh>/rollouts.parquet`` and, unless ``--no-record``, one MCAP per rollout.

``--json`` prints ``success_rate`` with its 95 % Wilson interval, ``meshes`` (per mesh: rate, interval,
verdict reasons, how rollouts ended) and ``reasons``. A checkpoint for another task or of other shapes
is one line and exit 2; a mesh that cannot be read or simulated fails its own row (one line, exit 1).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from affordgen_ops.conventions import TASKS
from affordgen_ops.errors import AffordGenError


def register_rollout(policy_subparsers: argparse._SubParsersAction) -> None:
    """Add ``rollout`` to the ``affordgen policy`` sub-commands."""
    parser = policy_subparsers.add_parser("rollout", help="closed-loop rollouts of a policy on meshes",
                                          description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True, choices=list(TASKS))
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", type=Path, help="a trained policy's folder")
    which.add_argument("--replay", type=Path, help="a demonstration MCAP whose actions are replayed open-loop")
    parser.add_argument("--mesh", required=True, type=Path, action="append",
                        help="a mesh file of the task's category (repeat for several)")
    parser.add_argument("--poses", type=int, default=10, help="rollouts per mesh (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="processes running rollouts (default 1)")
    parser.add_argument("--max-steps", type=int, help="step limit (default: the task's, evaluation.STEP_LIMITS)")
    parser.add_argument("--out", type=Path, help="output folder (default <storage>/rollouts/<task>)")
    parser.add_argument("--no-record", action="store_true", help="no MCAP per rollout")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.set_defaults(func=run_rollout_command)


def _out_dir(args: argparse.Namespace) -> Path:
    if args.out is not None:
        return args.out
    root = Path(os.environ.get("AFFORDGEN_STORAGE_ROOT", "storage"))
    return root / "rollouts" / TASKS[args.task].key_prefix


def run_rollout_command(args: argparse.Namespace) -> int:
    from affordgen_ops.evaluation import PolicySource, evaluate_policy, plan_jobs
    from affordgen_ops.evaluation.meshes import EvaluationMesh, has_ground_truth, mesh_names

    if args.poses < 1:
        raise AffordGenError(f"--poses must be at least 1, not {args.poses}")
    if not 0 <= args.seed < (1 << 40):
        raise AffordGenError(f"--seed must lie in [0, 2**40), not {args.seed}")
    source = PolicySource("checkpoint", args.checkpoint) if args.checkpoint else PolicySource("replay", args.replay)
    meshes = [EvaluationMesh(n, p, p.is_file() and has_ground_truth(p))
              for n, p in zip(mesh_names(args.mesh), args.mesh, strict=True)]
    out = _out_dir(args)
    jobs = plan_jobs(meshes, args.poses, args.seed, out, not args.no_record)
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=f"{args.task} rollouts", unit="rollout", file=sys.stderr, disable=None)
    try:
        summary = evaluate_policy(args.task, source, meshes, args.poses, args.seed, out, args.workers,
                                  not args.no_record, jobs=jobs, max_steps=args.max_steps,
                                  progress=lambda r: bar.update(1))
    finally:
        bar.close()
    report = summary.to_json()
    errors = [f"{name}: {m['error']}" if name not in m["error"] else m["error"]
              for name, m in report["meshes"].items() if "error" in m]
    for line in errors:
        print(f"affordgen: error: {line}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_table(report)
    return 1 if errors else 0


def _print_table(report: dict) -> None:
    def rate(r: dict) -> str:
        if not r["rollouts"]:
            return "-"
        low, high = r["interval_95"]
        return f"{r['successes']}/{r['rollouts']} ({r['success_rate']:.0%}, 95% CI {low:.2f}-{high:.2f})"

    print("| mesh | success | reasons |\n| --- | --- | --- |")
    for name, m in report["meshes"].items():
        reasons = m.get("error") or ", ".join(f"{k} x{v}" for k, v in m["reasons"].items()) or "-"
        print(f"| {name} | {rate(m)} | {reasons} |")
    print(f"| **all** | {rate(report)} | |")
