"""``<task>/report`` and ``report``: the evaluation's tables, chart and a few rollouts, per task and over all.

``<task>/report`` reads every recipe partition of ``<task>/evaluation`` that has been evaluated (the
AffordGen grid, ``demogen_*``, ``cpgen_*``) from ``<storage>/evaluation/<task>/<recipe>/<group>/``; a
partition that has not is "not evaluated" in its table, never 0. ``report`` reads every task's and writes
the paper's Table 1 (in-category tasks) and Table 3 (cross-category). The folders are
``<storage>/report/<task>/`` and ``<storage>/report/all/``, each written as a whole. On a shared (URL)
root each recipe's evaluation is fetched (``evaluation_dirs``) and the report folder published. All the work
is ``affordgen_ops.report``.
"""

from pathlib import Path

import dagster as dg

from affordgen_ops.conventions import DATASET_RECIPES, TASKS, TaskSpec
from affordgen_ops.errors import AffordGenError
from affordgen_ops.report.build import MARKDOWN_NAME, OVERALL_SCOPE, REPORT_STAGE, ROLLOUTS_DIR
from affordgen_ops.versioning import code_version
from assets.canonical_meshes import png_markdown
from assets.evaluation import EVALUATION_STAGE, evaluation_asset_key
from assets.failures import one_line_failure
from assets.resources import StorageRoot


def report_asset_key(task: TaskSpec) -> dg.AssetKey:
    return dg.AssetKey([task.key_prefix, REPORT_STAGE])


OVERALL_REPORT_KEY = dg.AssetKey([REPORT_STAGE])


def _metadata(output, title: str, storage: StorageRoot, scope: str) -> dict:
    """The report's metadata, naming where its files are (published ones by their URL)."""
    return {
        "path": dg.MetadataValue.path(storage.location(REPORT_STAGE, scope)),
        "table": dg.MetadataValue.md(output.table),
        "report": dg.MetadataValue.path(storage.location(REPORT_STAGE, scope, None, MARKDOWN_NAME)),
        "chart": png_markdown(output.chart, title),
        "evaluated_groups": output.evaluated,
        "rollouts": dg.MetadataValue.json([storage.location(REPORT_STAGE, scope, None, ROLLOUTS_DIR, p.name)
                                           for p in output.rollouts]),
    }


def evaluation_dirs(storage: StorageRoot, task: TaskSpec) -> dict[str, Path]:
    """recipe -> local folder of every recipe of ``task`` that has an evaluation (fetched from a shared root)."""
    found = {recipe: storage.input_dir(EVALUATION_STAGE, task.key_prefix, recipe, required=False)
             for recipe in DATASET_RECIPES}
    return {recipe: folder for recipe, folder in found.items() if folder is not None}


def build_task_report(task: TaskSpec) -> dg.AssetsDefinition:
    @dg.asset(
        key=report_asset_key(task),
        group_name=task.key_prefix,
        code_version=code_version("assets.report", "affordgen_ops.report"),
        deps=[dg.AssetDep(evaluation_asset_key(task), partition_mapping=dg.AllPartitionMapping())],
        description=f"{task.name} report: per training-set recipe (methods as rows) the source, seen and unseen "
        f"success with 95 % Wilson intervals, the paper's numbers beside (named so), a per-mesh chart and a few "
        f"rollout MCAPs, under `STORAGE/{REPORT_STAGE}/{task.key_prefix}/`.",
    )
    def report(context: dg.AssetExecutionContext, storage: StorageRoot) -> dg.MaterializeResult:
        from affordgen_ops.report import write_task_report

        try:
            evaluations = evaluation_dirs(storage, task)
            # write_task_report writes its folder atomically itself; a shared root gets it published after
            with storage.output_target(REPORT_STAGE, task.key_prefix) as folder:
                output = write_task_report(None, task.name, folder, evaluation_dirs=evaluations,
                                           published_as=storage.location(REPORT_STAGE, task.key_prefix))
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        context.log.info(f"{task.name}: {output.evaluated} evaluated groups; report in "
                         f"{storage.location(REPORT_STAGE, task.key_prefix)}")
        return dg.MaterializeResult(metadata=_metadata(output, f"{task.name} success per mesh", storage,
                                                       task.key_prefix))

    return report


def build_overall_report() -> dg.AssetsDefinition:
    @dg.asset(
        key=OVERALL_REPORT_KEY,
        group_name=REPORT_STAGE,
        code_version=code_version("assets.report", "affordgen_ops.report"),
        deps=[report_asset_key(t) for t in TASKS.values()],
        description="Every task's closed-loop success in the paper's layouts: Table 1 (teapot-pour, mug-hang, "
        "knife-cut, shoe-organize; source and unseen) and Table 3 (mug-pour, handbag-hang, saw-cut), rates with "
        f"95 % Wilson intervals and the paper's numbers beside, under `STORAGE/{REPORT_STAGE}/all/`.",
    )
    def report(context: dg.AssetExecutionContext, storage: StorageRoot) -> dg.MaterializeResult:
        from affordgen_ops.report import write_overall_report

        try:
            evaluations = {name: evaluation_dirs(storage, spec) for name, spec in TASKS.items()}
            with storage.output_target(REPORT_STAGE, OVERALL_SCOPE) as folder:
                output = write_overall_report(None, folder, evaluation_dirs=evaluations)
        except AffordGenError as exc:
            raise one_line_failure(context, exc) from None
        context.log.info(f"{output.evaluated} evaluated groups over every task; report in "
                         f"{storage.location(REPORT_STAGE, OVERALL_SCOPE)}")
        return dg.MaterializeResult(metadata=_metadata(output, "unseen success per task and recipe", storage,
                                                       OVERALL_SCOPE))

    return report
