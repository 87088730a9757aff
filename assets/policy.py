"""``<task>/policy``: one DP3 policy per training-set recipe, trained on ``<task>/dataset``'s zarr store.

Partitioned like ``<task>/dataset`` (``assets.partitions.dataset_partitions``, one static partition per
``conventions.DATASET_RECIPES`` key), each partition reading its own recipe's store. The policy folder
``<storage>/policy/<task>/<recipe>/`` (safetensors weights, config, normaliser, training record, loss
curve) replaces the old one whole, only once training has finished. A run that is stopped keeps its
checkpoints under ``<storage>/policy_checkpoints/<task>/<recipe>/<config+data hash>/`` and the next run of
the same config on the same store resumes from them. On a shared (URL) root the store is fetched, the
policy folder published once training has finished, and each checkpoint published as it is written
(``CheckpointMirror``), so a run resumed on any machine starts from the last one. All the work is
``affordgen_ops.policy.train``.
"""

import contextlib
import shutil
from pathlib import Path

import dagster as dg

from affordgen_ops.conventions import TaskSpec
from affordgen_ops.errors import AffordGenError
from affordgen_ops.storage import COMPLETE_MARKER, join_location, write_bytes_atomic
from affordgen_ops.versioning import code_version
from assets.canonical_meshes import png_markdown
from assets.failures import one_line_failure
from assets.partitions import dataset_partitions
from assets.resources import StorageRoot

POLICY_STAGE = "policy"
CHECKPOINT_STAGE = "policy_checkpoints"
DATASET_STAGE = "dataset"
STORE_NAME = "dataset.zarr"
LOSS_CURVE_NAME = "loss_curve.png"


class PolicyTrainingConfig(dg.Config):
    """Model size and training length; the rest is DP3's (``affordgen_ops.policy.config.PolicyConfig``).

    ``preset``: ``cpu`` (down_dims 64-128-256, batch 64) or ``full`` (DP3's 512-1024-2048, batch 512, for a
    GPU). ``steps``/``batch_size`` left out take the preset's; ``epochs`` replaces ``steps`` when given.
    ``device`` left out is ``cuda`` when a GPU is visible, else ``cpu``. The same store, config and seed
    give the same weights on the CPU.
    """

    preset: str = "cpu"
    steps: int | None = None
    epochs: int | None = None
    batch_size: int | None = None
    seed: int = 0
    device: str | None = None
    checkpoint_every: int = 500

    def to_policy_config(self, task: str):
        from affordgen_ops.policy.config import PolicyConfig

        return PolicyConfig.from_preset(self.preset, task=task, steps=self.steps, epochs=self.epochs,
                                        batch_size=self.batch_size, seed=self.seed, device=self.device,
                                        checkpoint_every=self.checkpoint_every)


def policy_asset_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, POLICY_STAGE])


def dataset_store_path(storage: StorageRoot, task: TaskSpec, recipe_key: str) -> Path:
    """A local copy of the recipe's store (its own folder on a local root, fetched from a shared one)."""
    return storage.input_dir(DATASET_STAGE, task.key_prefix, recipe_key) / STORE_NAME


class CheckpointMirror:
    """A shared root's copy of one training run's checkpoints: ``<location>/step_XXXXXXXX/``, each published
    as a folder of its own (completion marker last) as soon as it is written, the earlier one removed only
    after that; so an interrupted upload leaves the previous checkpoint, and a resumed run on any machine
    starts from the newest complete one (``restore``)."""

    def __init__(self, storage: StorageRoot, location: str, local_dir: Path) -> None:
        self.storage, self.location, self.local_dir = storage, location, Path(local_dir)

    def restore(self) -> str | None:
        """Copy the newest published checkpoint into ``local_dir`` (where training looks); its name, if any."""
        from affordgen_ops.policy.checkpoint import STEP_PREFIX
        from affordgen_ops.storage import published_children

        for name in reversed([n for n in published_children(self.location) if n.startswith(STEP_PREFIX)]):
            fetched = self.storage.fetch(join_location(self.location, name))
            if fetched is not None:
                self.local_dir.mkdir(parents=True, exist_ok=True)
                shutil.copytree(fetched, self.local_dir / name, ignore=shutil.ignore_patterns(COMPLETE_MARKER))
                shutil.rmtree(fetched.parent, ignore_errors=True)  # the cache's copy: training has its own now
                return name
        return None

    def publish(self, folder: Path) -> None:
        """Publish the checkpoint just written, then remove the published ones before it."""
        from affordgen_ops.storage import published_children

        self.storage.publish(folder, join_location(self.location, folder.name))
        for name in published_children(self.location):
            if name < folder.name:
                self.storage.remove(join_location(self.location, name))

    def clear(self) -> None:
        """Remove the run's checkpoints (once its policy is published, as a local run removes its own)."""
        self.storage.remove(self.location)


