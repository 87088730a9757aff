"""Per-task assets from one factory: a new task is a new ``TaskSpec`` in conventions, not new asset code.

``source_demos`` has a static partition per task and is the root of that task's lineage (the source
demonstration is an input, like a human teleoperation). Each task's mesh-partitioned assets
(``<task>/keypoint_correspondences``, ...) read their own task's partition of it through
``SpecificPartitionsPartitionMapping``, so a new source for a task recomputes that task's partitions and
no other task's, and a new mesh recomputes only its own partition.
"""

import json
import shutil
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
from affordgen_ops.task_source import (
    DEMOS_DIR,
    prepare_task_source,
    read_task_source,
    record_task_demos,
    source_demo_paths,
    source_entry,
    task_spec,
)
from affordgen_ops.versioning import code_version
from assets.canonical_meshes import STAGE as CANONICAL_STAGE
from assets.canonical_meshes import canonical_asset_key, png_markdown
from assets.partitions import mesh_partitions
from assets.resources import MeshLibrary, StorageRoot

SOURCE_STAGE = "source_demos"
CORRESPONDENCE_STAGE = "keypoint_correspondences"
task_partitions = dg.StaticPartitionsDefinition(list(TASKS))


class SourceDemosConfig(dg.Config):
    """Which library mesh is the task's source, and how many expert episodes to record on it.

    ``episodes = 0`` (the default) prepares the source mesh and points and records nothing: demonstrations
    recorded before stay (never deleted by a default). ``episodes >= 1`` records that many expert episodes
    anew (a cross-category task records its source task's expert: mug-pour replays a teapot-pour
    demonstration, as in the paper); ``<task>/trajectories`` needs at least one.
    """

    source_key: str = ""
    episodes: int = 0
    seed: int = 0
    #: render the camera's point clouds into the demonstrations (generation does not read them; minutes
    #: per episode on the software Vulkan device)
    point_clouds: bool = True


@dg.asset(
    key=SOURCE_STAGE,
    partitions_def=task_partitions,
    group_name="sources",
    code_version=code_version(__name__, "affordgen_ops.task_source", "affordgen_ops.experts"),
    description="Each task's source: its source mesh in canonical pose, the annotated affording and function "
    "points, and the recorded source demonstrations. Files under `storage/source_demos/TASK/`.\n\n"
    "**Before generating:** `TASK/trajectories` replays these demonstrations, so materialise this "
    "partition once with config `episodes: 3` (or `affordgen pipeline demo`); with the default "
    "`episodes: 0` it records none and keeps those recorded before.",
)
def source_demos(
    context: dg.AssetExecutionContext, config: SourceDemosConfig, mesh_library: MeshLibrary, storage: StorageRoot
) -> dg.MaterializeResult:
    task = task_spec(context.partition_key)
    out_location = storage.location(SOURCE_STAGE, task.name)
    try:
        entry = source_entry(task, mesh_library.path, config.source_key or None)
        # the previous source (a local copy on a shared root; its own folder on a local one)
        previous_dir = storage.input_dir(SOURCE_STAGE, task.name, required=False)
        previous = _recorded_source(previous_dir) if previous_dir is not None else None
        # the whole source, or nothing (the previous one stays): renamed into place, or published
        with storage.output_dir(SOURCE_STAGE, task.name) as tmp:
            prepared = prepare_task_source(task, entry, tmp)
            if config.episodes <= 0 and previous is not None:
                recorded = _keep_recorded_demos(task, previous_dir, previous, prepared, tmp, context.log.info)
            else:
                recorded = record_task_demos(prepared, tmp, config.episodes, config.seed, context.log.info,
                                             point_cloud=config.point_clouds)
        source = read_task_source(storage.input_dir(SOURCE_STAGE, task.name))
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
            "episodes_kept": bool(recorded.get("kept", False)),
            "expert_success_rate": float(recorded.get("success_rate", 0.0)),
            "source_demo": dg.MetadataValue.path(f"{out_location}/{DEMOS_DIR}/{demo_name}" if demo_name else "none"),
            "next_step": dg.MetadataValue.md(
                f"{recorded.get('num_episodes', 0)} demonstration(s): `{task.key_prefix}/trajectories` can run."
                if demo_name else
                f"**No demonstration recorded**: `{task.key_prefix}/trajectories` cannot run until this partition "
                "is materialised with config `episodes: 3`."),
        },
        data_version=dg.DataVersion(source.canonical.summary["content_hash"][:16]),
    )


def _recorded_source(out_dir: Path) -> tuple[str | None, list[Path]] | None:
    """(source mesh content hash, recorded demonstrations) already in ``out_dir``, if it has demonstrations;
    the hash is None for demonstrations without a source record (``affordgen demo record`` wrote them)."""
    demos = source_demo_paths(out_dir)
    if not demos:
        return None
    try:
        return read_task_source(out_dir).canonical.summary["content_hash"], demos
    except AffordGenError:
        return None, demos


def _keep_recorded_demos(task: TaskSpec, out_dir: Path, previous: tuple[str | None, list[Path]], prepared,
                         tmp: Path, log) -> dict:
    """``episodes = 0`` never deletes demonstrations: the recorded ones move into the new source unchanged, as
    long as they were recorded on the same source mesh (else one line says how to record new ones)."""
    content_hash, demos = previous
    if content_hash is not None and prepared.canonical.summary["content_hash"] != content_hash:
        raise AffordGenError(
            f"{out_dir / DEMOS_DIR}: the source mesh of {task.name} changed since its {len(demos)} demonstration(s) "
            "were recorded; materialise source_demos with config episodes >= 1 to record new ones "
            "(or delete that folder to drop them)")
    (tmp / DEMOS_DIR).mkdir(parents=True, exist_ok=True)
    for demo in demos:
        shutil.copy2(demo, tmp / DEMOS_DIR / demo.name)
    log(f"kept the {len(demos)} recorded demonstration(s) of {task.name} (config episodes = 0 records none)")
    return {"num_episodes": len(demos), "kept": True, "source_demo": str(demos[0])}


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
        # the placement's own version (a change to one placement marks stale only what it places) + the code's
        code_version=f"{correspondence_code_version(task.source_category, task.category)}-"
                     f"{code_version(__name__, 'affordgen_ops.correspondence')}",
        deps=[
            dg.AssetDep(canonical_asset_key(task.category)),
            dg.AssetDep(SOURCE_STAGE, partition_mapping=dg.SpecificPartitionsPartitionMapping([task.name])),
        ],
        description=f"The {task.name} source's {task.source_affording_point}/{task.source_function_point} carried "
        f"onto each {task.category} mesh by multi-view rendering and feature matching. Files under "
        f"`storage/{CORRESPONDENCE_STAGE}/{task.key_prefix}/MESH/`.\n\n**Needs first:** `{task.category}/"
        f"{CANONICAL_STAGE}` for the mesh and the `{task.name}` partition of `{SOURCE_STAGE}`.",
    )
    def keypoint_correspondences(
        context: dg.AssetExecutionContext, config: CorrespondenceRunConfig, storage: StorageRoot
    ) -> dg.MaterializeResult:
        partition = context.partition_key
        try:
            source = read_task_source(storage.input_dir(SOURCE_STAGE, task.name))
            target = read_canonical(storage.input_dir(CANONICAL_STAGE, task.category, partition))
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
        with storage.output_dir(CORRESPONDENCE_STAGE, task.key_prefix, partition) as tmp:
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
