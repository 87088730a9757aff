"""How often the physical success verdict and the ground-truth keypoint verdict agree, as a markdown table.

Generation's success is the physical verdict (``sim.success.physical_*``: contacts, speeds, poses, the
mesh's own geometry, no keypoint). The keypoint verdict is recorded beside it; here it reads the mesh's
ground truth (``check_keypoints``), never the transferred points the trajectory was planned from. For each
task, generated meshes at seeds 3000, 3001, ... (a range no setting was chosen on) each get ``--poses``
trajectories planned from transferred keypoints (the real pipeline, as ``generation_yield.py`` does); every
episode that reaches a verdict counts once in the table (an episode that lost the object before the skill
ended has no keypoint verdict and is counted apart, as ``early end``).

    source scripts/env.sh
    nice .venv/bin/python benchmarks/verdict_agreement.py --tasks mug-hang knife-cut teapot-pour --meshes 2 --poses 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

MESH_SEED0 = 3000


def _meshes(category: str, count: int, out_dir: Path) -> list:
    """``count`` generated meshes (canonical frame, true keypoints) of ``category``, written to ``out_dir``."""
    from affordgen_ops.sim.assets import generated_assets

    return generated_assets(category, count, out_dir, MESH_SEED0)


def run_task(task: str, meshes: int, poses: int, seed: int, storage: Path) -> list[dict]:
    """Every episode's two verdicts on ``meshes`` generated meshes of the task's category."""
    import numpy as np

    from affordgen_ops.conventions import TASKS
    from affordgen_ops.trajectories.generate import GenerationSession, demos_of, generate_for_mesh
    from affordgen_ops.trajectories.targets import ensure_task_source, transferred_keypoints

    spec = TASKS[task]
    source_dir = storage / "source_demos" / task
    ensure_task_source(task, source_dir)
    rows = []
    with GenerationSession(task, demos_of(source_dir)) as session:
        for asset in _meshes(spec.category, meshes, storage / "agreement_meshes"):
            truth = {k: np.asarray(v) for k, v in asset.keypoints.items()}
            try:
                planned = {k: np.asarray(v["canonical"])
                           for k, v in transferred_keypoints(task, source_dir, asset.load_mesh()).items()}
                summary = generate_for_mesh(task, session, asset.mesh_path, planned, poses, seed, None,
                                            mesh_name=asset.name, check_keypoints=truth)
            except Exception as exc:  # a mesh that cannot be set up is reported, not fatal
                print(f"  {task} {asset.name}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
                continue
            for e in summary.episodes:
                rows.append({"task": task, "mesh": asset.name, "episode": e.episode, "physical": e.success,
                             "keypoint": e.keypoint_success, "reason": e.failure_reason,
                             "detail": e.failure_detail, "keypoint_detail": e.keypoint_failure_detail})
            print(f"  {task} {asset.name}: physical {summary.successes}/{summary.attempts}, keypoint "
                  f"{sum(bool(e.keypoint_success) for e in summary.episodes)}/{summary.attempts}",
                  file=sys.stderr, flush=True)
    return rows


def agreement_table(rows: list[dict], tasks: list[str]) -> str:
    lines = ["| task | episodes | with a verdict | both succeed | both fail | physical only | keypoint only "
             "| agreement | early end |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for task in tasks:
        mine = [r for r in rows if r["task"] == task]
        judged = [r for r in mine if r["keypoint"] is not None]
        both = sum(r["physical"] and r["keypoint"] for r in judged)
        neither = sum(not r["physical"] and not r["keypoint"] for r in judged)
        physical = sum(r["physical"] and not r["keypoint"] for r in judged)
        keypoint = sum(not r["physical"] and r["keypoint"] for r in judged)
        rate = f"{(both + neither) / len(judged):.0%}" if judged else "-"
        lines.append(f"| {task} | {len(mine)} | {len(judged)} | {both} | {neither} | {physical} | {keypoint} | "
                     f"{rate} | {len(mine) - len(judged)} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["mug-hang", "knife-cut", "teapot-pour"])
    parser.add_argument("--meshes", type=int, default=2)
    parser.add_argument("--poses", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storage", type=Path, default=Path("storage/benchmarks/verdicts"))
    parser.add_argument("--json", type=Path, help="write every episode's verdicts here")
    args = parser.parse_args()
    rows = []
    for task in args.tasks:
        rows += run_task(task, args.meshes, args.poses, args.seed, args.storage)
    print(agreement_table(rows, args.tasks))
    disagreements = [r for r in rows if r["keypoint"] is not None and r["physical"] != r["keypoint"]]
    for r in disagreements:
        print(f"- {r['task']} {r['mesh']} episode {r['episode']}: physical {'pass' if r['physical'] else 'fail'} "
              f"({r['detail'] or 'all met'}), keypoint {'pass' if r['keypoint'] else 'fail'} "
              f"({r['keypoint_detail'] or 'all met'})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
