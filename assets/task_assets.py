"""Per-task assets from one factory: a new task is a new ``TaskSpec`` in conventions, not new asset code.

``source_demos`` has a static partition per task and is the root of that task's lineage (the source
demonstration is an input, like a human teleoperation). Each task's mesh-partitioned assets
(``<task>/keypoint_correspondences``, ...) read their own task's partition of it through
``SpecificPartitionsPartitionMapping``, so a new source for a task recomputes that task's partitions and
no other task's, and a new mesh recomputes only its own partition.
"""

import json

import dagster as dg

from affordgen_ops.canonical_store import read_canonical
from affordgen_ops.conventions import TASKS, TaskSpec
from affordgen_ops.correspondence import CorrespondenceConfig, correspondence_png, transfer_keypoints
from affordgen_ops.errors import AffordGenError
from affordgen_ops.previews import render_views_png
from affordgen_ops.storage import atomic_directory
from affordgen_ops.task_source import prepare_task_source, read_task_source, source_entry, task_spec
from assets.canonical_meshes import STAGE as CANONICAL_STAGE
from assets.canonical_meshes import canonical_asset_key, png_markdown
from pipelines.partitions import mesh_partitions
from pipelines.resources import MeshLibrary, StorageRoot

SOURCE_STAGE = "source_demos"
CORRESPONDENCE_STAGE = "keypoint_correspondences"
task_partitions = dg.StaticPartitionsDefinition(list(TASKS))


class SourceDemosConfig(dg.Config):
    """Which library mesh is the task's source (its category's designated one when empty)."""

    source_key: str = ""


@dg.asset(
    key=SOURCE_STAGE,
    partitions_def=task_partitions,
    group_name="sources",
    code_version="1",
    description="Each task's source: its source mesh in canonical pose, the annotated affording and function "
    "points, and the recorded source demonstrations. Files under <storage>/source_demos/<task>/.",
)
def source_demos(
    context: dg.AssetExecutionContext, config: SourceDemosConfig, mesh_library: MeshLibrary, storage: StorageRoot
) -> dg.MaterializeResult:
    task = task_spec(context.partition_key)
    try:
        entry = source_entry(task, mesh_library.path, config.source_key or None)
        source = prepare_task_source(task, entry, storage.stage_dir(SOURCE_STAGE, task.name))
    except AffordGenError as exc:
        context.log.error(str(exc))
        raise dg.Failure(description=str(exc), allow_retries=False) from None
    png = render_views_png(source.load_mesh(), source.keypoints_for_target(), title=f"{task.name} source")
    return dg.MaterializeResult(
        metadata={
            "content_hash": source.canonical.summary["content_hash"],
            "source_file": dg.MetadataValue.path(str(entry.path)),
            "source_key": entry.key,
            "affording_point": dg.MetadataValue.json(source.affording_point.tolist()),
            "function_point": dg.MetadataValue.json(source.function_point.tolist()),
            "preview": png_markdown(png, f"{task.name} source"),
        },
        data_version=dg.DataVersion(source.canonical.summary["content_hash"][:16]),
    )


class CorrespondenceRunConfig(dg.Config):
    """The transfer's knobs; defaults are ``CorrespondenceConfig``'s, chosen by measurement."""

    backend: str = CorrespondenceConfig.backend
    layer: int = CorrespondenceConfig.layer
    n_views: int = CorrespondenceConfig.n_views
    m_neighbours: int = CorrespondenceConfig.m_neighbours
    image_size: int = CorrespondenceConfig.image_size

    def to_library(self) -> CorrespondenceConfig:
        return CorrespondenceConfig(backend=self.backend, layer=self.layer, n_views=self.n_views,
                                    m_neighbours=self.m_neighbours, image_size=self.image_size)


def build_keypoint_correspondences(task: TaskSpec) -> dg.AssetsDefinition:
    @dg.asset(
        key=[task.key_prefix, CORRESPONDENCE_STAGE],
        partitions_def=mesh_partitions(task.category),
        group_name=task.key_prefix,
        code_version="1",
        deps=[
            dg.AssetDep(canonical_asset_key(task.category)),
            dg.AssetDep(SOURCE_STAGE, partition_mapping=dg.SpecificPartitionsPartitionMapping([task.name])),
        ],
        description=f"The {task.name} source's {task.source_affording_point}/{task.source_function_point} carried "
        f"onto each {task.category} mesh by multi-view rendering and feature matching.",
    )
    def keypoint_correspondences(
        context: dg.AssetExecutionContext, config: CorrespondenceRunConfig, storage: StorageRoot
    ) -> dg.MaterializeResult:
        partition = context.partition_key
        try:
            source = read_task_source(storage.stage_dir(SOURCE_STAGE, task.name))
            target = read_canonical(storage.stage_dir(CANONICAL_STAGE, task.category, partition))
            target_mesh = target.load_mesh()
            result = transfer_keypoints(source.load_mesh(), source.keypoints_for_target(), target_mesh,
                                        config.to_library(), target_raw_to_canonical=target.raw_to_canonical)
        except AffordGenError as exc:
            context.log.error(str(exc))
            raise dg.Failure(description=str(exc), allow_retries=False) from None
        transferred = {name: kp.canonical for name, kp in result.keypoints.items()}
        png = correspondence_png(source.load_mesh(), source.keypoints_for_target(), target_mesh, transferred,
                                 title=f"{task.name} {partition}")
        record = {"task": task.name, "mesh": partition, "content_hash": target.summary["content_hash"],
                  **result.to_json(votes=True)}
        with atomic_directory(storage.stage_dir(CORRESPONDENCE_STAGE, task.key_prefix, partition)) as tmp:
            (tmp / "correspondence.json").write_text(json.dumps(record, indent=1) + "\n")
            (tmp / "picture.png").write_bytes(png)
        metadata: dict[str, object] = {
            "content_hash": target.summary["content_hash"],
            "flip": result.flip,
            "backend": result.backend_description,
            "seconds": round(result.timings_s.get("total_s", 0.0), 2),
            "picture": png_markdown(png, f"{task.name}/{partition}"),
        }
        for name, kp in result.keypoints.items():
            metadata[f"{name}_canonical"] = dg.MetadataValue.json([round(float(c), 5) for c in kp.canonical])
            metadata[f"{name}_confidence"] = round(float(kp.confidence), 3)
        for name, truth in target.keypoints.items():
            if name in result.keypoints:
                error = float(((result.keypoints[name].canonical - truth) ** 2).sum() ** 0.5)
                metadata[f"{name}_error_vs_sidecar"] = round(error / float(target.summary["bbox_diagonal_m"]), 4)
        return dg.MaterializeResult(metadata=metadata)

    return keypoint_correspondences


def build_task_assets(task: TaskSpec) -> list[dg.AssetsDefinition]:
    return [build_keypoint_correspondences(task)]
