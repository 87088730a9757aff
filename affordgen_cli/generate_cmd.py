"""``affordgen generate``: simulation-checked demonstrations of a task on any mesh files of its category.

Example::

    affordgen generate --task mug-hang --mesh data/real_meshes/mug_b.obj --poses 5 --seed 0 --json

Each ``--mesh`` file is canonicalised (``canonicalisation.canonicalize``) and given the task's affording
and function points by transfer from the task's source mesh (``correspondence.transfer_keypoints``);
then ``trajectories.generate_for_mesh`` plans ``--poses`` trajectories from the task's source
demonstration(s) and runs each in the simulator. The task's source lives in
``<storage>/source_demos/<task>/``; when it has no demonstration yet, one is recorded with the task's
scripted expert first (``--no-record`` refuses instead). Per mesh, ``<out>/<name>/`` receives
``mesh.obj`` (canonical frame), ``keypoints.json`` and ``trajectories.parquet``; ``<name>`` is the mesh's
library key for a file of the mesh library (``knife_001``), else its name's key and a hash of its path
(``conventions.mesh_output_key``), so files of one name from two folders never share a folder.

``--json`` prints one object: ``yield`` (successes over attempts, all meshes), ``attempts``,
``successes``, ``failures_by_reason`` and ``meshes`` (per mesh: the same, its keypoints and its parquet).
A mesh none of whose poses succeeded gets up to ``--retry-poses`` further poses (``trajectories.retry``:
counted apart from the yield, a success folded into its parquet); ``retry`` in its record says what they
gave, and ``why`` in one line when none succeeded.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from affordgen_ops.conventions import TASKS, mesh_output_key
from affordgen_ops.errors import AffordGenError, MeshInputError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("generate", help="generate simulation-checked demonstrations on mesh files",
                                   description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True, choices=list(TASKS))
    parser.add_argument("--mesh", required=True, type=Path, action="append",
                        help="a mesh file of the task's category (repeat for several)")
    parser.add_argument("--poses", type=int, default=10, help="trajectories per mesh (default 10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keypoints", choices=("transfer", "sidecar", "source"), default="transfer",
                        help="the mesh's points: transferred from the source (default), its sidecar's ground "
                             "truth (and the sidecar's pose), or the source's own (the untransferred baseline)")
    parser.add_argument("--storage", type=Path, help="storage root (default $AFFORDGEN_STORAGE_ROOT or ./storage)")
    parser.add_argument("--out", type=Path, help="output folder (default <storage>/generate/<task>)")
    parser.add_argument("--no-sim", action="store_true", help="plan only, without the simulation check")
    parser.add_argument("--retry-poses", type=int, default=3,
                        help="a mesh none of whose poses succeeded gets up to this many further poses, "
                             "counted apart from the yield (default 3; 0: none)")
    parser.add_argument("--no-record", action="store_true",
                        help="fail instead of recording a source demonstration when the task has none")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.set_defaults(func=run_generate)


def _names(paths: list[Path], category: str) -> list[str]:
    """Output folder names: the library's key for a library file, else the name's key and a path hash
    (``conventions.mesh_output_key``); the same file named twice gets ``_2``, ``_3``."""
    from affordgen_ops.trajectories.targets import default_library

    library = default_library()
    names, seen = [], set()
    for path in paths:
        base = mesh_output_key(path, library, category)
        name, k = base, 1
        while name in seen:
            k += 1
            name = f"{base}_{k}"
        seen.add(name)
        names.append(name)
    return names


def _sidecar_target(mesh_file: Path, category: str, out_dir: Path):
    """The mesh in the canonical frame of its sidecar's ``raw_to_canonical``, with the sidecar's keypoints."""
    import numpy as np

    from affordgen_ops.meshes.io import load_mesh
    from affordgen_ops.sidecar import read_sidecar_for, sidecar_path, transform_points
    from affordgen_ops.storage import write_bytes_atomic
    from affordgen_ops.trajectories.targets import CanonicalTarget

    sidecar = read_sidecar_for(mesh_file)
    if sidecar is None or sidecar.raw_to_canonical is None or not sidecar.keypoints:
        raise MeshInputError(sidecar_path(mesh_file), "--keypoints sidecar needs a sidecar with 'raw_to_canonical' "
                                                      "and 'keypoints'")
    transform = np.asarray(sidecar.raw_to_canonical, dtype=float)
    mesh = load_mesh(mesh_file)
    mesh.apply_transform(transform)
    out = Path(out_dir) / "mesh.obj"
    write_bytes_atomic(out, mesh.export(file_type="obj").encode())
    points = {k: {"canonical": transform_points(transform, v[None])[0].tolist(), "confidence": 1.0}
              for k, v in sidecar.keypoints.items()}
    return CanonicalTarget(Path(mesh_file), out, mesh, transform), points


def _one_mesh(args: argparse.Namespace, spec, session, source_dir: Path, out_dir: Path, path: Path, name: str,
              config):
    """Canonicalise one file, give it the task's points and generate on it; its bad input raises
    ``MeshInputError`` naming it."""
    from affordgen_ops.trajectories.generate import generate_for_mesh
    from affordgen_ops.trajectories.targets import canonical_target, transferred_keypoints, write_keypoints

    if args.keypoints == "sidecar":
        target, points = _sidecar_target(path, spec.category, out_dir)
    else:
        target = canonical_target(path, spec.category, out_dir)
        if args.keypoints == "transfer":
            points = transferred_keypoints(args.task, source_dir, target.mesh, target.raw_to_canonical)
        else:
            from affordgen_ops.task_source import read_task_source

            own = read_task_source(source_dir).keypoints_for_target()
            points = {k: {"canonical": v.tolist(), "confidence": 1.0} for k, v in own.items()}
    write_keypoints(out_dir / "keypoints.json", points)

    def progress(i: int, n: int, outcome) -> None:
        if not args.json:
            verdict = "ok" if outcome.success else f"{outcome.failure_reason}: {outcome.failure_detail}"
            print(f"  {name} {i + 1}/{n}: {verdict}", file=sys.stderr)

    keypoints = {k: v["canonical"] for k, v in points.items()}
    parquet = out_dir / "trajectories.parquet"
    summary = generate_for_mesh(args.task, session, target.mesh_path, keypoints, args.poses, args.seed, parquet,
                                mesh_name=name, config=config, progress=progress)
    retry = None
    if config.simulate and not summary.successes and args.retry_poses > 0:  # no mesh left behind
        from affordgen_ops.trajectories.retry import fold_retries, retry_other_poses

        retry = retry_other_poses(args.task, session, target.mesh_path, keypoints, args.seed, args.retry_poses,
                                  mesh_name=name, out_dir=out_dir / "retries", config=config,
                                  earlier=[e.to_json() for e in summary.episodes])
        fold_retries(parquet, [Path(p) for p in retry.parquets])
        if retry.why:
            print(f"affordgen: {retry.why}", file=sys.stderr)
    return summary, points, retry


def run_generate(args: argparse.Namespace) -> int:
    from affordgen_ops.trajectories.generate import GenerationConfig, GenerationSession
    from affordgen_ops.trajectories.targets import default_storage_root, ensure_task_source

    spec = TASKS[args.task]
    if args.poses < 1:
        raise AffordGenError("--poses must be at least 1")
    for path in args.mesh:
        if not path.is_file():
            raise MeshInputError(path, "file not found")
    storage = args.storage or default_storage_root()
    source_dir = Path(storage) / "source_demos" / args.task
    out_root = args.out or Path(storage) / "generate" / spec.key_prefix
    demos = ensure_task_source(args.task, source_dir, record=not args.no_record)
    config = GenerationConfig(simulate=not args.no_sim)
    report: dict[str, dict] = {}
    totals = {"attempts": 0, "successes": 0, "failures_by_reason": {}}
    with GenerationSession(args.task, demos, config.planning) as session:
        for path, name in zip(args.mesh, _names(args.mesh, spec.category), strict=True):
            try:
                summary, points, retry = _one_mesh(args, spec, session, source_dir, out_root / name, path, name,
                                                   config)
            except MeshInputError as exc:  # one bad file costs its own mesh only, in one line naming it
                print(f"affordgen: error: {exc}", file=sys.stderr)
                report[name] = {"mesh_file": str(path), "error": str(exc), "attempts": 0, "successes": 0}
                continue
            record = summary.to_json()
            record["mesh_file"] = str(path)
            record["keypoints"] = points
            if retry is not None:
                record["retry"] = {k: v for k, v in retry.to_json().items() if k != "episodes"}
            report[name] = record
            totals["attempts"] += summary.attempts
            totals["successes"] += summary.successes
            for reason, count in summary.failures_by_reason.items():
                totals["failures_by_reason"][reason] = totals["failures_by_reason"].get(reason, 0) + count
    overall = totals["successes"] / totals["attempts"] if totals["attempts"] else 0.0
    result = {"task": args.task, "seed": args.seed, "poses": args.poses, "keypoints": args.keypoints,
              "simulated": not args.no_sim, "yield": round(overall, 4), **totals, "meshes": report}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{args.task}: yield {totals['successes']}/{totals['attempts']} = {overall:.0%}")
        print(f"{'mesh':<28} {'yield':>7} {'ik':>4} {'plan':>5} {'task':>5} {'seconds':>8}  parquet")
        for name, rec in report.items():
            if "error" in rec:
                print(f"{name:<28} error: {rec['error']}")
                continue
            f = rec["failures_by_reason"]
            counts = f"{f.get('ik', 0):>4} {f.get('planning', 0):>5} {f.get('task', 0):>5}"
            print(f"{name:<28} {rec['successes']:>3}/{rec['attempts']:<3} {counts} {rec['seconds']:>8.1f}  "
                  f"{rec['out_parquet']}")
    return 1 if any("error" in rec for rec in report.values()) else 0
