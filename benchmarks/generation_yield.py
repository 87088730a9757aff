"""Simulation-checked yield and throughput of demonstration generation, as markdown tables.

What a user gets on meshes nobody tuned for (issue 17). For each task the targets are, per **seed range**
(``SEED_RANGES``, fixed here before any tuning, disjoint, never tuned on together):

- ``A``: generator seeds 1000, 1001, ... (the benchmark's meshes since the start; the range changes are
  decided on);
- ``B``: generator seeds 4000, ...; ``C``: generator seeds 6000, ... (held out: checked, never tuned on);

(``meshes.generators.generate`` at those seeds, canonical frame, true keypoints; never the bundled source
mesh nor the protocol's unseen mugs, generator seed 7001), and with ``--real`` the task's **real meshes**
of ``data/real_meshes`` (``REAL_MESHES``), canonicalised as ``affordgen generate`` does. Each mesh is tried
at the same ``--poses`` poses (``poses.sample_poses``, seeded by ``--seed`` and the mesh) with up to three
sets of points:

- ``transferred``: the task source's points carried onto the mesh by ``correspondence.transfer_keypoints``
  (the real pipeline);
- ``ground truth``: the generator's keypoints (so keypoint error and generation error can be told apart);
- ``source (DemoGen)``: the source's own points, i.e. the untransferred source trajectory replayed at the
  same poses, only moved with the object and the goal (the DemoGen-style baseline).

Every trajectory is run in the simulator. Success is the **physical** verdict (``sim.success.physical_*``);
the **keypoint** verdict is reported beside it, reading the mesh's ground truth (a generated mesh's
generator keypoints; a real mesh's sidecar where it has one, else the transferred points, marked ``*``).
The tables: yield per task and range, then one row per mesh (a mesh at 0/N shows). ``--retry-poses K``
gives a mesh without a success up to K further poses (``trajectories.retry``: "no mesh left behind"),
reported apart from the yield. The task's source (``<storage>/source_demos/<task>``) is prepared from the
bundled library and its demonstrations recorded with the expert when missing. ``--throughput`` adds a
plan-only pass (no simulator) on the first meshes and reports trajectories per second per core.

    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/generation_yield.py --real --retry-poses 3 \\
        --jobs 2 --json storage/benchmarks/generation/yield.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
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
#: Generator seed ranges, fixed before any tuning (issue 17): each range's meshes are its first seed on
#: (a refused seed is skipped, at most ten tries per mesh, so ``--meshes 10`` stays below first + 100).
#: Disjoint from each other, from the correspondence benchmark's seeds (1-150), from
#: verdict_agreement's (3000-3001) and from the protocol's unseen mugs (generator seed 7001).
SEED_RANGES = {"A": 1000, "B": 4000, "C": 6000}
#: The range generation changes are decided on; the others only check them.
TUNING_RANGE = "A"
REAL_DIR = Path(__file__).resolve().parents[1] / "data" / "real_meshes"
#: The real meshes of each task's category (data/real_meshes, provenance in its README).
REAL_MESHES = {"teapot-pour": ("teapot_utah",), "mug-hang": ("mug_a", "mug_b", "mug_c"),
               "knife-cut": ("knife_a", "knife_b"), "mug-pour": ("mug_a", "mug_b", "mug_c"),
               "saw-cut": (), "handbag-hang": (), "shoe-organize": ()}


def _single_thread() -> None:
    """One core per worker: the figures are per core."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def _meshes(category: str, count: int, out_dir: Path, first_seed: int = MESH_SEED0) -> list:
    """``count`` generated meshes (canonical frame, true keypoints) of ``category``, written to ``out_dir``."""
    from affordgen_ops.sim.assets import generated_assets

    return generated_assets(category, count, out_dir, first_seed)


@dataclass(frozen=True)
class Target:
    """One mesh of a run: where its canonical file is, its ground truth (None: none known), its group."""

    name: str
    group: str  #: a seed range's name, or "real"
    mesh_path: Path
    truth: dict | None


