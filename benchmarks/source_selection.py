"""Which bundled mesh a task's source should be: keypoint transfer from each candidate, scored on the bundled
library itself.

A task replays one source demonstration, recorded on one source mesh, and every other mesh gets its points by
correspondence from that mesh, so the source's shape bounds what every downstream stage can do: from one
teapot of the bundled library the spout tip lands on the mug's rim (2 % of the diagonal), from another on
the mug's foot (50 %). The source is therefore chosen by measurement, on the bundled library only (its
sidecars carry the true points), and the generated meshes of ``correspondence_accuracy.py`` stay a held-out
test of the choice.

For each candidate source of a category, its points are transferred (the pipeline's defaults,
``correspondence.config_for``) onto every other bundled mesh of the category and onto every bundled mesh of each
category a task carries it to (teapot -> mug, mug -> handbag, knife -> saw). Both sides are canonicalised
exactly as the pipeline does (estimated poses, ``canonical_store.canonicalise_entry``); the error is the
distance to the sidecar's point in the target's canonical frame over the target's bounding-box diagonal.

Each pair is decided on its own columns: the category onto itself chooses the category's source (the
in-category task's, ``conventions.default_source_key``), a cross-category pair its task's own
(``TaskSpec.source_key``). The best candidate has the smallest worst median over the pair's keypoints; it is
recommended over the source designated today only when it is better by more than ``--margin`` points or
brings the worst median below ``--ratio`` of it: a new source invalidates every recorded demonstration, and
four or five targets per pair cannot resolve less.

    nice .venv/bin/python benchmarks/source_selection.py --categories teapot mug knife
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from affordgen_ops.canonical_store import CanonicalMesh, canonicalise_entry, read_canonical
from affordgen_ops.conventions import BUNDLED_MESH_LIBRARY, KEYPOINTS, TASKS, default_source_key
from affordgen_ops.correspondence import (
    CorrespondenceConfig,
    backend_for,
    config_for,
    prepare_source,
    transfer_keypoints,
)
from affordgen_ops.meshes.catalog import list_meshes

PROJECT_ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Pair:
    """Source category onto target category, with the keypoint names carried (source name, target name)."""

    name: str
    target_category: str
    keypoints: tuple[tuple[str, str], ...]
    designated: str  #: the source key the pipeline uses for this pair today


def pairs_for(category: str) -> list[Pair]:
    """The category onto itself (all its keypoints) and onto every category a task carries it to."""
    out = [Pair(category, category, tuple((k, k) for k in KEYPOINTS[category]), default_source_key(category))]
    for spec in TASKS.values():
        if spec.source_category == category and spec.category != category:
            out.append(Pair(f"{category}->{spec.category}", spec.category,
                            ((spec.source_affording_point, spec.affording_point),
                             (spec.source_function_point, spec.function_point)), spec.source_mesh_key))
    return out


def canonical_library(library: Path, category: str, out: Path) -> dict[str, CanonicalMesh]:
    """Every bundled mesh of ``category`` with keypoints, canonicalised as the ``canonical_meshes`` asset does."""
    meshes = {}
    for entry in list_meshes(library, category):
        folder = out / category / entry.key
        canonicalise_entry(entry, folder)
        canonical = read_canonical(folder)
        if canonical.keypoints:
            meshes[entry.key] = canonical
    return meshes


def score_candidate(source: CanonicalMesh, pairs: list[Pair], library: dict[str, dict[str, CanonicalMesh]],
                    ) -> dict[tuple[str, str], list[float]]:
    """(pair, target keypoint) -> errors (% of diagonal) of ``source``'s points on every other library mesh."""
    errors: dict[tuple[str, str], list[float]] = {}
    source_mesh = source.load_mesh()
    for pair in pairs:
        config = config_for(source.category, pair.target_category, CorrespondenceConfig())
        points = {s: source.keypoints[s] for s, _ in pair.keypoints}
        backend = backend_for(config)
        prepared = prepare_source(source_mesh, points, config, backend)
        for key, target in library[pair.target_category].items():
            if key == source.key:
                continue
            mesh = target.load_mesh()
            result = transfer_keypoints(source_mesh, points, mesh, config, source=prepared, backend=backend)
            diagonal = float(np.linalg.norm(mesh.extents))
            for s, t in pair.keypoints:
                error = np.linalg.norm(result.keypoints[s].canonical - target.keypoints[t]) / diagonal * 100
                errors.setdefault((pair.name, t), []).append(float(error))
    return errors


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--categories", nargs="+", default=["teapot", "mug", "knife"])
    parser.add_argument("--library", type=Path, default=PROJECT_ROOT / BUNDLED_MESH_LIBRARY)
    parser.add_argument("--margin", type=float, default=2.0,
                        help="points of worst median by which a candidate must beat the designated source ...")
    parser.add_argument("--ratio", type=float, default=2 / 3,
                        help="... or the fraction of the designated source's worst median it must get below")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for category in args.categories:
            pairs = pairs_for(category)
            library = {p.target_category: canonical_library(args.library, p.target_category, Path(tmp))
                       for p in pairs}
            columns = [(p.name, t) for p in pairs for _, t in p.keypoints]
            print(f"\n**{category}** (median error, % of diagonal, over the other bundled meshes)\n")
            print("| candidate | " + " | ".join(f"{p} {k}" for p, k in columns) + " |")
            print("| --- " * (len(columns) + 1) + "|")
            medians: dict[str, dict[tuple[str, str], float]] = {}
            for key, candidate in library[category].items():
                if not all(s in candidate.keypoints for p in pairs for s, _ in p.keypoints):
                    continue
                errors = score_candidate(candidate, pairs, library)
                medians[key] = {c: float(np.median(errors[c])) for c in columns}
                print(f"| {key} | " + " | ".join(f"{medians[key][c]:.1f}" for c in columns) + " |", flush=True)
            print()
            for pair in pairs:
                worst = {k: max(m[(pair.name, t)] for _, t in pair.keypoints) for k, m in medians.items()}
                best = min(worst, key=lambda k: worst[k])
                chosen = best
                now = worst.get(pair.designated, np.inf)
                if now - worst[best] <= args.margin and worst[best] >= args.ratio * now:
                    chosen = pair.designated
                print(f"- {pair.name}: recommended {chosen} (worst median {worst[chosen]:.1f} %); best {best} "
                      f"({worst[best]:.1f} %), designated {pair.designated} ({now:.1f} %)")
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
