"""``<task>/evaluation``: closed-loop rollouts of each recipe's ``<task>/policy`` on the source, seen and unseen meshes.

Partitioned like the policy (``assets.partitions.dataset_partitions``), each partition evaluating its own
recipe's policy folder. The meshes are the task's library meshes of its category, split by
``conventions.mesh_split`` (the dataset's own split: unseen meshes have no episode in any dataset), plus the
source mesh for an in-category task. Rollouts start from poses drawn by the evaluation seed
(``conventions.evaluation_seed``, disjoint from generation's), are judged by physics, and are written
under ``<storage>/evaluation/<task>/<recipe>/<group>/<mesh>/``. On a shared (URL) root the policy is
fetched and the recipe's folder, holding this run's groups, published once every group is done. All the work
is ``affordgen_ops.evaluation.evaluate_policy``.
"""

from pathlib import Path

import dagster as dg

from affordgen_ops.conventions import MESH_EXTENSIONS, TaskSpec, mesh_partition_key, mesh_split, source_keys
from affordgen_ops.errors import AffordGenError
from affordgen_ops.storage import join_location
from affordgen_ops.versioning import code_version
from assets.canonical_meshes import png_markdown
from assets.failures import one_line_failure
from assets.partitions import dataset_partitions
from assets.policy import POLICY_STAGE, policy_asset_key
from assets.resources import MeshLibrary, StorageRoot

EVALUATION_STAGE = "evaluation"


class EvaluationConfig(dg.Config):
    """How many meshes and start poses; ``seed`` is the evaluation seed (never a generation seed)."""

    poses: int = 10
    seed: int = 0
    unseen_meshes: int = 4
    seen_meshes: int = 2
    workers: int = 1
    record: bool = True
    #: a folder of mesh files (sidecars beside them) evaluated as the unseen group instead of the library's
    #: unseen meshes, every file in it (``affordgen protocol --eval-meshes``); empty: the library's
    unseen_dir: str = ""
    #: cut every rollout at this many control steps (a smoke test's); 0: the task's own step limit
    max_steps: int = 0


def evaluation_asset_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, EVALUATION_STAGE])


