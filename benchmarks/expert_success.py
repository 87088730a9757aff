"""Success rate of the scripted experts on each task's source mesh, over random initial poses.

    source scripts/env.sh
    .venv/bin/python benchmarks/expert_success.py --episodes 50 [--tasks teapot-pour mug-hang] [--jobs 2]

Episode k of a task uses seed k: the environment samples the object's initial pose within the
paper's range for that seed, and the scene is rebuilt for every episode, so each row is
reproducible on its own. Prints a markdown table (target: 90% for teapot pouring, mug hanging and
knife cutting, 70% for shoe organizing; the cross-category tasks have none) and, with --json, the
per-episode outcomes.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from affordgen_ops.conventions import TASKS

TARGETS = {"teapot-pour": 0.9, "mug-hang": 0.9, "knife-cut": 0.9, "shoe-organize": 0.7}


def run_chunk(task: str, seeds: list[int]) -> list[dict]:
    from affordgen_ops.experts import run_episode
    from affordgen_ops.sim import make_env

    env = make_env(task)
    out = []
    try:
        for seed in seeds:
            start = time.perf_counter()
            result = run_episode(env, seed)
            out.append(
                {
                    "task": task,
                    "seed": seed,
                    "success": bool(result.success),
                    "steps": result.steps,
                    "failure": result.failure,
                    "wall_s": round(time.perf_counter() - start, 2),
                }
            )
            print(
                f"  {task} seed {seed}: {'ok' if result.success else 'FAIL ' + result.failure}",
                file=sys.stderr,
                flush=True,
            )
    finally:
        env.close()
    return out


def reason(failure: str) -> str:
    """A failure message without its numbers, to count alike failures together."""
    return failure.split(" at [")[0].split(" for TCP")[0][:70]


def table(rows: list[dict], episodes: int) -> str:
    by_task = collections.defaultdict(list)
    for r in rows:
        by_task[r["task"]].append(r)
    lines = [
        "| task | episodes | successes | success rate | target | mean steps | mean wall s | most common failure |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for task in TASKS:
        if task not in by_task:
            continue
        rs = by_task[task]
        ok = sum(r["success"] for r in rs)
        fails = collections.Counter(reason(r["failure"]) for r in rs if not r["success"])
        common = f"{fails.most_common(1)[0][0]} ({fails.most_common(1)[0][1]})" if fails else ""
        target = f"{TARGETS[task]:.0%}" if task in TARGETS else "-"
        lines.append(
            f"| {task} | {len(rs)} | {ok} | {ok / len(rs):.0%} | {target} | "
            f"{sum(r['steps'] for r in rs) / len(rs):.0f} | {sum(r['wall_s'] for r in rs) / len(rs):.1f} | {common} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (each runs its own simulator)")
    parser.add_argument("--json", type=Path, help="also write the per-episode outcomes here")
    args = parser.parse_args(argv)

    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    chunks = [(task, seeds[i :: args.jobs]) for task in args.tasks for i in range(args.jobs) if seeds[i :: args.jobs]]
    start = time.perf_counter()
    if args.jobs == 1:
        rows = [r for task, s in chunks for r in run_chunk(task, s)]
    else:
        import multiprocessing

        with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            rows = [r for part in pool.map(run_chunk, *zip(*chunks, strict=True)) for r in part]
    rows.sort(key=lambda r: (list(TASKS).index(r["task"]), r["seed"]))
    print(table(rows, args.episodes))
    print(
        f"\n{len(rows)} episodes in {time.perf_counter() - start:.0f} s "
        f"(`benchmarks/expert_success.py --episodes {args.episodes}`, seeds {seeds[0]}..{seeds[-1]})"
    )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
