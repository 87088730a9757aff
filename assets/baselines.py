"""``<task>/baseline_trajectories`` and ``<task>/baseline_episodes``: the DemoGen-style and CPGen-style data.

Statically partitioned by method (``demogen``, ``cpgen``; ``affordgen_ops.baselines.BASELINE_METHODS``):

- ``demogen``: the task's source mesh alone, with its own annotated points, at ``demos`` poses over the
  task's full pose range;
- ``cpgen``: ``demos`` copies of the source mesh stretched per axis over the range of the category's
  canonical boxes (every materialised ``<category>/canonical_meshes`` partition, both splits: only their
  boxes are read), their points moved with the stretch, one pose each.

Both run the trajectories asset's own generation (``generate_for_mesh``) and the episodes asset's own
renderer (``render_episodes``); the copies are meshes of their own under
``<storage>/baseline_meshes/<task>/<method>/seed_<seed>/<name>/``. ``<task>/dataset`` reads the episodes of
its baseline recipes (``demogen_1xN``, ``cpgen_Nx1``) from here (``baseline_dataset_dep``). On a shared
(URL) root the inputs are fetched, the copies' meshes published under their seed folder before the parquets
that name them, and the episodes rendered from the fetched meshes. The whole work is
``affordgen_ops.baselines``; see docs/baselines.md.
"""


import contextlib
from pathlib import Path

import dagster as dg

from affordgen_ops.baselines import BASELINE_METHODS
from affordgen_ops.conventions import DATASET_RECIPES, TaskSpec, baseline_seed
from affordgen_ops.errors import AffordGenError
from affordgen_ops.versioning import code_version
from assets.canonical_meshes import STAGE as CANONICAL_STAGE
from assets.canonical_meshes import canonical_asset_key, png_markdown
from assets.episodes import EpisodesConfig
from assets.failures import one_line_failure
from assets.resources import StorageRoot
from assets.task_assets import SOURCE_STAGE
from assets.trajectories import no_demo_message, outcomes_png

BASELINE_MESHES_STAGE = "baseline_meshes"
BASELINE_TRAJECTORIES_STAGE = "baseline_trajectories"
BASELINE_EPISODES_STAGE = "baseline_episodes"

#: One static partition per baseline method, shared by both baseline assets of every task.
baseline_partitions = dg.StaticPartitionsDefinition(list(BASELINE_METHODS))


class BaselineTrajectoriesConfig(dg.Config):
    """``demos``: attempts (DemoGen-style: poses of the source mesh; CPGen-style: stretched copies, one pose
    each); a recipe of N takes N successful ones, so give a few more than the largest recipe. ``seed`` is the
    user's: the run draws from ``conventions.baseline_seed(method, seed)``, apart from AffordGen's and
    evaluation's seeds. ``simulate = False`` plans only."""

    demos: int = 32
    seed: int = 0
    simulate: bool = True


class BaselineEpisodesConfig(EpisodesConfig):
    """The episodes asset's settings; ``render_source_clouds`` gives a source demonstration recorded without
    camera clouds (``affordgen generate`` records none) its clouds from its states, instead of failing."""

    render_source_clouds: bool = False


def baseline_trajectories_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, BASELINE_TRAJECTORIES_STAGE])


def baseline_episodes_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, BASELINE_EPISODES_STAGE])