def mesh_files(folder: Path) -> list[Path]:
    """The mesh files of a folder, by name (sidecars and other files left out)."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower().lstrip(".") in MESH_EXTENSIONS) \
        if folder.is_dir() else []


def evaluation_meshes(task: TaskSpec, library: Path, seen: int, unseen: int,
                      unseen_dir: Path | None = None) -> dict[str, list[Path]]:
    """The mesh files of each group: ``source`` (in-category tasks), ``seen`` and ``unseen`` (by key order);
    ``unseen_dir``: every mesh file of that folder is the unseen group instead."""
    files = mesh_files(Path(library) / task.category)
    keyed = {mesh_partition_key(p.name): p for p in files}
    sources = source_keys(task.category)
    groups = {"seen": [keyed[k] for k in sorted(keyed) if k not in sources and mesh_split(k) == "seen"][:seen],
              "unseen": [keyed[k] for k in sorted(keyed) if k not in sources and mesh_split(k) == "unseen"][:unseen]}
    if unseen_dir is not None:
        groups["unseen"] = mesh_files(Path(unseen_dir))
        if not groups["unseen"]:
            raise AffordGenError(f"{unseen_dir}: no mesh file ({', '.join(MESH_EXTENSIONS)}) to evaluate on")
    if task.source_category == task.category and task.source_mesh_key in keyed:
        groups = {"source": [keyed[task.source_mesh_key]], **groups}
    return groups


def _published_name(storage: StorageRoot, location: str, out: Path, path: str) -> str:
    """Where a file written under the local ``out`` ends up: itself on a local root, under ``location`` (the
    published folder's URL) on a shared one."""
    if not storage.shared or not Path(path).is_relative_to(out):
        return path
    return join_location(location, *Path(path).relative_to(out).parts)


def build_evaluation(task: TaskSpec) -> dg.AssetsDefinition:
    @dg.asset(
        key=evaluation_asset_key(task),
        partitions_def=dataset_partitions,
        group_name=task.key_prefix,
        code_version=code_version("assets.evaluation", "affordgen_ops.evaluation", "affordgen_ops.sim"),
        deps=[dg.AssetDep(policy_asset_key(task), partition_mapping=dg.IdentityPartitionMapping())],
        description=f"{task.name} closed-loop success of each recipe's policy on the source, seen and unseen "
        f"meshes (physical verdict, 95 % Wilson intervals), under `STORAGE/{EVALUATION_STAGE}/{task.key_prefix}/`.",
    )
    def evaluation(context: dg.AssetExecutionContext, config: EvaluationConfig, mesh_library: MeshLibrary,
                   storage: StorageRoot) -> dg.MaterializeResult:
        from affordgen_ops.evaluation import PolicySource, evaluate_policy
        from affordgen_ops.evaluation.chart import success_chart_png
        from affordgen_ops.evaluation.meshes import EvaluationMesh, has_ground_truth, mesh_names
        from affordgen_ops.report.results import write_group_summary

        recipe = context.partition_key
        location = storage.location(EVALUATION_STAGE, task.key_prefix, recipe)
        metadata: dict = {"path": dg.MetadataValue.path(location), "seed": config.seed, "poses": config.poses,
                          "unseen_dir": config.unseen_dir}
        try:
            policy_dir = storage.input_dir(POLICY_STAGE, task.key_prefix, recipe)  # fetched from a shared root
            groups = evaluation_meshes(task, mesh_library.path, config.seen_meshes, config.unseen_meshes,
                                       Path(config.unseen_dir) if config.unseen_dir else None)
            # written group by group in place on a local root; on a shared root computed locally and the
            # recipe's folder (this run's groups) published as a whole when every group is done
            with storage.output_target(EVALUATION_STAGE, task.key_prefix, recipe) as out:
                if storage.shared:
                    out.mkdir(parents=True, exist_ok=True)
                for group, paths in groups.items():
                    if not paths:  # asked for none (or the library has none): "not evaluated", never a 0 rate
                        metadata[f"{group}_rollouts"] = 0
                        continue
                    meshes = [EvaluationMesh(n, p, has_ground_truth(p))
                              for n, p in zip(mesh_names(paths), paths, strict=True)]
                    done: list = []
                    total = len(meshes) * config.poses

                    def progress(result, group=group, done=done, total=total) -> None:
                        done.append(result)
                        context.log.info(f"{task.name}/{recipe} {group}: rollout {len(done)}/{total} on "
                                         f"{result.mesh}: {'success' if result.success else ', '.join(result.reasons)}")

                    summary = evaluate_policy(task.name, PolicySource("checkpoint", policy_dir), meshes, config.poses,
                                              config.seed, out / group, config.workers, config.record,
                                              max_steps=config.max_steps or None, progress=progress)
                    report = summary.to_json()
                    write_group_summary(out / group, summary, {  # what the report reads
                        "recipe": recipe, "group": group, "poses": config.poses, "seed": config.seed,
                        "meshes": [str(p) for p in paths], "unseen_dir": config.unseen_dir})
                    metadata[f"{group}_success_rate"] = dg.MetadataValue.float(float(report["success_rate"] or 0.0))
                    metadata[f"{group}_interval_95"] = dg.MetadataValue.json(report["interval_95"])
                    metadata[f"{group}_rollouts"] = report["rollouts"]
                    metadata[f"{group}_summary"] = dg.MetadataValue.json(report)
                    metadata[f"{group}_chart"] = png_markdown(success_chart_png(report["meshes"], f"{task.name} "
                                                                                f"{recipe} {group}"), group)
                    mcaps = [r.mcap for r in summary.results if r.mcap][:3]
                    metadata[f"{group}_mcaps"] = dg.MetadataValue.json(
                        [_published_name(storage, location, out, m) for m in mcaps])
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        return dg.MaterializeResult(metadata=metadata)

    return evaluation
