"""``<task>/dataset``: one DP3 zarr store per training-set recipe, from the task's episodes.

Statically partitioned by recipe (``assets.partitions.dataset_partitions``, ``conventions.DATASET_RECIPES``)
and reading every partition of ``<task>/episodes``. The recipe's method picks the episodes
(``affordgen_ops.episodes.dataset.SELECTORS``: ``affordgen`` takes seen meshes x episodes per mesh, by
stable hash); the store is ``<storage>/dataset/<task>/<recipe>/dataset.zarr``. It reads episode files only.
On a shared (URL) root every published episodes folder is fetched first (selection reads their records) and
the recipe's folder is published once the store is written.
"""


import dagster as dg

from affordgen_ops.baselines import BASELINE_METHODS
from affordgen_ops.conventions import DATASET_RECIPES, TaskSpec, mesh_split
from affordgen_ops.errors import AffordGenError
from assets.baselines import baseline_dataset_dep, baseline_episode_folders
from assets.episodes import EPISODES_STAGE, episodes_asset_key
from assets.failures import one_line_failure
from assets.partitions import dataset_partitions
from assets.resources import StorageRoot

DATASET_STAGE = "dataset"
STORE_NAME = "dataset.zarr"


class DatasetConfig(dg.Config):
    """``seed`` orders the meshes and episodes the recipe takes (a stable hash of it and their keys)."""

    seed: int = 0


def dataset_asset_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, DATASET_STAGE])


def build_dataset(task: TaskSpec) -> dg.AssetsDefinition:
    @dg.asset(
        key=dataset_asset_key(task),
        partitions_def=dataset_partitions,
        group_name=task.key_prefix,
        code_version="1",
        deps=[dg.AssetDep(episodes_asset_key(task), partition_mapping=dg.AllPartitionMapping()),
              baseline_dataset_dep(task)],  # the baseline recipes' episodes (assets/baselines.py)
        description=f"{task.name} training sets, one per recipe: the recipe's episodes of the seen meshes in one "
        f"zarr store in DP3's layout under `STORAGE/{DATASET_STAGE}/{task.key_prefix}/RECIPE/{STORE_NAME}`.",
    )
    def dataset(
        context: dg.AssetExecutionContext, config: DatasetConfig, storage: StorageRoot
    ) -> dg.MaterializeResult:
        from affordgen_ops.episodes.dataset import episode_refs, export_dataset, select_for_recipe
        from affordgen_ops.episodes.folder import RECORD_NAME

        recipe = DATASET_RECIPES[context.partition_key]
        store_location = storage.location(DATASET_STAGE, task.key_prefix, recipe.key, STORE_NAME)
        try:
            # local copies of every mesh's episodes (read in place locally, fetched from a shared root)
            if recipe.method in BASELINE_METHODS:  # demogen_1xN / cpgen_Nx1: the baselines' own episodes
                folders = baseline_episode_folders(storage, task, recipe.method)
            else:
                folders = [p for p in storage.input_dirs(EPISODES_STAGE, task.key_prefix)
                           if (p / RECORD_NAME).is_file()]
            refs = episode_refs(folders, task.name)
            chosen = select_for_recipe(refs, recipe, config.seed)
            meshes = sorted({p.name for p in folders})
            split = {"seen": sorted(m for m in meshes if mesh_split(m) == "seen"),
                     "unseen": sorted(m for m in meshes if mesh_split(m) == "unseen"),
                     "train": sorted({r.mesh for r in chosen})}
            # export_dataset writes the store atomically itself; a shared root gets its folder published after
            with storage.output_target(DATASET_STAGE, task.key_prefix, recipe.key) as folder:
                summary = export_dataset(
                    chosen, folder / STORE_NAME, task.name,
                    {"recipe": {"key": recipe.key, "method": recipe.method, "meshes": recipe.meshes,
                                "demos_per_mesh": recipe.demos_per_mesh, "seed": config.seed}, "split": split},
                    progress=lambda i, n: context.log.info(f"{task.name}/{recipe.key}: episode {i}/{n}"))
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        return dg.MaterializeResult(metadata={
            "path": dg.MetadataValue.path(store_location),
            "episodes": summary.episodes,
            "frames": summary.frames,
            "meshes": dg.MetadataValue.json(summary.meshes),
            "recipe": recipe.key,
        })

    return dataset
