"""A new mesh's fixed cost in generation (``timings_s.setup_s``), before and after, as one markdown table.

For each category, generated meshes the simulator has never seen (``meshes.generators.generate`` at
seeds 1000, ... -- the yield benchmark's mesh seeds, never an evaluation mesh) are written to a fresh
folder and put into the category's task environment by a fresh ``GenerationSession``, each in a fresh
single-threaded process, with an empty collision cache, as ``affordgen generate`` does for a new mesh:

- ``before``: the earlier decomposition settings (``convex.LEGACY_DECOMPOSITION``: CoACD at resolution
  2000, 150 iterations, on the full mesh);
- ``after``: the category's default now (``convex.default_decomposition``: for a mug and a handbag the
  fast settings -- the mesh simplified to 1500 triangles, CoACD at resolution 500, 30 iterations --, for a
  teapot its own -- 1500 triangles, resolution 2000, 30 iterations, a mesh of a few parts decomposed part by
  part (``convex.TEAPOT_DECOMPOSITION``) --,
  for the others still the earlier ones; ``AFFORDGEN_DECOMPOSITION=fast`` gives every category the fast
  ones); the table's "settings after" names them;
- ``after, cached``: the same mesh bytes in another folder (another ``--out``), same collision cache:
  the decomposition is read, not made.

``setup_s`` is what ``GenerationSession.use`` takes: the task's environment (built once per process,
2-5 s) and the mesh's hulls; wall time, and in brackets the process's CPU time (on a machine shared with
other jobs, the wall time mostly measures their load; CoACD and the build run on one thread).
``before`` and ``after`` of one mesh run side by side (``--jobs 2``), so the machine's load hits both
alike. The hole check measures, for a mug's handle and a bag's loop, the
free distance from the ``handle_hole`` keypoint to the nearest hull against the mesh's own (a hole a
hull fills reads as "filled").

``--real`` measures the category's real meshes (``data/real_meshes``, canonicalised into the fresh folder
as ``affordgen generate`` does, the yield benchmark's ``REAL_MESHES``) instead of generated ones: objects
nobody here made, open and in several pieces, as a user's library is.

    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/mesh_setup_cost.py --meshes 2 --jobs 2
    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/mesh_setup_cost.py --real --categories teapot mug --jobs 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where it runs: the collision cache's variable is set first
    from affordgen_ops.sim.convex import DecompositionConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

TASK_OF = {"mug": "mug-hang", "handbag": "handbag-hang", "teapot": "teapot-pour", "knife": "knife-cut"}
MESH_SEED0 = 1000


def measure(category: str, mesh: int | str, mode: str, work: str, cache: str, storage: str) -> dict:
    """In a fresh process: set a new mesh of ``category`` up for its task: the generator's at seed ``mesh``,
    or the real mesh named ``mesh`` (``data/real_meshes/<mesh>.obj``, canonicalised into ``work`` first)."""
    os.environ["AFFORDGEN_COLLISION_CACHE"] = cache  # before the library is imported
    import numpy as np
    import torch
    import trimesh

    from affordgen_ops.conventions import TASKS
    from affordgen_ops.sim.assets import generated_asset
    from affordgen_ops.sim.convex import LEGACY_DECOMPOSITION, convex_parts, default_decomposition, watertight_file
    from affordgen_ops.trajectories.generate import GenerationSession, demos_of, target_asset
    from affordgen_ops.trajectories.targets import canonical_target, transferred_keypoints
    from benchmarks.generation_yield import REAL_DIR

    torch.set_num_threads(1)
    task = TASK_OF[category]
    config = LEGACY_DECOMPOSITION if mode == "before" else default_decomposition(category)
    if isinstance(mesh, str):  # a real mesh: canonicalised, its points transferred, as ``affordgen generate`` does
        folder = Path(work) / category / f"real_{mesh}"
        mesh_path = folder / "mesh.obj"
        if not mesh_path.exists():
            canonical_target(REAL_DIR / f"{mesh}.obj", category, folder)
        source = Path(storage) / "source_demos" / task
        points = transferred_keypoints(task, source, trimesh.load(mesh_path, force="mesh", process=False))
        keypoints = {k: np.asarray(v["canonical"], dtype=float) for k, v in points.items()}
        asset = replace(target_asset(TASKS[task], mesh_path, keypoints, f"real_{mesh}"), decomposition=config)
    else:
        asset = generated_asset(category, mesh, Path(work), config)
    with GenerationSession(task, demos_of(Path(storage) / "source_demos" / task)) as session:
        t0, c0 = time.perf_counter(), time.process_time()
        session.use(asset)
        setup, cpu = time.perf_counter() - t0, time.process_time() - c0
    _, hulls = convex_parts(asset.mesh_path, config)
    mesh = asset.load_mesh()
    row = {"category": category, "task": TASKS[task].name, "mesh": asset.name, "mode": mode, "setup_s": setup,
           "settings": settings_name(config.for_mesh(watertight_file(asset.mesh_path))),
           "setup_cpu_s": cpu,
           "hulls": len(hulls), "faces": len(mesh.faces), "mesh_file": str(asset.mesh_path)}
    if "handle_hole" in asset.keypoints:
        hole = asset.keypoint("handle_hole")

        def clearance(parts: list) -> float:
            if any(p.contains(hole[None])[0] for p in parts):
                return -1.0
            return float(trimesh.proximity.closest_point(trimesh.util.concatenate(parts), hole[None])[1][0])

        row["hole_clearance_mm"] = 1000 * clearance(hulls)
        row["mesh_hole_clearance_mm"] = 1000 * clearance([mesh])
    row["hull_volume_ratio"] = float(sum(h.volume for h in hulls) / max(mesh.volume, 1e-12)) if \
        mesh.is_volume else float(np.nan)
    return row


def settings_name(config: DecompositionConfig) -> str:
    """A decomposition's settings as they ran (``for_mesh``) in a few words: "earlier", "fast", or
    triangles / resolution / iterations."""
    from affordgen_ops.sim.convex import FAST_DECOMPOSITION, LEGACY_DECOMPOSITION

    if config == LEGACY_DECOMPOSITION:
        return "earlier"
    if config == FAST_DECOMPOSITION.for_mesh(True):
        return "fast"
    if config == FAST_DECOMPOSITION.for_mesh(False):
        return f"fast, open shell: look-ahead {config.mcts_max_depth}"
    faces = f"{config.simplify_faces} triangles" if config.simplify_faces else "all triangles"
    parts = ", parts apart" if config.split_parts else ""
    return f"{faces}, resolution {config.resolution}, {config.mcts_iterations} iterations{parts}"


def table(rows: list[dict]) -> str:
    lines = ["| category (task) | mesh | triangles | settings after | new mesh setup s, before "
             "| new mesh setup s, after "
             "| cached setup s (same mesh, another folder) | hulls before / after "
             "| handle hole clearance mm: mesh / before / after | hole open |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    keys = sorted({(r["category"], r["mesh"]) for r in rows}, key=lambda k: (list(TASK_OF).index(k[0]), k[1]))
    for category, mesh in keys:
        by = {r["mode"]: r for r in rows if r["category"] == category and r["mesh"] == mesh}
        if not {"before", "after", "cached"} <= set(by):
            continue
        b, a, c = by["before"], by["after"], by["cached"]
        if "hole_clearance_mm" in a:
            hole = f"{a['mesh_hole_clearance_mm']:.1f} / {b['hole_clearance_mm']:.1f} / {a['hole_clearance_mm']:.1f}"
            opened = "yes" if a["hole_clearance_mm"] > 0 else "**filled**"
        else:
            hole, opened = "- (no hole keypoint)", "-"
        def cell(r: dict) -> str:
            return f"{r['setup_s']:.1f} ({r['setup_cpu_s']:.1f} CPU)" if "setup_cpu_s" in r else f"{r['setup_s']:.1f}"

        lines.append(f"| {category} ({a['task']}) | {mesh} | {a['faces']} | {a.get('settings', 'fast')} "
                     f"| {cell(b)} | {cell(a)} | {cell(c)} "
                     f"| {b['hulls']} / {a['hulls']} | {hole} | {opened} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--categories", nargs="+", default=list(TASK_OF), choices=list(TASK_OF))
    parser.add_argument("--meshes", type=int, default=1, help="meshes per category (seeds 1000, 1001, ...)")
    parser.add_argument("--mesh-offset", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--storage", type=Path, default=Path("storage/benchmarks/generation"),
                        help="where the tasks' sources are (prepared when missing)")
    parser.add_argument("--real", action="store_true",
                        help="the categories' real meshes (data/real_meshes) instead of generated ones")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--report", type=Path, help="print the table of a saved --json file and exit")
    args = parser.parse_args()
    if args.report:
        print(table(json.loads(args.report.read_text())["rows"]))
        return 0

    from affordgen_ops.meshes.generators import GeneratorError, generate
    from affordgen_ops.trajectories.targets import ensure_task_source
    from benchmarks.generation_yield import REAL_MESHES

    for category in args.categories:
        ensure_task_source(TASK_OF[category], args.storage / "source_demos" / TASK_OF[category])
    seeds: dict[str, list[int | str]] = {}
    for category in args.categories:  # the yield benchmark's meshes: seeds the generator refuses are skipped
        if args.real:
            seeds[category] = list(REAL_MESHES.get(TASK_OF[category], ()))
            continue
        chosen, seed = [], MESH_SEED0
        while len(chosen) < args.mesh_offset + args.meshes and seed < MESH_SEED0 + 100:
            try:
                generate(category, seed)
                chosen.append(seed)
            except GeneratorError:
                pass
            seed += 1
        seeds[category] = chosen[args.mesh_offset:]
    rows: list[dict] = []
    context = multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory(prefix="mesh_setup_") as tmp, \
            ProcessPoolExecutor(args.jobs, mp_context=context, max_tasks_per_child=1) as pool:
        root = Path(tmp)
        for category in args.categories:
            for seed in seeds[category]:
                unit = root / f"{category}_{seed}"
                jobs = [pool.submit(measure, category, seed, mode, str(unit / mode), str(unit / f"cache_{mode}"),
                                    str(args.storage)) for mode in ("before", "after")]
                done = [j.result() for j in jobs]
                rows.extend(done)
                # the same mesh bytes in another output folder, the collision cache kept: no CoACD run
                after = next(r for r in done if r["mode"] == "after")
                source = Path(after["mesh_file"])
                other = unit / "another_out" / category / source.parent.name
                other.mkdir(parents=True)
                for name in ("mesh.obj", "keypoints.json"):
                    if source.with_name(name).exists():
                        shutil.copyfile(source.with_name(name), other / name)
                cached = pool.submit(measure, category, seed, "cached", str(unit / "another_out"),
                                     str(unit / "cache_after"), str(args.storage)).result()
                rows.append(cached)
                print(f"  {category} {seed}: before {done[0]['setup_s']:.1f} s, after {done[1]['setup_s']:.1f} s, "
                      f"cached {cached['setup_s']:.1f} s", file=sys.stderr, flush=True)
                if args.json:
                    args.json.parent.mkdir(parents=True, exist_ok=True)
                    args.json.write_text(json.dumps({"rows": rows}, indent=1))
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
