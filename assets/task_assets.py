"""Per-task assets from one factory: a new task is a new ``TaskSpec`` in conventions, not new asset code.

``source_demos`` has a static partition per task and is the root of that task's lineage (the source
demonstration is an input, like a human teleoperation). Each task's mesh-partitioned assets
(``<task>/keypoint_correspondences``, ...) read their own task's partition of it through
``SpecificPartitionsPartitionMapping``, so a new source for a task recomputes that task's partitions and
no other task's, and a new mesh recomputes only its own partition.
"""

import json
from pathlib import Path

import dagster as dg

from affordgen_ops.canonical_store import read_canonical
from affordgen_ops.conventions import TASKS, TaskSpec
from affordgen_ops.correspondence import (
    CorrespondenceConfig,
    config_for_aligned,
    correspondence_png,
    transfer_keypoints,
)
from affordgen_ops.correspondence import code_version as correspondence_code_version
from affordgen_ops.errors import AffordGenError
from affordgen_ops.previews import render_views_png
from affordgen_ops.storage import atomic_directory
from affordgen_ops.task_source import (
    DEMOS_DIR,
    prepare_task_source,
    read_task_source,
    record_task_demos,
    source_entry,
    task_spec,
)
from assets.canonical_meshes import STAGE as CANONICAL_STAGE
from assets.canonical_meshes import canonical_asset_key, png_markdown
from pipelines.partitions import mesh_partitions
from pipelines.resources import MeshLibrary, StorageRoot

SOURCE_STAGE = "source_demos"
CORRESPONDENCE_STAGE = "keypoint_correspondences"
task_partitions = dg.StaticPartitionsDefinition(list(TASKS))


class SourceDemosConfig(dg.Config):
    """Which library mesh is the task's source, and how many expert episodes to record on it.

    ``episodes = 0`` (the default) prepares the source mesh and points only, without the simulator;
    ``episodes >= 1`` records the expert on it (a cross-category task records its source task's
    expert: mug-pour replays a teapot-pour demonstration, as in the paper).
    """

    source_key: str = ""
    episodes: int = 0
    seed: int = 0


@dg.asset(
    key=SOURCE_STAGE,
    partitions_def=task_partitions,
    group_name="sources",
    code_version="2",
    description="Each task's source: its source mesh in canonical pose, the annotated affording and function "
    "points, and the recorded source demonstrations. Files under <storage>/source_demos/<task>/.",
)
def source_demos(
    context: dg.AssetExecutionContext, config: SourceDemosConfig, mesh_library: MeshLibrary, storage: StorageRoot
) -> dg.MaterializeResult:
    task = task_spec(context.partition_key)
    out_dir = storage.stage_dir(SOURCE_STAGE, task.name)
    try:
        entry = source_entry(task, mesh_library.path, config.source_key or None)
        with atomic_directory(out_dir) as tmp:  # the whole source, or nothing (the previous one stays)
            prepared = prepare_task_source(task, entry, tmp)
            recorded = record_task_demos(prepared, tmp, config.episodes, config.seed, context.log.info)
        source = read_task_source(out_dir)
    except AffordGenError as exc:
        context.log.error(str(exc))
        raise dg.Failure(description=str(exc), allow_retries=False) from None
    demo_name = Path(recorded["source_demo"]).name if recorded.get("source_demo") else None
    png = render_views_png(source.load_mesh(), source.keypoints_for_target(), title=f"{task.name} source")
    return dg.MaterializeResult(
        metadata={
            "content_hash": source.canonical.summary["content_hash"],
            "source_file": dg.MetadataValue.path(str(entry.path)),
            "source_key": entry.key,
            "affording_point": dg.MetadataValue.json(source.affording_point.tolist()),
            "function_point": dg.MetadataValue.json(source.function_point.tolist()),
            "preview": png_markdown(png, f"{task.name} source"),
            "source_task": task.source_task,
            "episodes": recorded.get("num_episodes", 0),
            "expert_success_rate": float(recorded.get("success_rate", 0.0)),
            "source_demo": dg.MetadataValue.path(str(out_dir / DEMOS_DIR / demo_name) if demo_name else "none"),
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
    #: "vote" or "anchors"; unset: the category's (``correspondence.ANCHOR_PLACEMENT``)
    placement: str | None = CorrespondenceConfig.placement

    def to_library(self) -> CorrespondenceConfig:
        return CorrespondenceConfig(backend=self.backend, layer=self.layer, n_views=self.n_views,
                                    m_neighbours=self.m_neighbours, image_size=self.image_size,
                                    placement=self.placement)


#: Camera elevations used when a keypoint lies where the default rig cannot see it (a shoe's sole).
ELEVATIONS_WITH_BELOW = (20.0, 50.0, -40.0)


def _transfer_with_views_from_below(context, source_mesh, source_keypoints, target_mesh, config, raw_to_canonical):
    """The transfer with the measured default rig; a keypoint no default camera sees (the underside of a
    sole) gets a rig that also looks from below, rather than failing the partition."""
    try:
        return transfer_keypoints(source_mesh, source_keypoints, target_mesh, config,
                                  target_raw_to_canonical=raw_to_canonical)
    except AffordGenError as exc:
        if "no source neighbour is visible" not in str(exc):
            raise
        context.log.info(f"{exc}; retrying with cameras below the object too")
        return transfer_keypoints(source_mesh, source_keypoints, target_mesh,
                                  config.replace(elevations_deg=ELEVATIONS_WITH_BELOW),
                                  target_raw_to_canonical=raw_to_canonical)


def build_keypoint_correspondences(task: TaskSpec) -> dg.AssetsDefinition:
    @dg.asset(
        key=[task.key_prefix, CORRESPONDENCE_STAGE],
        partitions_def=mesh_partitions(task.category),
        group_name=task.key_prefix,
        code_version=correspondence_code_version(task.source_category, task.category),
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
            # the source arrives already turned into the target's frame (TaskSource.alignment)
            library_config = config_for_aligned(task.source_category, task.category, config.to_library())
            result = _transfer_with_views_from_below(
                context, source.load_mesh(), source.keypoints_for_target(), target_mesh, library_config,
                target.raw_to_canonical,
            )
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