def _target(task: str, group: str, index: int, storage: Path) -> Target:
    """The ``index``-th mesh of ``group`` for ``task``: a generated mesh of a seed range, or a real mesh
    canonicalised as ``affordgen generate`` does (its sidecar's keypoints, if any, are its ground truth)."""
    import numpy as np

    from affordgen_ops.conventions import TASKS
    from affordgen_ops.sidecar import read_sidecar_for, transform_points
    from affordgen_ops.trajectories.targets import canonical_target

    spec = TASKS[task]
    if group != "real":
        asset = _meshes(spec.category, index + 1, storage / "benchmark_meshes", SEED_RANGES[group])[index]
        return Target(asset.name, group, asset.mesh_path, {k: np.asarray(v) for k, v in asset.keypoints.items()})
    name = REAL_MESHES[task][index]
    raw = REAL_DIR / f"{name}.obj"
    out = storage / "real_meshes" / spec.category / name
    mesh_path = out / "mesh.obj"
    record = out / "raw_to_canonical.json"
    if not (mesh_path.exists() and record.exists()):  # canonicalised once: its hulls are cached beside it
        target = canonical_target(raw, spec.category, out)
        record.write_text(json.dumps(np.asarray(target.raw_to_canonical).tolist()))
    transform = np.asarray(json.loads(record.read_text()), dtype=float)
    sidecar = read_sidecar_for(raw)
    truth = None
    if sidecar is not None and sidecar.keypoints:
        truth = {k: transform_points(transform, np.asarray(v)[None])[0] for k, v in sidecar.keypoints.items()}
    return Target(f"real_{name}", group, mesh_path, truth)


