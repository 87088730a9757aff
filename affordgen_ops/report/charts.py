"""The report's success charts, drawn by the evaluation's own ``chart.success_chart_png``.

A task's chart has one bar per (recipe, mesh) of a group, so the same unseen mug under AffordGen's and the
baselines' policies stand side by side; the chart over all tasks has one bar per (task, recipe) of the
unseen group, pooled over its meshes. Each bar carries its 95 % Wilson interval.
"""

from __future__ import annotations

from affordgen_ops.evaluation.chart import success_chart_png
from affordgen_ops.report.results import GroupResult
from affordgen_ops.report.tables import method_rows


def per_mesh_chart_png(task_results: dict[str, dict[str, GroupResult]], title: str,
                       groups: tuple[str, ...] = ("source", "unseen")) -> bytes:
    """Bars per recipe, group and mesh (``recipe group mesh``), measured rollouts only."""
    bars: dict[str, dict] = {}
    for _, recipe in method_rows([r for r in task_results]):
        for group in groups:
            result = task_results[recipe].get(group)
            for name, mesh in (result.meshes if result else {}).items():
                if mesh.get("rollouts"):
                    bars[f"{recipe} {group} {name}"] = mesh
    return success_chart_png(bars, title)


def per_task_chart_png(results: dict[str, dict[str, dict[str, GroupResult]]], title: str,
                       group: str = "unseen") -> bytes:
    """Bars per task and recipe: the group's pooled rate."""
    bars: dict[str, dict] = {}
    for task, by_recipe in results.items():
        for _, recipe in method_rows(list(by_recipe)):
            result = by_recipe[recipe].get(group)
            if result is not None and result.rollouts:
                bars[f"{task} {recipe}"] = {"rollouts": result.rollouts, "success_rate": result.success_rate,
                                            "interval_95": list(result.interval_95)}
    return success_chart_png(bars, title)
