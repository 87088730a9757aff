"""Simulation-checked yield and throughput of demonstration generation, as markdown tables.

For each task, the targets are generated meshes of its category (``meshes.generators.generate`` at seeds
1000, 1001, ...; never the bundled source mesh), each at the same ``--poses`` poses (``poses.sample_poses``,
seeded by ``--seed`` and the mesh) with three sets of points:

- ``transferred``: the task source's points carried onto the mesh by ``correspondence.transfer_keypoints``
  (the real pipeline);
- ``ground truth``: the generator's keypoints (so keypoint error and generation error can be told apart);
- ``source (DemoGen)``: the source's own points, i.e. the untransferred source trajectory replayed at the
  same poses, only moved with the object and the goal (the DemoGen-style baseline).

Every trajectory is run in the simulator; the yield is successes over attempts. The task's source
(``<storage>/source_demos/<task>``) is prepared from the bundled library and its demonstrations recorded
with the expert when missing. ``--throughput`` adds a plan-only pass (no simulator) on the first meshes and
reports trajectories per second per core with and without the check, and where the time goes.

    source scripts/env.sh
    nice .venv/bin/python benchmarks/generation_yield.py --tasks teapot-pour mug-hang knife-cut \\
        --meshes 10 --poses 10 --jobs 2 --throughput --json storage/benchmarks/generation.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
# one core per worker, set before numpy loads its BLAS: tiny matrix products otherwise spin up threads
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

VARIANTS = ("transferred", "ground truth", "source (DemoGen)")
IN_CATEGORY = ("teapot-pour", "mug-hang", "knife-cut")
CROSS_CATEGORY = ("mug-pour", "handbag-hang", "saw-cut")
TARGETS = {**dict.fromkeys(IN_CATEGORY, 0.7), **dict.fromkeys(CROSS_CATEGORY, 0.5)}
MESH_SEED0 = 1000


def _single_thread() -> None:
    """One core per worker: the figures are per core."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def _meshes(category: str, count: int, out_dir: Path) -> list:
    """``count`` generated meshes (canonical frame, true keypoints) of ``category``, written to ``out_dir``."""
    from affordgen_ops.sim.assets import generated_assets

    return generated_assets(category, count, out_dir, MESH_SEED0)