def run_unit(task: str, group: str, mesh_index: int, args: dict) -> list[dict]:
    """Every variant of one (task, mesh); a mesh that cannot be set up at all (its hulls do not cook, its
    points cannot be found) counts every one of its poses as a failure, reason ``setup``."""
    import traceback

    try:
        return _run_unit(task, group, mesh_index, args)
    except Exception as exc:  # one bad mesh must not end the benchmark: it is counted, with its reason
        print(f"  {task} {group} mesh {mesh_index}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        traceback.print_exc()
        failures = {"ik": 0, "planning": 0, "task": 0, "setup": args["poses"]}
        summary = {"attempts": args["poses"], "successes": 0, "failures_by_reason": failures, "seconds": 0.0,
                   "timings_s": {}, "keypoint_successes": 0, "error": f"{type(exc).__name__}: {exc}"}
        return [{"task": task, "group": group, "mesh": f"{group}#{mesh_index}", "variant": v, "simulated": True,
                 "summary": summary, "keypoint_error_m": {}, "diagonal_m": 1.0, "transfer_s": 0.0,
                 "confidence": {}} for v in args["variants"]]


def _run_unit(task: str, group: str, mesh_index: int, args: dict) -> list[dict]:
    import numpy as np

    from affordgen_ops.conventions import TASKS
    from affordgen_ops.meshes.io import load_mesh
    from affordgen_ops.task_source import read_task_source
    from affordgen_ops.trajectories.generate import GenerationConfig, GenerationSession, demos_of, generate_for_mesh
    from affordgen_ops.trajectories.plan import PlanConfig
    from affordgen_ops.trajectories.targets import transferred_keypoints

    _single_thread()
    spec = TASKS[task]
    storage = Path(args["storage"])
    source_dir = storage / "source_demos" / task
    target = _target(task, group, mesh_index, storage)
    mesh = load_mesh(target.mesh_path)
    t0 = time.perf_counter()
    transferred = transferred_keypoints(task, source_dir, mesh)
    transfer_s = time.perf_counter() - t0
    task_source = read_task_source(source_dir)
    source_points = task_source.keypoints_for_target()
    source_key = task_source.canonical.key  # the bundled mesh the source demonstration was recorded on
    names = (spec.affording_point, spec.function_point)
    variants = {
        "transferred": {k: np.asarray(v["canonical"]) for k, v in transferred.items()},
        "source (DemoGen)": dict(source_points),
    }
    truth = target.truth
    if truth is not None:
        variants["ground truth"] = {k: truth[k] for k in names}
    diagonal = float(np.linalg.norm(mesh.extents))
    errors = {k: float(np.linalg.norm(variants["transferred"][k] - truth[k])) for k in names} if truth else {}
    confidence = {k: float(v["confidence"]) for k, v in transferred.items()}
    # the keypoint verdict reads the truth; without one (a real mesh without sidecar), the planned points
    check = {k: truth[k] for k in names} if truth else None
    common = {"task": task, "group": group, "mesh": target.name, "keypoint_error_m": errors, "diagonal_m": diagonal,
              "transfer_s": transfer_s, "source_key": source_key, "confidence": confidence,
              "keypoint_truth": truth is not None}
    config = GenerationConfig(plan=PlanConfig(regrasp=args.get("regrasp", True)))
    rows = []
    with GenerationSession(task, demos_of(source_dir)) as session:
        for variant in args["variants"]:
            if variant not in variants:
                continue  # ground truth on a mesh without one
            out = storage / "benchmark_trajectories" / spec.key_prefix / variant.split()[0] / f"{target.name}.parquet"
            summary = generate_for_mesh(task, session, target.mesh_path, variants[variant], args["poses"],
                                        args["seed"], out, mesh_name=target.name, check_keypoints=check,
                                        config=config)
            row = {**common, "variant": variant, "simulated": True, "summary": summary.to_json(episodes=True)}
            if args["retry_poses"] and variant == "transferred" and summary.successes == 0:
                from affordgen_ops.trajectories.retry import retry_other_poses

                rescue = retry_other_poses(task, session, target.mesh_path, variants[variant], args["seed"],
                                           args["retry_poses"], mesh_name=target.name, check_keypoints=check,
                                           config=config, earlier=row["summary"]["episodes"])
                row["retry"] = rescue.to_json()
            rows.append(row)
            print(f"  {task} {target.name} {variant}: {summary.successes}/{summary.attempts} "
                  f"(keypoint {row['summary']['keypoint_successes']}) {summary.failures_by_reason} "
                  f"{summary.seconds:.0f}s", file=sys.stderr, flush=True)
        if group == TUNING_RANGE and mesh_index < args["throughput_meshes"]:
            summary = generate_for_mesh(task, session, target.mesh_path, variants["transferred"], args["poses"],
                                        args["seed"], None, mesh_name=target.name, check_keypoints=check,
                                        config=GenerationConfig(simulate=False))
            print(f"  {task} {target.name} plan only: {summary.successes}/{summary.attempts} planned "
                  f"{summary.seconds:.0f}s", file=sys.stderr, flush=True)
            rows.append({**common, "variant": "transferred", "simulated": False,
                         "summary": summary.to_json(episodes=True)})
    return rows


def prepare(task: str, storage: Path) -> None:
    from affordgen_ops.trajectories.targets import ensure_task_source

    ensure_task_source(task, storage / "source_demos" / task)


def _group_of(row: dict) -> str:
    """A row's seed range or "real" (rows saved before ranges existed are range A's meshes)."""
    return row.get("group", TUNING_RANGE)


def _frac(n: int, d: int) -> str:
    return f"{n}/{d} = {n / d:.0%}" if d else "-"


def yield_table(rows: list[dict], tasks: list[str], variants: list[str], groups: list[str] | None = None) -> str:
    """Per task and group (seed range, real meshes): the physical yield of each variant, the keypoint
    verdict's beside the transferred one, failures and keypoint error."""
    groups = groups or sorted({_group_of(r) for r in rows}, key=lambda g: (g == "real", g))
    lines = ["| task | meshes | source | target | " + " | ".join(f"physical, {v}" for v in variants)
             + " | keypoint verdict, transferred | meshes below 2/5 (at 0) "
             + "| failures (ik / planning / task / setup), transferred"
             + " | keypoint error, transferred (mm, % of diag.) |",
             "| --- | --- | --- | --- | " + " | ".join("---" for _ in variants) + " | --- | --- | --- | --- |"]
    for task in tasks:
        for group in groups:
            mine = [r for r in rows if r["task"] == task and _group_of(r) == group and r["simulated"]]
            if not mine:
                continue
            source = ", ".join(sorted({r.get("source_key") or "-" for r in mine}))
            cells = []
            for variant in variants:
                sel = [r["summary"] for r in mine if r["variant"] == variant]
                cells.append(_frac(sum(s["successes"] for s in sel), sum(s["attempts"] for s in sel)))
            sel = [r for r in mine if r["variant"] == "transferred"]
            attempts = sum(r["summary"]["attempts"] for r in sel)
            kp = _frac(sum(r["summary"].get("keypoint_successes", 0) for r in sel), attempts)
            if sel and not all(r.get("keypoint_truth", True) for r in sel):
                kp += " *"
            low = sum(1 for r in sel if r["summary"]["successes"] < 0.4 * r["summary"]["attempts"])
            zero = sum(1 for r in sel if r["summary"]["successes"] == 0)
            fails = {k: sum(r["summary"]["failures_by_reason"].get(k, 0) for r in sel)
                     for k in ("ik", "planning", "task", "setup")}
            errs = [e for r in sel for e in r["keypoint_error_m"].values()]
            rel = [e / r["diagonal_m"] for r in sel for e in r["keypoint_error_m"].values()]
            err = f"{1000 * sum(errs) / len(errs):.1f} mm, {100 * sum(rel) / len(rel):.1f} %" if errs else "-"
            target = f"{TARGETS[task]:.0%}" if task in TARGETS else "-"  # shoe-organize: no generation target
            if group == "real":
                target = "50%" if task == "mug-hang" else "-"  # issue 17's target is on the real mugs
            label = "real" if group == "real" else f"{group} ({SEED_RANGES.get(group, '?')}+)"
            lines.append(f"| {task} | {label}: {len(sel)} | {source} | {target} | " + " | ".join(cells)
                         + f" | {kp} | {low} ({zero}) | {fails['ik']} / {fails['planning']} / {fails['task']} / "
                         f"{fails['setup']} | {err} |")
    return "\n".join(lines)


def _failure_modes(summary: dict) -> str:
    """The failures of one mesh's attempts, grouped by their detail: ``2x task: unmet: liquid_in_cup``."""
    counts: dict[str, int] = {}
    for e in summary.get("episodes", []):
        if not e.get("success"):
            key = f"{e.get('failure_reason') or '?'}: {(e.get('failure_detail') or '')[:70]}"
            counts[key] = counts.get(key, 0) + 1
    if not counts and summary.get("error"):
        return f"setup: {summary['error'][:80]}"
    return "; ".join(f"{n}x {k}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def mesh_table(rows: list[dict], tasks: list[str]) -> str:
    """One row per (task, mesh), transferred points: physical and keypoint verdicts, the lowest transfer
    confidence, the keypoint error, the failures, and a retry's outcome where one ran."""
    lines = ["| task | group | mesh | physical | keypoint | min. confidence | keypoint error (mm) | retry | failures |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    order = {g: i for i, g in enumerate([*SEED_RANGES, "real"])}
    for task in tasks:
        sel = [r for r in rows if r["task"] == task and r["variant"] == "transferred" and r["simulated"]]
        for r in sorted(sel, key=lambda r: (order.get(_group_of(r), 99), r["mesh"])):
            s = r["summary"]
            kp = f"{s.get('keypoint_successes', 0)}/{s['attempts']}" + ("" if r.get("keypoint_truth", True) else " *")
            conf = f"{min(r['confidence'].values()):.2f}" if r.get("confidence") else "-"
            err = " / ".join(f"{1000 * e:.0f}" for e in r["keypoint_error_m"].values()) or "-"
            retry = "-"
            if r.get("retry"):
                rt = r["retry"]
                retry = f"{rt['successes']}/{rt['attempts']}" + (f" ({rt['why']})" if rt.get("why") else "")
            lines.append(f"| {task} | {_group_of(r)} | {r['mesh']} | {s['successes']}/{s['attempts']} | {kp} "
                         f"| {conf} | {err} | {retry} | {_failure_modes(s) or '-'} |")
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
    chosen: dict[tuple[str, str, str, str, bool], dict] = {}
    for rows in runs:
        for row in rows:
            chosen[(row["task"], _group_of(row), row["mesh"], row["variant"], row["simulated"])] = row
    return list(chosen.values())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(IN_CATEGORY))
    parser.add_argument("--ranges", nargs="*", default=list(SEED_RANGES), choices=list(SEED_RANGES),
                        help="generator seed ranges (SEED_RANGES), each reported apart; none: real meshes only")
    parser.add_argument("--meshes", type=int, default=4, help="meshes per range and task (default 4)")
    parser.add_argument("--mesh-offset", type=int, default=0,
                        help="start at this mesh index of each range: add meshes to a run")
    parser.add_argument("--real", action="store_true", help="also the task's real meshes (data/real_meshes)")
    parser.add_argument("--poses", type=int, default=5, help="poses per mesh (default 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="+", default=["transferred"], choices=VARIANTS)
    parser.add_argument("--retry-poses", type=int, default=0, metavar="K",
                        help="a mesh without a success gets up to K further poses (reported apart, not in the yield)")
    parser.add_argument("--no-regrasp", dest="regrasp", action="store_false",
                        help="one run per pose: no other grasps tried where the replayed one fails "
                             "(trajectories.regrasp; the pipeline tries them)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (one core each)")
    parser.add_argument("--throughput", type=int, default=0, metavar="MESHES",
                        help="also time a plan-only pass on the first MESHES meshes of range A of each task")
    parser.add_argument("--storage", type=Path, default=Path("storage/benchmarks/generation"))
    parser.add_argument("--json", type=Path, help="write every row (with per-episode outcomes) here, "
                        "after every finished (task, mesh)")
    parser.add_argument("--report", type=Path, nargs="+", metavar="JSON",
                        help="print the tables of saved --json files (finished or cut short) and exit; a (task, "
                             "group, mesh, variant) measured in several files counts once, from the last")
    args = parser.parse_args()
    if args.report:
        rows = merged_rows([json.loads(path.read_text())["rows"] for path in args.report])
        tasks = [t for t in dict.fromkeys([*args.tasks, *(r["task"] for r in rows)]) if any(r["task"] == t
                                                                                           for r in rows)]
        variants = [v for v in VARIANTS if any(r["variant"] == v for r in rows)]
        print_tables(rows, tasks, variants, throughput=True)
        return 0

    from affordgen_ops.conventions import TASKS

    unknown = [t for t in args.tasks if t not in TASKS]
    if unknown:
        parser.error(f"unknown task(s): {', '.join(unknown)}")
    start = time.perf_counter()
    for task in args.tasks:  # sources first, in this process: the workers only read them
        prepare(task, args.storage)
    unit_args = {"storage": str(args.storage), "poses": args.poses, "seed": args.seed, "variants": args.variants,
                 "throughput_meshes": args.throughput, "retry_poses": args.retry_poses,
                 "regrasp": args.regrasp}
    units = [(t, g, i) for g in args.ranges for t in args.tasks
             for i in range(args.mesh_offset, args.mesh_offset + args.meshes)]
    if args.real:
        units += [(t, "real", i) for t in args.tasks for i in range(len(REAL_MESHES.get(t, ())))]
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
            futures = [pool.submit(run_unit, *unit, unit_args) for unit in units]
            for future in as_completed(futures):
                keep(future.result())
    else:
        for unit in units:
            keep(run_unit(*unit, unit_args))
    wall = time.perf_counter() - start
    print(f"\n### Yield: {args.meshes} generated meshes per range x {args.poses} poses per task, seed {args.seed}"
          f"{', and the real meshes' if args.real else ''}\n")
    print_tables(rows, args.tasks, args.variants, throughput=bool(args.throughput))
    print(f"\nwall time {wall / 60:.1f} min with {args.jobs} worker(s)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows,
                                         "complete": True, "wall_s": wall}, indent=1))
    return 0


def print_tables(rows: list[dict], tasks: list[str], variants: list[str], throughput: bool) -> None:
    """The yield per task and group, the per-mesh table, and (when timed) the throughput table."""
    print(yield_table(rows, tasks, variants))
    print("\n`*`: no ground truth for this real mesh (no sidecar): its keypoint verdict reads the transferred points."
          "\n\n### Per mesh (transferred points; physical decides)\n")
    print(mesh_table(rows, tasks))
    if throughput and any(not r["simulated"] for r in rows):
        print("\n### Throughput, one core per worker\n")
        print(throughput_table(rows, tasks))


if __name__ == "__main__":
    raise SystemExit(main())