def build_baseline_trajectories(task: TaskSpec) -> dg.AssetsDefinition:
    from affordgen_ops.trajectories import GENERATION_MODULES

    @dg.asset(
        key=baseline_trajectories_key(task),
        partitions_def=baseline_partitions,
        group_name=task.key_prefix,
        code_version=code_version(__name__, "affordgen_ops.baselines", *GENERATION_MODULES),
        deps=[
            dg.AssetDep(SOURCE_STAGE, partition_mapping=dg.SpecificPartitionsPartitionMapping([task.name])),
            # CPGen's stretch range spans these boxes (DemoGen's partition reads none of them)
            dg.AssetDep(canonical_asset_key(task.category), partition_mapping=dg.AllPartitionMapping()),
        ],
        description=f"Baseline {task.name} demonstrations, one partition per method: `demogen`, the source mesh "
        f"alone at many poses; `cpgen`, copies of the source mesh stretched over the {task.category} boxes, one "
        f"pose each. The same generation as `{task.key_prefix}/trajectories`; one parquet per mesh under "
        f"`storage/{BASELINE_TRAJECTORIES_STAGE}/{task.key_prefix}/METHOD/MESH/`.\n\n**Needs first:** a recorded "
        f"source demonstration (`{SOURCE_STAGE}/{task.name}` with `episodes: 3`); for `cpgen`, the "
        f"`{task.category}/{CANONICAL_STAGE}` partitions whose boxes the stretch spans.",
    )
    def baseline_trajectories(
        context: dg.AssetExecutionContext, config: BaselineTrajectoriesConfig, storage: StorageRoot
    ) -> dg.MaterializeResult:
        from affordgen_ops.baselines.generate import generate_baseline
        from affordgen_ops.baselines.pictures import stretch_png
        from affordgen_ops.baselines.plans import canonical_boxes
        from affordgen_ops.task_source import source_demo_paths
        from affordgen_ops.trajectories.source import usable_demo

        method = context.partition_key
        meshes_location = storage.location(BASELINE_MESHES_STAGE, task.key_prefix, method, f"seed_{config.seed}")
        try:
            source_dir = storage.input_dir(SOURCE_STAGE, task.name)  # local copies (fetched from a shared root)
            if not any(usable_demo(p) for p in source_demo_paths(source_dir)):
                raise AffordGenError(no_demo_message(task, source_dir))
            boxes = canonical_boxes(storage.input_dirs(CANONICAL_STAGE, task.category)) \
                if method == "cpgen" else None
            with contextlib.ExitStack() as stack:
                # the copies' meshes: kept in place on a local root; on a shared root made in a local folder
                # and published (before the parquets that name them) once every mesh is simulated
                meshes_dir = Path(meshes_location)
                if storage.shared:
                    meshes_dir = stack.enter_context(storage.scratch()) / "meshes"
                with storage.output_dir(BASELINE_TRAJECTORIES_STAGE, task.key_prefix, method) as tmp:
                    # every mesh's parquet and the record, or nothing
                    summary = generate_baseline(method, source_dir, meshes_dir, tmp, config.demos, config.seed,
                                                boxes, simulate=config.simulate, progress=context.log.info)
                    if summary.meshes and len(summary.failed_meshes) == len(summary.meshes):
                        raise AffordGenError(f"{task.name}/{method}: every mesh failed; the first: "
                                             f"{summary.meshes[0]['error']}")
                    if storage.shared:
                        storage.publish(meshes_dir, meshes_location)
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        record = summary.to_json()
        failures: dict[str, int] = {}
        for row in summary.meshes:
            for reason, count in row.get("failures_by_reason", {}).items():
                failures[reason] = failures.get(reason, 0) + count
        # CPGen: the copies' boxes over the category's; DemoGen: the source's poses and outcomes
        png = stretch_png(record, boxes or {}) if method == "cpgen" else outcomes_png(summary.generations[0])
        metadata: dict[str, object] = {
            "method": method,
            "meshes": len(summary.meshes),
            "failed_meshes": dg.MetadataValue.json(summary.failed_meshes),
            "attempts": summary.attempts,
            "successes": summary.successes,
            "yield": record["yield"],
            "failures_by_reason": dg.MetadataValue.json(failures),
            "seed": config.seed,
            "run_seed": baseline_seed(method, config.seed),
            "seconds": round(summary.seconds, 2),
            "path": dg.MetadataValue.path(storage.location(BASELINE_TRAJECTORIES_STAGE, task.key_prefix, method)),
            "meshes_path": dg.MetadataValue.path(meshes_location),
            "picture": png_markdown(png, f"{task.name}/{method}"),
        }
        if summary.plan.stretch is not None:
            metadata["stretch_range"] = dg.MetadataValue.json(summary.plan.stretch.to_json())
            metadata["reference_meshes"] = dg.MetadataValue.json(summary.plan.reference_meshes)
        return dg.MaterializeResult(metadata=metadata)

    return baseline_trajectories