def run_unit(task: str, mesh_index: int, args: dict) -> list[dict]:
    """Every variant of one (task, mesh); a mesh that cannot be set up at all (its hulls do not cook, its
    points cannot be found) counts every one of its poses as a failure, reason ``setup``."""
    import traceback

    try:
        return _run_unit(task, mesh_index, args)
    except Exception as exc:  # one bad mesh must not end the benchmark: it is counted, with its reason
        print(f"  {task} mesh {mesh_index}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        traceback.print_exc()
        failures = {"ik": 0, "planning": 0, "task": 0, "setup": args["poses"]}
        summary = {"attempts": args["poses"], "successes": 0, "failures_by_reason": failures, "seconds": 0.0,
                   "timings_s": {}, "error": f"{type(exc).__name__}: {exc}"}
        return [{"task": task, "mesh": f"#{mesh_index}", "variant": v, "simulated": True, "summary": summary,
                 "keypoint_error_m": {}, "diagonal_m": 1.0, "transfer_s": 0.0} for v in args["variants"]]


def _run_unit(task: str, mesh_index: int, args: dict) -> list[dict]:
    import numpy as np

    from affordgen_ops.conventions import TASKS
    from affordgen_ops.task_source import read_task_source
    from affordgen_ops.trajectories.generate import GenerationConfig, GenerationSession, demos_of, generate_for_mesh
    from affordgen_ops.trajectories.targets import transferred_keypoints

    _single_thread()
    spec = TASKS[task]
    storage = Path(args["storage"])
    source_dir = storage / "source_demos" / task
    asset = _meshes(spec.category, mesh_index + 1, storage / "benchmark_meshes")[mesh_index]
    mesh = asset.load_mesh()
    truth = {k: np.asarray(v) for k, v in asset.keypoints.items()}
    t0 = time.perf_counter()
    transferred = transferred_keypoints(task, source_dir, mesh)
    transfer_s = time.perf_counter() - t0
    task_source = read_task_source(source_dir)
    source_points = task_source.keypoints_for_target()
    source_key = task_source.canonical.key  # the bundled mesh the source demonstration was recorded on
    variants = {
        "transferred": {k: np.asarray(v["canonical"]) for k, v in transferred.items()},
        "ground truth": {k: truth[k] for k in (spec.affording_point, spec.function_point)},
        "source (DemoGen)": dict(source_points),
    }
    diagonal = float(np.linalg.norm(mesh.extents))
    errors = {k: float(np.linalg.norm(variants["transferred"][k] - truth[k])) for k in variants["transferred"]}
    rows = []
    with GenerationSession(task, demos_of(source_dir)) as session:
        for variant in args["variants"]:
            out = storage / "benchmark_trajectories" / spec.key_prefix / variant.split()[0] / f"{asset.name}.parquet"
            summary = generate_for_mesh(task, session, asset.mesh_path, variants[variant], args["poses"],
                                        args["seed"], out, mesh_name=asset.name, check_keypoints=truth)
            rows.append({"task": task, "mesh": asset.name, "variant": variant, "simulated": True,
                         "summary": summary.to_json(episodes=True), "keypoint_error_m": errors,
                         "diagonal_m": diagonal, "transfer_s": transfer_s, "source_key": source_key})
            print(f"  {task} {asset.name} {variant}: {summary.successes}/{summary.attempts} "
                  f"{summary.failures_by_reason} {summary.seconds:.0f}s", file=sys.stderr, flush=True)
        if mesh_index < args["throughput_meshes"]:
            summary = generate_for_mesh(task, session, asset.mesh_path, variants["transferred"], args["poses"],
                                        args["seed"], None, mesh_name=asset.name, check_keypoints=truth,
                                        config=GenerationConfig(simulate=False))
            print(f"  {task} {asset.name} plan only: {summary.successes}/{summary.attempts} planned "
                  f"{summary.seconds:.0f}s", file=sys.stderr, flush=True)
            rows.append({"task": task, "mesh": asset.name, "variant": "transferred", "simulated": False,
                         "summary": summary.to_json(episodes=True), "keypoint_error_m": errors,
                         "diagonal_m": diagonal, "transfer_s": transfer_s, "source_key": source_key})
    return rows


def prepare(task: str, storage: Path) -> None:
    from affordgen_ops.trajectories.targets import ensure_task_source

    ensure_task_source(task, storage / "source_demos" / task)


def yield_table(rows: list[dict], tasks: list[str], variants: list[str]) -> str:
    lines = ["| task | source | target | " + " | ".join(f"yield, {v}" for v in variants)
             + " | failures (ik / planning / task / setup), transferred"
             + " | keypoint error, transferred (mm, % of diag.) |",
             "| --- | --- | --- | " + " | ".join("---" for _ in variants) + " | --- | --- |"]
    for task in tasks:
        # the source mesh the rows were measured from (rows from before it was recorded say "-")
        source = ", ".join(sorted({r.get("source_key") or "-" for r in rows if r["task"] == task}))
        cells = []
        for variant in variants:
            sel = [r["summary"] for r in rows if r["task"] == task and r["variant"] == variant and r["simulated"]]
            attempts = sum(s["attempts"] for s in sel)
            successes = sum(s["successes"] for s in sel)
            cells.append(f"{successes}/{attempts} = {successes / attempts:.0%}" if attempts else "-")
        sel = [r for r in rows if r["task"] == task and r["variant"] == "transferred" and r["simulated"]]
        fails = {k: sum(r["summary"]["failures_by_reason"].get(k, 0) for r in sel)
                 for k in ("ik", "planning", "task", "setup")}
        errs = [e for r in sel for e in r["keypoint_error_m"].values()]
        rel = [e / r["diagonal_m"] for r in sel for e in r["keypoint_error_m"].values()]
        err = f"{1000 * sum(errs) / len(errs):.1f} mm, {100 * sum(rel) / len(rel):.1f} %" if errs else "-"
        target = f"{TARGETS[task]:.0%}" if task in TARGETS else "-"  # shoe-organize: no generation target
        lines.append(f"| {task} | {source} | {target} | " + " | ".join(cells)
                     + f" | {fails['ik']} / {fails['planning']} / {fails['task']} / {fails['setup']} | {err} |")
    return "\n".join(lines)


def throughput_table(rows: list[dict], tasks: list[str]) -> str:
    """Trajectories per second of one single-threaded worker, with and without the simulator check.

    ``setup`` (the task's environment, and for a mesh the simulator has not seen, its convex
    decomposition: once per mesh, then cached) is shown apart, and the rate is given with it and
    without it (as with many poses per mesh). ``ik`` and ``transitions`` are parts of ``planning`` and
    overlap (a Cartesian transition solves IK), so they do not add up with it. ``other`` is the rest of
    the wall time: loading the mesh, the grasp's turn and slide axis, drawing poses, assembling rows.
    """
    lines = ["| task | mode | trajectories | traj/s/core | traj/s/core, setup excluded | s/traj | setup | planning "
             "| of it: ik | of it: transitions | fk | simulation | write | other |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for task in tasks:
        for simulated in (True, False):
            sel = [r["summary"] for r in rows if r["task"] == task and r["variant"] == "transferred"
                   and r["simulated"] == simulated]
            if not sel:
                continue
            n = sum(s["attempts"] for s in sel)
            seconds = sum(s["seconds"] for s in sel)
            parts = {k: sum(s["timings_s"].get(k, 0.0) for s in sel)
                     for k in ("setup_s", "planning_s", "ik_s", "transition_s", "fk_s", "simulation_s", "write_s")}
            parts["other_s"] = seconds - sum(parts[k] for k in ("setup_s", "planning_s", "fk_s", "simulation_s",
                                                                "write_s"))
            shares = " | ".join(f"{100 * v / seconds:.0f} %" for v in parts.values())
            mode = "plan + simulate" if simulated else "plan only"
            lines.append(f"| {task} | {mode} | {n} | {n / seconds:.3f} | {n / (seconds - parts['setup_s']):.3f} "
                         f"| {seconds / n:.1f} | {shares} |")
    return "\n".join(lines)


def merged_rows(runs: list[list[dict]]) -> list[dict]:
    """Rows of several runs, one per (task, mesh, variant, simulated): a later run's row replaces an earlier
    one's (a mesh re-measured after a fix counts once, as measured last); other meshes add up."""
    chosen: dict[tuple[str, str, str, bool], dict] = {}
    for rows in runs:
        for row in rows:
            chosen[(row["task"], row["mesh"], row["variant"], row["simulated"])] = row
    return list(chosen.values())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(IN_CATEGORY + CROSS_CATEGORY))
    parser.add_argument("--meshes", type=int, default=10)
    parser.add_argument("--mesh-offset", type=int, default=0,
                        help="start at this mesh index (generator seed 1000 + offset): add meshes to a run")
    parser.add_argument("--poses", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (one core each)")
    parser.add_argument("--throughput", type=int, default=0, metavar="MESHES",
                        help="also time a plan-only pass on the first MESHES meshes of each task")
    parser.add_argument("--storage", type=Path, default=Path("storage/benchmarks/generation"))
    parser.add_argument("--json", type=Path, help="write every row (with per-episode outcomes) here, "
                        "after every finished (task, mesh)")
    parser.add_argument("--report", type=Path, nargs="+", metavar="JSON",
                        help="print the tables of saved --json files (finished or cut short) and exit; a (task, "
                             "mesh, variant) measured in several files counts once, from the last")
    args = parser.parse_args()
    if args.report:
        rows = merged_rows([json.loads(path.read_text())["rows"] for path in args.report])
        tasks = [t for t in args.tasks if any(r["task"] == t for r in rows)]
        variants = [v for v in VARIANTS if any(r["variant"] == v for r in rows)]
        print(yield_table(rows, tasks, variants))
        print()
        print(throughput_table(rows, tasks))
        return 0

    from affordgen_ops.conventions import TASKS

    unknown = [t for t in args.tasks if t not in TASKS]
    if unknown:
        parser.error(f"unknown task(s): {', '.join(unknown)}")
    start = time.perf_counter()
    for task in args.tasks:  # sources first, in this process: the workers only read them
        prepare(task, args.storage)
    unit_args = {"storage": str(args.storage), "poses": args.poses, "seed": args.seed, "variants": args.variants,
                 "throughput_meshes": args.throughput}
    units = [(t, i) for t in args.tasks for i in range(args.mesh_offset, args.mesh_offset + args.meshes)]
    rows: list[dict] = []

    def keep(result: list[dict]) -> None:
        """Every finished unit is saved at once: a run cut short still leaves what it measured."""
        rows.extend(result)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows,
                                             "complete": False}, indent=1))

    if args.jobs > 1:
        # spawned, not forked: the parent may have run the simulator or torch (recording a source
        # demonstration), and a fork of a process with those threads deadlocks in the child
        with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            for result in pool.map(run_unit, *zip(*units, strict=True), [unit_args] * len(units)):
                keep(result)
    else:
        for task, i in units:
            keep(run_unit(task, i, unit_args))
    wall = time.perf_counter() - start
    print(f"\n### Yield: {args.meshes} generated meshes x {args.poses} poses per task, seed {args.seed}\n")
    print(yield_table(rows, args.tasks, args.variants))
    if args.throughput:
        print(f"\n### Throughput: {args.throughput} meshes x {args.poses} poses per task, one core per worker\n")
        print(throughput_table(rows, args.tasks))
    print(f"\nwall time {wall / 60:.1f} min with {args.jobs} worker(s)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows,
                                         "complete": True, "wall_s": wall}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
