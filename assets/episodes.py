"""``<task>/episodes``: point-cloud training episodes of one task on one mesh, one folder per partition.

Partitioned like ``<task>/trajectories`` (one dynamic partition per mesh of the task's category) and
reading it: adding a mesh renders that mesh's episodes only. Each successful trajectory becomes an MCAP
in the source demonstrations' schema; the goal's points come from the task's source demonstration
(``source_demos``, which must have been recorded with point clouds: ``episodes >= 1``). All the work is
``affordgen_ops.episodes.render.render_episodes``.
"""


import dagster as dg

from affordgen_ops.conventions import TaskSpec
from affordgen_ops.errors import AffordGenError
from assets.canonical_meshes import STAGE as CANONICAL_STAGE
from assets.canonical_meshes import png_markdown
from assets.failures import one_line_failure
from assets.partitions import mesh_partitions
from assets.resources import StorageRoot
from assets.task_assets import SOURCE_STAGE
from assets.trajectories import PARQUET_NAME, TRAJECTORIES_STAGE, trajectories_asset_key

EPISODES_STAGE = "episodes"


class EpisodesConfig(dg.Config):
    """``include_failures`` renders failed trajectories too (marked); ``occlude_goal`` drops goal points the
    rendered robot or object hides; ``seed`` seeds which source frame shows the goal outside the skill."""

    include_failures: bool = False
    occlude_goal: bool = True
    seed: int = 0
    #: "uniform" (the paper) or "unoccluded" (``affordgen_ops.episodes.render.RenderConfig.goal_draw``)
    goal_draw: str = "uniform"
    #: cast every n-th camera pixel each way (2: a quarter of the rays, then 1024 farthest points; 1: all)
    pixel_stride: int = 2


def episodes_asset_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, EPISODES_STAGE])


def build_episodes(task: TaskSpec) -> dg.AssetsDefinition:
    from affordgen_ops.episodes.record import EPISODES_VERSION

    @dg.asset(
        key=episodes_asset_key(task),
        partitions_def=mesh_partitions(task.category),
        group_name=task.key_prefix,
        code_version=EPISODES_VERSION,
        deps=[
            dg.AssetDep(trajectories_asset_key(task)),
            dg.AssetDep(SOURCE_STAGE, partition_mapping=dg.SpecificPartitionsPartitionMapping([task.name])),
        ],
        description=f"{task.name} point-cloud episodes on each {task.category} mesh: the robot and the mesh rendered "
        f"by the front camera from every successful trajectory's recorded states, the goal's points replayed from "
        f"the source demonstration, 1024 points per step; one MCAP per episode under "
        f"`STORAGE/{EPISODES_STAGE}/{task.key_prefix}/MESH/`.",
    )
    def episodes(
        context: dg.AssetExecutionContext, config: EpisodesConfig, storage: StorageRoot
    ) -> dg.MaterializeResult:
        from affordgen_ops.canonical_store import read_canonical
        from affordgen_ops.episodes.render import RenderConfig, render_episodes
        from affordgen_ops.task_source import DEMOS_DIR

        partition = context.partition_key
        try:
            content_hash, mesh_file = None, None  # without a canonical record: the parquet's own mesh_file
            # local copies of the inputs (a shared root's are fetched; a missing optional one is None)
            canonical_dir = storage.input_dir(CANONICAL_STAGE, task.category, partition, required=False)
            if canonical_dir is not None:
                canonical = read_canonical(canonical_dir)
                content_hash, mesh_file = canonical.summary.get("content_hash"), canonical.mesh_path
            trajectories_dir = storage.input_dir(TRAJECTORIES_STAGE, task.key_prefix, partition, required=False)
            parquet = trajectories_dir / PARQUET_NAME if trajectories_dir is not None else None
            if parquet is None or not parquet.is_file():
                raise AffordGenError(f"{storage.location(TRAJECTORIES_STAGE, task.key_prefix, partition, PARQUET_NAME)}"
                                     f": no trajectories for {partition} (materialise "
                                     f"{task.key_prefix}/trajectories for it first)")
            source_dir = storage.input_dir(SOURCE_STAGE, task.name)
            # render_episodes writes its folder atomically itself; a shared root gets it published after
            with storage.output_target(EPISODES_STAGE, task.key_prefix, partition) as out_dir:
                summary = render_episodes(
                    task.name, parquet, source_dir / DEMOS_DIR, out_dir,
                    RenderConfig(include_failures=config.include_failures, occlude_goal=config.occlude_goal,
                                 seed=config.seed, goal_draw=config.goal_draw, pixel_stride=config.pixel_stride),
                    mesh_file=mesh_file, mesh_content_hash=content_hash,
                    progress=lambda i, r: context.log.info(f"{task.name}/{partition} episode {r['episode']}: "
                                                           f"{r['frames']} frames ({i} done)"))
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        metadata: dict[str, object] = {
            "episodes": len(summary.episodes),
            "frames": summary.frames,
            "frames_per_s": round(summary.frames_per_s, 1),
            "seconds": round(summary.seconds, 2),
            "timings_s": dg.MetadataValue.json({k: round(v, 3) for k, v in summary.timings_s.items()}),
            "path": dg.MetadataValue.path(storage.location(EPISODES_STAGE, task.key_prefix, partition)),
            "files": dg.MetadataValue.json([p.name for p in summary.files]),
        }
        if content_hash:
            metadata["content_hash"] = content_hash
        if summary.picture is not None:
            metadata["frame"] = png_markdown(summary.picture, f"{task.name}/{partition}")
        return dg.MaterializeResult(metadata=metadata)

    return episodes