def build_baseline_episodes(task: TaskSpec) -> dg.AssetsDefinition:
    from affordgen_ops.episodes.record import EPISODES_VERSION

    @dg.asset(
        key=baseline_episodes_key(task),
        partitions_def=baseline_partitions,
        group_name=task.key_prefix,
        code_version=f"{EPISODES_VERSION}-{code_version(__name__, 'affordgen_ops.baselines')}",
        deps=[
            dg.AssetDep(baseline_trajectories_key(task)),
            dg.AssetDep(SOURCE_STAGE, partition_mapping=dg.SpecificPartitionsPartitionMapping([task.name])),
        ],
        description=f"Baseline {task.name} point-cloud episodes, one partition per method: every successful "
        f"trajectory of `{task.key_prefix}/{BASELINE_TRAJECTORIES_STAGE}` through the same renderer as "
        f"`{task.key_prefix}/episodes`; one folder per mesh under "
        f"`storage/{BASELINE_EPISODES_STAGE}/{task.key_prefix}/METHOD/MESH/`.",
    )
    def baseline_episodes(
        context: dg.AssetExecutionContext, config: BaselineEpisodesConfig, storage: StorageRoot
    ) -> dg.MaterializeResult:
        from affordgen_ops.baselines.episodes import render_baseline_episodes
        from affordgen_ops.baselines.generate import read_baseline_record
        from affordgen_ops.episodes.render import RenderConfig
        from affordgen_ops.task_source import DEMOS_DIR

        method = context.partition_key
        try:
            # local copies of the inputs (fetched from a shared root, the run's meshes with them)
            trajectories_dir = storage.input_dir(BASELINE_TRAJECTORIES_STAGE, task.key_prefix, method)
            meshes_dir = None  # a local root: the mesh files the parquets name
            if storage.shared:
                seed = read_baseline_record(trajectories_dir)["plan"]["seed"]
                location = storage.location(BASELINE_MESHES_STAGE, task.key_prefix, method, f"seed_{seed}")
                meshes_dir = storage.fetch(location)
                if meshes_dir is None:
                    raise AffordGenError(f"{location}: not published; materialise {BASELINE_TRAJECTORIES_STAGE} "
                                         f"for {method} again")
            source_demos = storage.input_dir(SOURCE_STAGE, task.name) / DEMOS_DIR
            with storage.output_dir(BASELINE_EPISODES_STAGE, task.key_prefix, method) as tmp:
                summaries = render_baseline_episodes(
                    task.name, trajectories_dir, source_demos, tmp,
                    RenderConfig(include_failures=config.include_failures, occlude_goal=config.occlude_goal,
                                 seed=config.seed, render_source_clouds=config.render_source_clouds),
                    progress=lambda i, r: context.log.info(f"{task.name}/{method} episode {r['episode']}: "
                                                           f"{r['frames']} frames"), meshes_dir=meshes_dir)
                if not summaries:
                    raise AffordGenError(f"{storage.location(BASELINE_TRAJECTORIES_STAGE, task.key_prefix, method)}"
                                         f": no successful {method} trajectory to render")
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        metadata: dict[str, object] = {
            "method": method,
            "meshes": len(summaries),
            "episodes": sum(len(s.episodes) for s in summaries),
            "frames": sum(s.frames for s in summaries),
            "seconds": round(sum(s.seconds for s in summaries), 2),
            "path": dg.MetadataValue.path(storage.location(BASELINE_EPISODES_STAGE, task.key_prefix, method)),
        }
        picture = next((s.picture for s in summaries if s.picture is not None), None)
        if picture is not None:
            metadata["frame"] = png_markdown(picture, f"{task.name}/{method}")
        return dg.MaterializeResult(metadata=metadata)

    return baseline_episodes


def build_baseline_assets(task: TaskSpec) -> list[dg.AssetsDefinition]:
    return [build_baseline_trajectories(task), build_baseline_episodes(task)]


def baseline_dataset_dep(task: TaskSpec) -> dg.AssetDep:
    """``<task>/dataset``'s dependency on the baselines' episodes: each baseline recipe (``demogen_1xN``,
    ``cpgen_Nx1``) on its method's partition, the AffordGen recipes on none."""
    mapping = {m: [k for k, r in DATASET_RECIPES.items() if r.method == m] for m in BASELINE_METHODS}
    return dg.AssetDep(baseline_episodes_key(task), partition_mapping=dg.StaticPartitionMapping(mapping))


def baseline_episode_folders(storage: StorageRoot, task: TaskSpec, method: str):
    """The episodes folders of one task's baseline method (what ``<task>/dataset`` reads for its recipes)."""
    from affordgen_ops.baselines.episodes import episode_folders

    folder = storage.input_dir(BASELINE_EPISODES_STAGE, task.key_prefix, method, required=False)
    return episode_folders(folder) if folder is not None else []
