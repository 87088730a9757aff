"""``<task>/trajectories``: simulation-checked demonstrations of one task on one mesh, one parquet per partition.

Partitioned like ``<task>/keypoint_correspondences`` (one dynamic partition per mesh of the task's
category), with every pose of that mesh inside the partition: adding a mesh generates that mesh only,
and the poses a mesh gets depend on the seed and the mesh alone (``poses.sample_poses``), never on
which other meshes exist. It reads the mesh's canonical record, its transferred keypoints and the task's
source demonstrations; all the work is ``affordgen_ops.trajectories.generate_for_mesh``.

No mesh left behind: a mesh without a success in its ``poses`` gets up to ``retry_poses`` further poses
(``trajectories.retry``), written under ``retries/`` beside the parquet and counted apart from the yield;
a successful one is folded into the parquet (``retry.fold_retries``) so the episodes stage renders it; a
mesh that still has none says why in one line (metadata ``why_no_success``, and the run's log).

A source without a successful demonstration fails the partition with one line saying how to record one
(``source_demos`` records the expert only with ``episodes >= 1``): silently recording the expert here
would make a trajectories run write into another asset's folder, and minutes of simulation would hide
inside a step that is supposed to read its inputs.

Generation is minutes of simulation per mesh, so it is not part of the per-category mesh job that the
library sensor launches; ``<category>_trajectories_job`` (``pipelines.jobs``) runs it per partition.
"""

import io
from pathlib import Path

import dagster as dg

from affordgen_ops.canonical_store import read_canonical
from affordgen_ops.conventions import TaskSpec
from affordgen_ops.errors import AffordGenError
from affordgen_ops.versioning import code_version
from assets.canonical_meshes import STAGE as CANONICAL_STAGE
from assets.canonical_meshes import canonical_asset_key, png_markdown
from assets.failures import one_line_failure
from assets.partitions import mesh_partitions
from assets.resources import StorageRoot
from assets.task_assets import CORRESPONDENCE_STAGE, SOURCE_STAGE

TRAJECTORIES_STAGE = "trajectories"
PARQUET_NAME = "trajectories.parquet"
PICTURE_NAME = "outcomes.png"
RETRIES_DIR = "retries"  #: further poses of a mesh without a success (``trajectories.retry``)


def _leave_no_mesh_behind(task: TaskSpec, demos: list[Path], mesh_path: Path, keypoints, config, summary,
                          partition: str, out_dir: Path):
    """A mesh whose simulated poses all failed: ``config.retry_poses`` further poses (``RetryResult``), or
    None when there is nothing to retry (a success, no simulation, no retries asked for)."""
    if not config.simulate or summary.successes or config.retry_poses < 1:
        return None
    from affordgen_ops.trajectories.retry import retry_other_poses

    out_dir.mkdir(parents=True, exist_ok=True)
    return retry_other_poses(task.name, demos, mesh_path, keypoints, config.seed, config.retry_poses,
                             mesh_name=partition, out_dir=out_dir,
                             earlier=[e.to_json() for e in summary.episodes])


class TrajectoriesConfig(dg.Config):
    """How many poses each mesh gets and the seed they (and the planner, and the simulator) are drawn from.

    The same ``poses`` and ``seed`` give the same poses, plans and recorded states on the same mesh.
    ``simulate = False`` plans only (the parquet then has no observed states and the yield is unchecked).
    """

    poses: int = 10
    seed: int = 0
    simulate: bool = True
    #: a mesh none of whose ``poses`` succeeded gets up to this many further poses, one at a time
    #: (``trajectories.retry``, "no mesh left behind"; written under ``retries/``, not counted in the yield)
    retry_poses: int = 3


def trajectories_asset_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, TRAJECTORIES_STAGE])


def no_demo_message(task: TaskSpec, source_dir: Path) -> str:
    """The one line a partition fails with when there is nothing to replay (what to run is in it)."""
    return (f"{source_dir / 'demos'}: no successful source demonstration of {task.name} to replay; "
            f"materialise source_demos/{task.name} with config episodes >= 1 "
            f"(affordgen pipeline run --category {task.category} --task {task.name} --source-episodes 3 --force)")


