"""Keypoint correspondence accuracy and speed on generated meshes, as markdown tables.

For each task (in category: teapot, mug, knife; cross-category: teapot -> mug, mug -> handbag, knife -> saw)
the source is the pipeline's: the bundled mesh the task transfers from (``conventions.default_source_key``
for a category, ``TaskSpec.source_mesh_key`` for a cross-category task), canonicalised as the
``canonical_meshes`` asset does it (``--source generated``: seed 0 of the category's generator, as before
2026-12-15). The targets are the generator's seeds from ``--first-seed`` on; the error of each keypoint is
its distance to the generator's ground truth divided by the target's bounding-box diagonal.
Both baselines copy the source keypoint in a normalised canonical frame (centred on the bounding box, scaled
by its diagonal, or by each extent). "beats baseline" is the share of targets on which the transfer's error
is below the (diagonal) baseline's, and "p" the one-sided Wilcoxon signed-rank test of the paired errors (how
likely a difference this size is if the transfer were no better than copying). "conf. wrong" is the share
of keypoints with confidence at least ``HIGH_CONFIDENCE`` and error above 10 %.

Poses: ``gt`` uses the generator's canonical meshes as they are; ``estimated`` writes every mesh (the
source too) in a random raw pose with ``meshes.library.write_generated``, canonicalises it with
``canonicalisation.canonicalize`` and scores the keypoint returned in the raw frame against the truth.

    nice .venv/bin/python benchmarks/correspondence_accuracy.py --targets 30 --backends dinov2 fpfh \\
        --poses gt estimated --out docs/correspondence_results.md
    nice .venv/bin/python benchmarks/correspondence_accuracy.py --sweep --targets 6   # defaults by measurement
    nice .venv/bin/python benchmarks/correspondence_accuracy.py --tasks knife --targets 105 \\
        --set anchor_extreme_weight=None   # any CorrespondenceConfig field, e.g. one part of the fit left out
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from affordgen_ops import correspondence as corr
from affordgen_ops.conventions import KEYPOINTS, TASKS, default_source_key
from affordgen_ops.correspondence.features import Dinov2Backend, FeatureMaps, bundled_state_dict
from affordgen_ops.meshes.generators import generate
from affordgen_ops.sidecar import transform_points


@dataclass(frozen=True)
class Task:
    name: str
    source_category: str
    target_category: str
    #: source keypoint name -> target keypoint name
    keypoints: tuple[tuple[str, str], ...]
    #: the bundled source mesh the pipeline transfers from (the category's, or the cross-category task's own)
    source_key: str = ""


def tasks() -> list[Task]:
    out = [Task(c, c, c, tuple((k, k) for k in KEYPOINTS[c]), default_source_key(c))
           for c in ("teapot", "mug", "knife")]
    for spec in TASKS.values():
        if spec.source_category != spec.category:
            pairs = ((spec.source_affording_point, spec.affording_point),
                     (spec.source_function_point, spec.function_point))
            out.append(Task(f"{spec.source_category}->{spec.category}", spec.source_category, spec.category, pairs,
                            spec.source_mesh_key))
    return out


@dataclass
class Instance:
    """One mesh as correspondence sees it, with its ground truth in its true canonical frame."""

    seed: int
    mesh: object  #: canonical trimesh (true or estimated)
    keypoints: dict[str, np.ndarray]  #: in ``mesh``'s frame (true or estimated canonical)
    truth: dict[str, np.ndarray]  #: ground truth, true canonical frame
    est_to_true: np.ndarray  #: 4x4 from ``mesh``'s frame to the true canonical frame
    diagonal: float  #: true canonical bounding-box diagonal (metres)
    raw_to_est: np.ndarray  #: 4x4 raw frame to ``mesh``'s frame (identity for gt)


_INSTANCE_CACHE: dict[tuple, Instance | None] = {}


def instance(category: str, seed: int, poses: str) -> Instance | None:
    key = (category, seed, poses)
    if key in _INSTANCE_CACHE:
        return _INSTANCE_CACHE[key]
    try:
        gen = generate(category, seed)
    except Exception as exc:  # a generator failure skips the seed; it is reported
        print(f"  skip {category} seed {seed}: {str(exc)[:100]}", file=sys.stderr)
        _INSTANCE_CACHE[key] = None
        return None
    diag = float(np.linalg.norm(gen.mesh.extents))
    if poses == "gt":
        inst = Instance(seed, gen.mesh, dict(gen.keypoints), dict(gen.keypoints), np.eye(4), diag, np.eye(4))
    else:
        from affordgen_ops.canonicalisation import canonicalize

        raw_mesh, raw_kps, raw_to_true = _raw_pose(gen, seed)
        result = canonicalize(raw_mesh, category)
        est = np.asarray(result.raw_to_canonical)
        est_to_true = raw_to_true @ np.linalg.inv(est)
        kps = {k: transform_points(est, v[None])[0] for k, v in raw_kps.items()}
        inst = Instance(seed, result.mesh, kps, dict(gen.keypoints), est_to_true, diag, est)
    _INSTANCE_CACHE[key] = inst
    return inst


def _raw_pose(gen, seed: int):
    """The generated mesh in a random raw pose, through its files: (raw mesh, raw keypoints, raw_to_true)."""
    from affordgen_ops.meshes.io import load_mesh
    from affordgen_ops.meshes.library import write_generated
    from affordgen_ops.sidecar import read_sidecar_for

    with tempfile.TemporaryDirectory() as tmp:
        path = write_generated(gen, Path(tmp) / f"{gen.category}_{seed:03d}.obj", rng=np.random.default_rng(seed))
        mesh = load_mesh(path)
        sidecar = read_sidecar_for(path)
    return mesh, sidecar.keypoints, sidecar.raw_to_canonical


def designated_source(category: str, source_key: str) -> Instance:
    """A bundled source mesh of ``category`` as the pipeline canonicalises it: its mesh and points in its
    (estimated) canonical frame, the frame every transfer of the pipeline starts from."""
    from affordgen_ops.canonical_store import canonicalise_entry, read_canonical
    from affordgen_ops.conventions import BUNDLED_MESH_LIBRARY
    from affordgen_ops.meshes.catalog import resolve_key

    key = (category, source_key)
    if key not in _INSTANCE_CACHE:
        root = Path(__file__).resolve().parents[1]
        entry = resolve_key(root / BUNDLED_MESH_LIBRARY, category, source_key)
        with tempfile.TemporaryDirectory() as tmp:
            canonicalise_entry(entry, Path(tmp) / entry.key)
            canonical = read_canonical(Path(tmp) / entry.key)
            mesh = canonical.load_mesh()
        diag = float(np.linalg.norm(mesh.extents))
        _INSTANCE_CACHE[key] = Instance(-1, mesh, dict(canonical.keypoints), dict(canonical.keypoints), np.eye(4),
                                        diag, np.asarray(canonical.raw_to_canonical))
    return _INSTANCE_CACHE[key]


def source_instance(task: Task, source: str, poses: str) -> Instance:
    """``designated`` (the pipeline's source for ``task``) or ``generated`` (seed 0 of the generator)."""
    if source == "designated":
        return designated_source(task.source_category, task.source_key)
    inst = instance(task.source_category, 0, poses)
    if inst is None:
        raise SystemExit(f"{task.source_category}: generator seed 0 fails; no source")
    return inst


def targets(category: str, count: int, poses: str, first_seed: int = 1) -> list[Instance]:
    out, seed = [], first_seed
    while len(out) < count and seed < first_seed + 4 * count + 10:
        inst = instance(category, seed, poses)
        if inst is not None:
            out.append(inst)
        seed += 1
    return out


# --------------------------------------------------------------------------------------------
# A DINOv2 backend that remembers every layer of the views it has seen (sweeps share forward passes)
# --------------------------------------------------------------------------------------------


class MemoDinov2:
    name = "dinov2"

    def __init__(self) -> None:
        self._model = Dinov2Backend(bundled_state_dict(), 12, "bundled (memo)")
        self._memo: dict[str, dict[int, np.ndarray]] = {}
        self.layer = 9

    def describe(self) -> str:
        return self._model.describe()

    def extract(self, views, mesh=None) -> FeatureMaps:
        digest = hashlib.sha1(np.stack([v.rgb for v in views]).tobytes()).hexdigest()
        if digest not in self._memo:
            maps = self._model.extract_layers(views, range(1, 13))
            self._memo[digest] = {k: m.features.astype(np.float16) for k, m in maps.items()}
        return FeatureMaps(self._memo[digest][self.layer].astype(np.float32), 14.0)


# --------------------------------------------------------------------------------------------
# Running one configuration
# --------------------------------------------------------------------------------------------


@dataclass
class Row:
    task: str
    target_keypoint: str
    errors: list[float]
    baseline: list[float]
    baseline_axis: list[float]
    confident_wrong: int
    confident: int


def run(config: corr.CorrespondenceConfig, task_list: Sequence[Task], count: int, poses: str,
        backend=None, first_seed: int = 1, source: str = "designated") -> tuple[list[Row], list[float]]:
    rows: list[Row] = []
    times: list[float] = []
    base_config = config
    for task in task_list:
        config = corr.config_for(task.source_category, task.target_category, base_config)
        src = source_instance(task, source, poses)
        src_kps = {s: src.keypoints[s] for s, _ in task.keypoints}
        prepared = corr.prepare_source(src.mesh, src_kps, config, backend)
        task_rows = {t: Row(task.name, t, [], [], [], 0, 0) for _, t in task.keypoints}
        for tgt in targets(task.target_category, count, poses, first_seed):
            result = corr.transfer_keypoints(src.mesh, src_kps, tgt.mesh, config,
                                             target_raw_to_canonical=tgt.raw_to_est, source=prepared, backend=backend)
            times.append(result.timings_s["total_s"] - result.timings_s["source_s"])
            base = corr.copy_baseline(src.mesh, src_kps, tgt.mesh)
            base_axis = corr.copy_baseline(src.mesh, src_kps, tgt.mesh, per_axis=True)
            for s, t in task.keypoints:
                truth = tgt.truth[t]
                kp = result.keypoints[s]
                pred = transform_points(tgt.est_to_true, kp.canonical[None])[0]
                err = float(np.linalg.norm(pred - truth) / tgt.diagonal)
                row = task_rows[t]
                row.errors.append(err)
                row.baseline.append(float(np.linalg.norm(transform_points(tgt.est_to_true, base[s][None])[0] - truth)
                                          / tgt.diagonal))
                row.baseline_axis.append(float(np.linalg.norm(
                    transform_points(tgt.est_to_true, base_axis[s][None])[0] - truth) / tgt.diagonal))
                if kp.confidence >= corr.HIGH_CONFIDENCE:
                    row.confident += 1
                    row.confident_wrong += int(err > 0.10)
        rows.extend(task_rows.values())
    return rows, times


def pct(x: float) -> str:
    return f"{100 * x:.1f}"


def paired(errors: Sequence[float], baseline: Sequence[float]) -> tuple[float, float]:
    """(share of targets where ``errors`` beats ``baseline``, one-sided Wilcoxon signed-rank p of the pairs)."""
    from scipy.stats import wilcoxon

    e, b = np.asarray(errors), np.asarray(baseline)
    wins = float(np.mean(e < b))
    p = float(wilcoxon(e, b, alternative="less").pvalue) if len(e) >= 6 and np.any(e != b) else float("nan")
    return wins, p


def table(rows: list[Row], title: str) -> str:
    lines = [f"**{title}**", "",
             "| task | keypoint | n | median err % | p90 err % | baseline (diag) % | baseline p90 % "
             "| baseline (per-axis) % | beats baseline % | p | confident | conf. wrong % |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        n = len(r.errors)
        if not n:
            continue
        wins, p = paired(r.errors, r.baseline)
        lines.append(
            f"| {r.task} | {r.target_keypoint} | {n} | {pct(np.median(r.errors))} | {pct(np.percentile(r.errors, 90))} "
            f"| {pct(np.median(r.baseline))} | {pct(np.percentile(r.baseline, 90))} "
            f"| {pct(np.median(r.baseline_axis))} "
            f"| {100 * wins:.0f} | {p:.0e} | {r.confident} | {pct(r.confident_wrong / n)} |")
    return "\n".join(lines)


def summary(rows: list[Row]) -> tuple[float, float, float]:
    """(mean of per-keypoint medians, worst per-keypoint median, confidently-wrong rate) over all rows."""
    meds = [float(np.median(r.errors)) for r in rows if r.errors]
    total = sum(len(r.errors) for r in rows)
    wrong = sum(r.confident_wrong for r in rows)
    return float(np.mean(meds)), float(np.max(meds)), wrong / max(total, 1)


def sweep(count: int, poses: str, only: Sequence[str] | None = None) -> str:
    """One knob at a time around the defaults, on a small subset; the table the defaults come from.

    Each cell is the mean over the task's keypoints of the median error (% of the diagonal).
    """
    memo = MemoDinov2()
    base = corr.CorrespondenceConfig()
    task_list = tasks()
    variants: list[tuple[str, corr.CorrespondenceConfig]] = [("defaults", base)]
    variants += [(f"layer {k}", base.replace(layer=k)) for k in range(6, 13) if k != base.layer]
    variants += [(f"n_views {n}", base.replace(n_views=n)) for n in (4, 8, 12) if n != base.n_views]
    variants += [(f"m {m}", base.replace(m_neighbours=m)) for m in (10, 30, 60) if m != base.m_neighbours]
    variants += [(f"elevations {e}", base.replace(elevations_deg=e))
                 for e in ((30.0,), (20.0, 50.0), (25.0, 60.0), (20.0, 50.0, 80.0)) if e != base.elevations_deg]
    variants += [("image 168", base.replace(image_size=168, match_grid=42)),
                 ("image 336", base.replace(image_size=336, match_grid=84)),
                 ("match grid 16 (patches)", base.replace(match_grid=16)),
                 ("aggregation mean (paper)", base.replace(aggregation="mean")),
                 ("no offset correction", base.replace(offset_correction=False)),
                 ("no ICP refinement", base.replace(refine="none")),
                 ("vote prior 0.15", base.replace(vote_prior_sigma=0.15)),
                 ("flip score prior", base.replace(flip_score="prior"))]
    if only:
        variants = [(label, c) for label, c in variants if label == "defaults" or any(o in label for o in only)]
    names = [t.name for t in task_list]
    lines = ["| variant | " + " | ".join(names) + " | mean | worst |",
             "| --- " * (len(names) + 3) + "|"]
    for label, config in variants:
        memo.layer = config.layer
        rows, _ = run(config, task_list, count, poses, backend=memo)
        per_task = [float(np.mean([np.median(r.errors) for r in rows if r.task == n])) for n in names]
        worst = max(float(np.median(r.errors)) for r in rows)
        cells = " | ".join(pct(v) for v in per_task)
        lines.append(f"| {label} | {cells} | {pct(float(np.mean(per_task)))} | {pct(worst)} |")
        print(lines[-1], flush=True)
    return "\n".join(lines)


def flip_test(count: int) -> str:
    """Targets deliberately turned by each flip (a canonicalisation off by a symmetry): is it undone?"""
    lines = ["| flip score | task | applied flip | recovered | median err % |", "| --- | --- | --- | --- | --- |"]
    memo = MemoDinov2()
    for score in ("similarity", "prior"):
        config = corr.CorrespondenceConfig(flip_score=score)
        for task in tasks()[:3]:
            src = source_instance(task, "designated", "gt")
            src_kps = {s: src.keypoints[s] for s, _ in task.keypoints}
            prepared = corr.prepare_source(src.mesh, src_kps, config, backend=memo)
            for flip in ("identity", "rot_z_180", "mirror_y"):
                ok, errs = 0, []
                tgts = targets(task.target_category, count, "gt")
                for tgt in tgts:
                    matrix = corr.FLIPS[flip]
                    mesh = tgt.mesh.copy()
                    mesh.apply_transform(matrix)
                    result = corr.transfer_keypoints(src.mesh, src_kps, mesh, config, source=prepared, backend=memo)
                    ok += int(result.flip == flip or _equivalent(task, result.flip, flip))
                    for s, t in task.keypoints:
                        pred = transform_points(matrix, result.keypoints[s].canonical[None])[0]  # its own inverse
                        errs.append(np.linalg.norm(pred - tgt.truth[t]) / tgt.diagonal)
                lines.append(f"| {score} | {task.name} | {flip} | {ok}/{len(tgts)} | {pct(np.median(errs))} |")
                print(lines[-1], flush=True)
    return "\n".join(lines)


def _equivalent(task: Task, chosen: str, applied: str) -> bool:
    """Objects symmetric under mirror_y (teapot, mug: every keypoint on y = 0) make some flips equivalent."""
    mirror_pairs = {("identity", "mirror_y"), ("rot_z_180", "rot_z_180_mirror_y")}
    if task.target_category in ("teapot", "mug"):
        return (chosen, applied) in mirror_pairs or (applied, chosen) in mirror_pairs
    return False


def overrides(pairs: Sequence[str]) -> dict[str, object]:
    """``FIELD=VALUE`` pairs as CorrespondenceConfig keyword arguments; the value is a Python literal."""
    import ast
    import dataclasses

    fields = {f.name for f in dataclasses.fields(corr.CorrespondenceConfig)}
    out: dict[str, object] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or name not in fields:
            raise SystemExit(f"--set {pair}: expected FIELD=VALUE with FIELD a CorrespondenceConfig field")
        try:
            out[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[name] = value  # a bare string, e.g. aggregation=mean
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=30, help="target meshes per task")
    parser.add_argument("--backends", nargs="+", default=["dinov2", "fpfh"])
    parser.add_argument("--weights", help="official-layout checkpoint for the dinov2-file backend")
    parser.add_argument("--poses", nargs="+", default=["gt"], choices=["gt", "estimated"])
    parser.add_argument("--tasks", nargs="+", help="task names (default: all six)")
    parser.add_argument("--first-seed", type=int, default=1,
                        help="first target seed (default 1; e.g. 31 for targets no default was tuned on)")
    parser.add_argument("--source", choices=["designated", "generated"], default="designated",
                        help="designated: the bundled source the pipeline transfers from; generated: seed 0")
    parser.add_argument("--placement", choices=["vote", "anchors"],
                        help="the final step for every task (default: each pair's, correspondence.config_for)")
    parser.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", dest="overrides",
                        help="override CorrespondenceConfig fields, e.g. anchor_extreme_weight=None (a Python literal)")
    parser.add_argument("--sweep", action="store_true", help="the parameter sweep instead of the tables")
    parser.add_argument("--flip-test", action="store_true", help="recovery of deliberately flipped targets")
    parser.add_argument("--only", nargs="+", help="sweep: run only the variants whose label contains one of these")
    parser.add_argument("--out", type=Path, help="also write the markdown here")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    started = time.time()
    header = [f"Generated by `python benchmarks/correspondence_accuracy.py {' '.join(argv or sys.argv[1:])}` "
              f"(load average at start {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores).", ""]
    out: list[str] = []
    if args.sweep:
        out.append(sweep(args.targets, args.poses[0], args.only))
    elif args.flip_test:
        out.append(flip_test(args.targets))
    else:
        task_list = [t for t in tasks() if not args.tasks or t.name in args.tasks]
        for poses in args.poses:
            for backend in args.backends:
                config = corr.CorrespondenceConfig(backend=backend, weights=args.weights, placement=args.placement,
                                                   **overrides(args.overrides))
                rows, times = run(config, task_list, args.targets, poses, first_seed=args.first_seed,
                                  source=args.source)
                mean_med, worst, wrong = summary(rows)
                seeds = f", target seeds from {args.first_seed}" if args.first_seed != 1 else ""
                source = ("designated bundled sources" if args.source == "designated" else "generated seed-0 sources")
                placement = f", placement {args.placement} everywhere" if args.placement else ""
                placement += "".join(f", {o}" for o in args.overrides)
                out.append(table(rows, f"backend {backend}, {poses} canonical poses, {source}{seeds}{placement}"))
                out.append("")
                out.append(f"Mean of medians {pct(mean_med)} %, worst median {pct(worst)} %, confidently wrong "
                           f"{pct(wrong)} %; time per target (render + features + match, source prepared once): "
                           f"median {np.median(times):.2f} s, p90 {np.percentile(times, 90):.2f} s, "
                           f"min {np.min(times):.2f} s over {len(times)} transfers.")
                out.append("")
                print("\n".join(out[-4:]), flush=True)
    text = "\n".join(header + out) + f"\n\n(total {time.time() - started:.0f} s)\n"
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