def build_policy(task: TaskSpec) -> dg.AssetsDefinition:
    @dg.asset(
        key=policy_asset_key(task),
        partitions_def=dataset_partitions,
        group_name=task.key_prefix,
        kinds={"pytorch"},
        code_version=code_version("assets.policy", "affordgen_ops.policy"),
        deps=[dg.AssetDep(dg.AssetKey([task.key_prefix, DATASET_STAGE]),
                          partition_mapping=dg.IdentityPartitionMapping())],
        description=f"{task.name} DP3 policies, one per training-set recipe: safetensors weights (EMA and raw), "
        f"config and normaliser as JSON, under `STORAGE/{POLICY_STAGE}/{task.key_prefix}/RECIPE/`.",
    )
    def policy(context: dg.AssetExecutionContext, config: PolicyTrainingConfig,
               storage: StorageRoot) -> dg.MaterializeResult:
        from affordgen_ops.policy.dataset import load_store
        from affordgen_ops.policy.loss_curve import loss_curve_png
        from affordgen_ops.policy.train import StepReport, prepare_config, train_policy

        recipe = context.partition_key
        try:
            store = load_store(dataset_store_path(storage, task, recipe))
            policy_config = prepare_config(config.to_policy_config(task.name), store)
            run_name = f"{policy_config.training_identity()}_{store.fingerprint}"
            context.log.info(f"{task.name}/{recipe}: {store.n_episodes} episodes, {store.n_steps} steps; "
                             f"{policy_config.preset} policy on {policy_config.device}")

            def progress(report: StepReport) -> None:
                every = max(1, report.total_steps // 20)
                if report.step % every == 0 or report.step == report.total_steps:
                    context.log.info(f"{task.name}/{recipe}: step {report.step}/{report.total_steps} "
                                     f"loss {report.loss:.5f} lr {report.lr:.2e} ({report.seconds:.0f} s)")

            with contextlib.ExitStack() as stack:
                mirror = None
                if storage.shared:  # checkpoints kept locally while training, each published as written
                    checkpoints = stack.enter_context(storage.scratch()) / run_name
                    mirror = CheckpointMirror(storage, storage.location(CHECKPOINT_STAGE, task.key_prefix,
                                                                        recipe, run_name), checkpoints)
                    restored = mirror.restore()
                    if restored:
                        context.log.info(f"{task.name}/{recipe}: fetched checkpoint {restored} from "
                                         f"{mirror.location}")
                else:
                    checkpoints = storage.stage_dir(CHECKPOINT_STAGE, task.key_prefix, recipe) / run_name
                # the policy folder as a whole once training has finished (renamed, or published)
                with storage.output_dir(POLICY_STAGE, task.key_prefix, recipe) as tmp:
                    result = train_policy(store, policy_config, tmp, checkpoint_dir=checkpoints, progress=progress,
                                          on_checkpoint=mirror.publish if mirror is not None else None)
                    png = loss_curve_png(result.losses, f"{task.name}/{recipe} ({policy_config.preset})")
                    write_bytes_atomic(tmp / LOSS_CURVE_NAME, png)
                if mirror is not None:
                    mirror.clear()
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        if result.resumed_from:
            context.log.info(f"{task.name}/{recipe}: resumed from the checkpoint at step {result.resumed_from}")
        return dg.MaterializeResult(metadata={
            "path": dg.MetadataValue.path(storage.location(POLICY_STAGE, task.key_prefix, recipe)),
            "final_loss": dg.MetadataValue.float(result.final_loss),
            "steps": result.steps,
            "seconds": dg.MetadataValue.float(round(result.seconds, 2)),
            "resumed_from": result.resumed_from,
            "parameters": result.parameters,
            "preset": policy_config.preset,
            "device": policy_config.device,
            "dataset": dg.MetadataValue.path(storage.location(DATASET_STAGE, task.key_prefix, recipe, STORE_NAME)),
            "dataset_fingerprint": store.fingerprint,
            "config": dg.MetadataValue.json(policy_config.to_dict()),
            "loss_curve": png_markdown(png, f"{task.name}/{recipe} loss"),
        })

    return policy
