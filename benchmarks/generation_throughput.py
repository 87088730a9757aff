"""Simulation-checked generation throughput with and without the speed-ups, as one markdown table.

For each task, the same generated meshes (``meshes.generators.generate`` at seeds 1000, 1001, ..., the
yield benchmark's; never the bundled source mesh) and the same poses are generated twice, planned with
the generator's keypoints and every trajectory run in the simulator: "before" and "after". "after" is
the library as it is, with its defaults. "before" is, by default, its earlier code path
(``GenerationConfig(fast=False)``: the recorder's pairwise contact queries, ManiSkill's controllers step
by step, no ``gc.freeze``, and ``PlanConfig(rest_from_path=False)``, the earlier settling rule); with
``--before-rev REV`` it is the library *at that git revision* with its own defaults (a worktree of it,
in ``storage``), e.g. the commit before a change. Each (task, mode) runs in a fresh single-threaded
process (``gc.freeze`` is process-wide; a revision's library must be imported alone), before and after
side by side when ``--jobs 2``, so the machine's load hits both alike. The table says whether every
episode succeeded or failed alike, and the steps each attempt simulated (the settling rule changes them).

The rate is attempts per second of one core: over the process's CPU time (``time.process_time``; on a
machine shared with other jobs the wall time mostly measures their load) and, beside it, over the wall
time, with the task's environment already built (``setup_s`` shown apart: the environment, once per
process; the meshes' convex decompositions are made before timing starts). ``--profile`` writes a
cProfile of each "after" run next to ``--json``.

    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/generation_throughput.py --meshes 2 --poses 3 --jobs 2
    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/generation_throughput.py --meshes 2 --poses 5 --jobs 2 \
        --before-rev 765997b
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

SINGLE_OBJECT = ("teapot-pour", "mug-hang", "knife-cut")
MESH_SEED0 = 1000  #: the yield benchmark's mesh seeds
MODES = ("before", "after")


def _assets(category: str, count: int, offset: int, storage: Path) -> list:
    from affordgen_ops.sim.assets import generated_assets

    return generated_assets(category, offset + count, storage / "benchmark_meshes", MESH_SEED0)[offset:]


def before_tree(rev: str, storage: Path) -> Path:
    """A worktree of the repository at ``rev`` under ``storage`` (made once, kept: its library is read-only)."""
    repo = Path(__file__).resolve().parents[1]
    commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "--verify", f"{rev}^{{commit}}"], check=True,
                            capture_output=True, text=True).stdout.strip()
    tree = (storage / "revisions" / commit).resolve()
    if not (tree / "affordgen_ops").is_dir():
        tree.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", "--force", str(tree), commit],
                       check=True, capture_output=True)
    return tree


def run_unit(task: str, mode: str, args: dict) -> dict:
    """Every mesh of ``task`` in one mode, in this (fresh) process: per-mesh summaries and the wall time."""
    revision = args.get("before_tree") if mode == "before" else None
    if revision:  # this process imports the library from the revision's worktree, before anything imports it
        sys.path.insert(0, revision)  # ... with this checkout's caches (the decompositions, by content)
        os.environ.setdefault("AFFORDGEN_CACHE", str(Path(__file__).resolve().parents[1] / ".cache" / "affordgen"))
        for name in [m for m in sys.modules if m.split(".")[0] == "affordgen_ops"]:
            del sys.modules[name]  # the environment's start-up hook (runtime_env) imported this checkout's
    import numpy as np
    import torch

    from affordgen_ops.conventions import TASKS
    from affordgen_ops.trajectories.generate import GenerationConfig, GenerationSession, demos_of, generate_for_mesh

    torch.set_num_threads(1)
    spec = TASKS[task]
    storage = Path(args["storage"])
    fast = mode == "after" or bool(revision)
    if fast:
        config = GenerationConfig()
    else:
        from affordgen_ops.trajectories.plan import PlanConfig

        config = GenerationConfig(fast=False, plan=PlanConfig(rest_from_path=False))
    profiler = None
    if fast and args.get("profile"):
        import cProfile

        profiler = cProfile.Profile()
    meshes = []
    with GenerationSession(task, demos_of(storage / "source_demos" / task), fast=fast) as session:
        for k, asset in enumerate(_assets(spec.category, args["meshes"], args["mesh_offset"], storage)):
            truth = {key: np.asarray(v) for key, v in asset.keypoints.items()}
            points = {key: truth[key] for key in (spec.affording_point, spec.function_point)}
            if k == 0:  # the environment is built on first use: setup, kept out of the rate
                t0 = time.perf_counter()
                session.use(asset)
                setup = time.perf_counter() - t0
            if profiler is not None:
                profiler.enable()
            t0, c0 = time.perf_counter(), time.process_time()
            summary = generate_for_mesh(task, session, asset.mesh_path, points, args["poses"], args["seed"], None,
                                        mesh_name=asset.name, config=config, check_keypoints=truth)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            if profiler is not None:
                profiler.disable()
            meshes.append({"mesh": asset.name, "wall_s": wall, "cpu_s": cpu,
                           "summary": summary.to_json(episodes=True)})
            print(f"  {task} {mode} {asset.name}: {summary.successes}/{summary.attempts} {wall:.1f} s wall, "
                  f"{cpu:.1f} s CPU", file=sys.stderr, flush=True)
    if profiler is not None and args.get("json"):
        profiler.dump_stats(str(Path(args["json"]).with_name(f"{task}_after.prof")))
    import affordgen_ops

    return {"task": task, "mode": mode, "setup_s": setup, "meshes": meshes,
            "library": str(Path(affordgen_ops.__file__).parent)}


def _outcomes(unit: dict) -> list[tuple]:
    return [(m["mesh"], e["episode"], e["success"], e["failure_reason"])
            for m in unit["meshes"] for e in m["summary"]["episodes"]]


def _steps(unit: dict) -> float:
    episodes = [e for m in unit["meshes"] for e in m["summary"]["episodes"]]
    return sum(e["steps"] for e in episodes) / max(1, len(episodes))


def table(units: list[dict], tasks: list[str]) -> str:
    lines = ["| task | trajectories | traj/s/core before | traj/s/core after | speed-up | traj/s wall before / after "
             "| yield before | yield after | same outcomes | steps/attempt before / after "
             "| s/traj after (wall): simulation / planning / rest | env setup s before / after |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for task in tasks:
        by = {u["mode"]: u for u in units if u["task"] == task}
        if set(by) != set(MODES):
            continue
        rate, wall_rate, yields = {}, {}, {}
        for mode, unit in by.items():
            n = sum(m["summary"]["attempts"] for m in unit["meshes"])
            wall = sum(m["wall_s"] for m in unit["meshes"])
            cpu = sum(m.get("cpu_s", m["wall_s"]) for m in unit["meshes"])
            ok = sum(m["summary"]["successes"] for m in unit["meshes"])
            rate[mode], wall_rate[mode], yields[mode] = n / cpu, n / wall, f"{ok}/{n} = {ok / n:.0%}"
        after = by["after"]
        n = sum(m["summary"]["attempts"] for m in after["meshes"])
        sim = sum(m["summary"]["timings_s"].get("simulation_s", 0.0) for m in after["meshes"]) / n
        plan = sum(m["summary"]["timings_s"].get("planning_s", 0.0) for m in after["meshes"]) / n
        rest = sum(m["wall_s"] for m in after["meshes"]) / n - sim - plan
        pairs = list(zip(_outcomes(by["before"]), _outcomes(after), strict=False))
        alike = sum(a == b for a, b in pairs)
        same = "yes" if alike == len(pairs) == n else f"{alike}/{n}"
        lines.append(f"| {task} | {n} | {rate['before']:.3f} | {rate['after']:.3f} | "
                     f"{rate['after'] / rate['before']:.2f}x | {wall_rate['before']:.3f} / {wall_rate['after']:.3f} | "
                     f"{yields['before']} | {yields['after']} | {same} | "
                     f"{_steps(by['before']):.0f} / {_steps(after):.0f} | "
                     f"{sim:.2f} / {plan:.2f} / {rest:.2f} | {by['before']['setup_s']:.1f} / {after['setup_s']:.1f} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(SINGLE_OBJECT))
    parser.add_argument("--meshes", type=int, default=2)
    parser.add_argument("--mesh-offset", type=int, default=0, help="start at mesh seed 1000 + offset")
    parser.add_argument("--poses", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (one core each)")
    parser.add_argument("--storage", type=Path, default=Path("storage/benchmarks/generation"))
    parser.add_argument("--json", type=Path, help="write every unit's summaries here")
    parser.add_argument("--profile", action="store_true", help="cProfile each 'after' run (next to --json)")
    parser.add_argument("--before-rev", metavar="REV",
                        help="'before' is the library at this git revision (a worktree under --storage), "
                             "not the current one's earlier code path")
    parser.add_argument("--report", type=Path, help="print the table of a saved --json file and exit")
    args = parser.parse_args()
    if args.report:
        data = json.loads(args.report.read_text())
        print(table(data["units"], [t for t in args.tasks if any(u["task"] == t for u in data["units"])]))
        return 0

    from affordgen_ops.conventions import TASKS
    from affordgen_ops.sim.convex import convex_parts
    from affordgen_ops.trajectories.targets import ensure_task_source

    unknown = [t for t in args.tasks if t not in TASKS]
    if unknown:
        parser.error(f"unknown task(s): {', '.join(unknown)}")
    start = time.perf_counter()
    for task in args.tasks:  # sources and the meshes' hulls first, untimed: the workers only read them
        ensure_task_source(task, args.storage / "source_demos" / task)
        for asset in _assets(TASKS[task].category, args.meshes, args.mesh_offset, args.storage):
            convex_parts(asset.mesh_path, asset.decomposition)
    unit_args = {"storage": str(args.storage), "meshes": args.meshes, "mesh_offset": args.mesh_offset,
                 "poses": args.poses, "seed": args.seed, "profile": args.profile,
                 "json": str(args.json) if args.json else None,
                 "before_tree": str(before_tree(args.before_rev, args.storage)) if args.before_rev else None}
    units = [(task, mode) for task in args.tasks for mode in MODES]
    # one fresh process per unit (gc.freeze is process-wide), spawned: the parent has run the simulator
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(args.jobs, mp_context=context, max_tasks_per_child=1) as pool:
        results = list(pool.map(run_unit, *zip(*units, strict=True), [unit_args] * len(units)))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "units": results},
                                        indent=1))
    print(table(results, args.tasks))
    print(f"\n{time.perf_counter() - start:.0f} s in all", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
