"""Which of a baseline run's episodes a dataset recipe takes (registered in ``episodes.dataset.SELECTORS``).

A baseline's recipe has the same budget as the AffordGen recipe it is compared with (``conventions.
DATASET_RECIPES``): ``demogen_1xN`` takes N successful episodes of the source mesh, ``cpgen_Nx1`` one
successful episode of each of N stretched copies. Both order by a stable hash of the seed and the names,
never by listing order. There is no seen/unseen split to apply: none of these meshes is a library mesh.
"""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING

from affordgen_ops.errors import AffordGenError

if TYPE_CHECKING:
    from affordgen_ops.conventions import DatasetRecipe
    from affordgen_ops.episodes.dataset import EpisodeRef


def _stable(*parts: object) -> str:
    return hashlib.sha256(":".join(map(str, parts)).encode()).hexdigest()


def select_meshes_by_demos(refs: list[EpisodeRef], recipe: DatasetRecipe, seed: int = 0) -> list[EpisodeRef]:
    """``recipe.meshes`` meshes with ``recipe.demos_per_mesh`` successful episodes each, stable-hash ordered."""
    by_mesh: dict[str, list[EpisodeRef]] = {}
    for ref in refs:
        if ref.record.get("success", True):
            by_mesh.setdefault(ref.mesh, []).append(ref)
    usable = sorted((m for m, r in by_mesh.items() if len(r) >= recipe.demos_per_mesh), key=lambda m: _stable(seed, m))
    if len(usable) < recipe.meshes:
        most = max((len(r) for r in by_mesh.values()), default=0)
        raise AffordGenError(
            f"recipe {recipe.key} needs {recipe.meshes} mesh(es) with {recipe.demos_per_mesh} successful episode(s) "
            f"each; {len(usable)} of the {len(by_mesh)} rendered {recipe.method} mesh(es) have that (the most on one: "
            f"{most}); materialise baseline_trajectories/{recipe.method} with more demos, then baseline_episodes")
    out: list[EpisodeRef] = []
    for mesh in usable[: recipe.meshes]:
        out += sorted(by_mesh[mesh], key=lambda r: _stable(seed, mesh, r.record["episode"]))[: recipe.demos_per_mesh]
    return out


def select_demogen(refs: list[EpisodeRef], recipe: DatasetRecipe, seed: int = 0) -> list[EpisodeRef]:
    if recipe.meshes != 1:
        raise AffordGenError(f"recipe {recipe.key}: a DemoGen-style set has the source mesh alone (1 x N)")
    return select_meshes_by_demos(refs, recipe, seed)


def select_cpgen(refs: list[EpisodeRef], recipe: DatasetRecipe, seed: int = 0) -> list[EpisodeRef]:
    if recipe.demos_per_mesh != 1:
        raise AffordGenError(f"recipe {recipe.key}: a CPGen-style set has one episode per stretched copy (N x 1)")
    return select_meshes_by_demos(refs, recipe, seed)


#: The baselines' selectors, by method.
BASELINE_SELECTORS = {"demogen": select_demogen, "cpgen": select_cpgen}