def outcomes_png(summary) -> bytes:
    """A top view of the partition's poses: where each attempt started, its yaw, and how it ended.

    Cheap (matplotlib, no rendering of the scene) and tells at a glance whether failures cluster in one
    part of the pose range (a far corner out of the arm's reach, a yaw the grasp cannot take).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    colours = {"success": "tab:green", "ik": "tab:orange", "planning": "tab:purple", "task": "tab:red",
               "planned": "tab:blue"}
    fig, ax = plt.subplots(figsize=(4.2, 3.6), dpi=80)
    seen: set[str] = set()
    for e in summary.episodes:
        label = e.failure_reason or ("success" if e.success else "planned" if e.success is None else "task")
        for pose in e.object_poses or [e.pose]:  # a task of several objects: an arrow per object
            yaw = np.radians(pose.yaw_deg)
            ax.quiver(pose.x, pose.y, np.cos(yaw), np.sin(yaw), color=colours.get(label, "k"), scale=18,
                      width=0.012, label=None if label in seen else label)
            seen.add(label)
    ax.set_aspect("equal")
    ax.margins(0.15)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{summary.task} {summary.mesh}: {summary.successes}/{summary.attempts}", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def build_trajectories(task: TaskSpec) -> dg.AssetsDefinition:
    from affordgen_ops.trajectories import GENERATION_MODULES

    @dg.asset(
        key=trajectories_asset_key(task),
        partitions_def=mesh_partitions(task.category),
        group_name=task.key_prefix,
        code_version=code_version(__name__, *GENERATION_MODULES),
        deps=[
            dg.AssetDep(canonical_asset_key(task.category)),
            dg.AssetDep(dg.AssetKey([task.key_prefix, CORRESPONDENCE_STAGE])),
            dg.AssetDep(SOURCE_STAGE, partition_mapping=dg.SpecificPartitionsPartitionMapping([task.name])),
        ],
        description=f"{task.name} demonstrations on each {task.category} mesh: the source demonstration replayed "
        f"through the mesh's transferred {task.affording_point}/{task.function_point} at random poses, planned "
        f"transitions, every trajectory run in the simulator; successes and failures (with their reasons) in "
        f"one parquet per mesh under `storage/{TRAJECTORIES_STAGE}/{task.key_prefix}/MESH/`.\n\n"
        f"**Needs first:** a recorded source demonstration: materialise the `{task.name}` partition of "
        f"`{SOURCE_STAGE}` with config `episodes: 3` (its default, 0, records none), and this mesh's "
        f"`{task.key_prefix}/{CORRESPONDENCE_STAGE}`. `affordgen pipeline demo` does both.",
    )
    def trajectories(
        context: dg.AssetExecutionContext, config: TrajectoriesConfig, storage: StorageRoot
    ) -> dg.MaterializeResult:
        from affordgen_ops.task_source import source_demo_paths
        from affordgen_ops.trajectories.generate import GenerationConfig, check_generated, generate_for_mesh
        from affordgen_ops.trajectories.source import usable_demo
        from affordgen_ops.trajectories.targets import keypoints_from_correspondence

        partition = context.partition_key
        try:
            check_generated(task.name)
            if config.poses < 1:
                raise AffordGenError(f"{task.name}/{partition}: poses must be at least 1, not {config.poses}")
            source_dir = storage.input_dir(SOURCE_STAGE, task.name)  # local copies (fetched from a shared root)
            target = read_canonical(storage.input_dir(CANONICAL_STAGE, task.category, partition))
            keypoints = keypoints_from_correspondence(
                storage.input_dir(CORRESPONDENCE_STAGE, task.key_prefix, partition) / "correspondence.json",
                task.name)
            demos = [p for p in source_demo_paths(source_dir) if usable_demo(p)]
            if not demos:
                raise AffordGenError(no_demo_message(task, source_dir))

            def progress(i: int, n: int, outcome) -> None:
                state = "success" if outcome.success else (outcome.failure_reason or "planned")
                context.log.info(f"{task.name}/{partition} pose {i + 1}/{n}: {state} {outcome.failure_detail}")

            # the parquet and its picture, or nothing (renamed into place, or published to a shared root)
            with storage.output_dir(TRAJECTORIES_STAGE, task.key_prefix, partition) as tmp:
                summary = generate_for_mesh(
                    task.name, demos, target.mesh_path, keypoints, config.poses, config.seed, tmp / PARQUET_NAME,
                    mesh_name=partition, config=GenerationConfig(simulate=config.simulate), progress=progress)
                png = outcomes_png(summary)
                (tmp / PICTURE_NAME).write_bytes(png)
                retry = _leave_no_mesh_behind(task, demos, target.mesh_path, keypoints, config, summary,
                                              partition, tmp / RETRIES_DIR)
                if retry is not None and retry.successes:  # the rescue reaches the episodes stage
                    from affordgen_ops.trajectories.retry import fold_retries

                    fold_retries(tmp / PARQUET_NAME, [Path(p) for p in retry.parquets])
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        failures = dict(summary.failures_by_reason)
        metadata: dict[str, object] = {
            "content_hash": target.summary["content_hash"],
            "yield": round(summary.yield_, 4),
            "attempts": summary.attempts,
            "successes": summary.successes,
            "failures_by_reason": dg.MetadataValue.json(failures),
            **{f"failures_{reason}": count for reason, count in failures.items()},
            "simulated": summary.simulated,
            "poses": config.poses,
            "seed": config.seed,
            "seconds": round(summary.seconds, 2),
            "timings_s": dg.MetadataValue.json({k: round(v, 3) for k, v in summary.timings_s.items()}),
            "pose_coverage": dg.MetadataValue.json({k: round(v, 3) for k, v in summary.pose_coverage.items()}),
            "source_demos": dg.MetadataValue.json([p.name for p in demos]),
            "parquet": dg.MetadataValue.path(storage.location(TRAJECTORIES_STAGE, task.key_prefix, partition,
                                                              PARQUET_NAME)),
            "outcomes": png_markdown(png, f"{task.name}/{partition}"),
        }
        if retry is not None:
            metadata["retry_attempts"] = retry.attempts
            metadata["retry_successes"] = retry.successes
            metadata["retry_parquets"] = dg.MetadataValue.json(
                [storage.location(TRAJECTORIES_STAGE, task.key_prefix, partition, RETRIES_DIR, Path(p).name)
                 for p in retry.parquets])
            if retry.why:
                metadata["why_no_success"] = retry.why
                context.log.warning(f"{task.name}/{partition}: {retry.why}")
        return dg.MaterializeResult(metadata=metadata)

    return trajectories
