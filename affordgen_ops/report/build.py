"""A task's report and the report over all tasks, each one folder written as a whole (atomically).

``<storage>/report/<task>/``: ``report.md`` (the task's table -- methods as rows, source, seen and unseen
with 95 % Wilson intervals, the paper's numbers below in rows named so -- and the per-mesh table),
``report.json`` (every cell, every group's settings and where it was read from), ``success_per_mesh.png``
and ``rollouts/`` (a few MCAPs, ``report.rollouts``). ``<storage>/report/all/``: Table 1 over the
in-category tasks, Table 3 over the cross-category ones, and a chart of every task's unseen rate per recipe.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from affordgen_ops.conventions import DATASET_RECIPES, TASKS, stage_dir
from affordgen_ops.report.charts import per_mesh_chart_png, per_task_chart_png
from affordgen_ops.report.results import GROUPS, read_task_results
from affordgen_ops.report.rollouts import copy_rollouts, pick_rollouts
from affordgen_ops.report.tables import (
    TABLE1_TASKS,
    TABLE3_TASKS,
    Results,
    lookup,
    mesh_table_markdown,
    method_rows,
    table1_markdown,
    table3_markdown,
    task_table_markdown,
)
from affordgen_ops.storage import atomic_directory, join_location, write_bytes_atomic, write_json_atomic

REPORT_STAGE = "report"
OVERALL_SCOPE = "all"
MARKDOWN_NAME = "report.md"
JSON_NAME = "report.json"
CHART_NAME = "success_per_mesh.png"
ROLLOUTS_DIR = "rollouts"


@dataclass
class ReportOutput:
    """What a report wrote, and its contents for the asset's metadata."""

    folder: Path
    markdown: str
    table: str  #: the main table alone
    chart: bytes
    data: dict[str, Any]
    rollouts: list[Path] = field(default_factory=list)
    evaluated: int = 0  #: (task, recipe, group) results found


def report_dir(storage_root: Path, scope: str) -> Path:
    return stage_dir(storage_root, REPORT_STAGE, scope)


def _cells(results: Results, tasks: tuple[str, ...]) -> list[dict[str, Any]]:
    return [{"task": t, "recipe": r, "method": DATASET_RECIPES[r].method, "group": g,
             **lookup(results, t, r, g).to_json()}
            for t in tasks for _, r in method_rows() for g in GROUPS]


def _sources(results: Results) -> list[dict[str, Any]]:
    return [g.to_json() for by_recipe in results.values() for groups in by_recipe.values() for g in groups.values()]


def write_task_report(storage_root: Path | None, task: str, out_dir: Path | None = None, per_recipe: int = 2,
                      evaluation_dirs: Mapping[str, Path] | None = None,
                      published_as: str | None = None) -> ReportOutput:
    """Read every recipe's evaluation of ``task`` and write its report folder.

    ``evaluation_dirs`` (recipe -> local folder) instead of the folders under ``storage_root``, and
    ``published_as`` (the URL ``out_dir`` is published to) for the names in ``report.json``: a shared
    storage root's reader fetches the evaluations and publishes the report (``assets/report.py``).
    """
    spec = TASKS[task]
    folder = Path(out_dir) if out_dir is not None else report_dir(storage_root, spec.key_prefix)
    results: Results = {task: read_task_results(storage_root, task, evaluation_dirs)}
    table = task_table_markdown(results, task)
    groups = [g for g in ("source", "unseen") if any(g in x for x in results[task].values())] or ["unseen"]
    markdown = "\n\n".join([
        f"# {task}: closed-loop success per training-set recipe",
        "Physical verdict; every rate with its 95 % Wilson interval and (successes/rollouts). "
        "Rows named \"paper\" are the paper's numbers, not ours.",
        table, f"## Per mesh ({'unseen' if 'unseen' in groups else groups[0]})",
        mesh_table_markdown(results, task, "unseen" if "unseen" in groups else groups[0]),
        f"![success per mesh]({CHART_NAME})"])
    chart = per_mesh_chart_png(results[task], f"{task}: success per mesh", tuple(groups))
    data = {"task": task, "cells": _cells(results, (task,)), "evaluations": _sources(results)}
    picked = pick_rollouts(results[task], per_recipe)
    with atomic_directory(folder) as tmp:
        write_bytes_atomic(tmp / MARKDOWN_NAME, (markdown + "\n").encode())
        write_bytes_atomic(tmp / CHART_NAME, chart)
        copied = copy_rollouts(picked, tmp / ROLLOUTS_DIR)
        data["rollouts"] = [join_location(published_as or folder, ROLLOUTS_DIR, p.name) for p in copied]
        write_json_atomic(tmp / JSON_NAME, data)
    return ReportOutput(folder, markdown, table, chart, data, [folder / ROLLOUTS_DIR / p.name for p in copied],
                        sum(len(g) for g in results[task].values()))


def write_overall_report(storage_root: Path | None, out_dir: Path | None = None,
                         evaluation_dirs: Mapping[str, Mapping[str, Path]] | None = None) -> ReportOutput:
    """Table 1 and Table 3 over every task's evaluations, and the chart of their unseen rates
    (``evaluation_dirs``: task -> recipe -> local folder, instead of the folders under ``storage_root``)."""
    folder = Path(out_dir) if out_dir is not None else report_dir(storage_root, OVERALL_SCOPE)
    results: Results = {t: read_task_results(storage_root, t, None if evaluation_dirs is None
                                             else evaluation_dirs.get(t, {})) for t in TASKS}
    table1, table3 = table1_markdown(results), table3_markdown(results)
    markdown = "\n\n".join([
        "# Closed-loop success, all tasks", "Physical verdict; every rate with its 95 % Wilson interval and "
        "(successes/rollouts). Rows named \"paper\" are the paper's numbers, not ours.",
        "## Table 1: in-category tasks", table1, "## Table 3: cross-category tasks", table3,
        f"![unseen success per task and recipe]({CHART_NAME})"])
    chart = per_task_chart_png(results, "unseen success per task and recipe")
    data = {"cells": _cells(results, TABLE1_TASKS + TABLE3_TASKS), "evaluations": _sources(results)}
    with atomic_directory(folder) as tmp:
        write_bytes_atomic(tmp / MARKDOWN_NAME, (markdown + "\n").encode())
        write_bytes_atomic(tmp / CHART_NAME, chart)
        write_json_atomic(tmp / JSON_NAME, data)
    return ReportOutput(folder, markdown, table1 + "\n\n" + table3, chart, data, [],
                        sum(len(g) for by_recipe in results.values() for g in by_recipe.values()))


def read_report(folder: Path) -> dict[str, Any]:
    """A written report's ``report.json``."""
    return json.loads((Path(folder) / JSON_NAME).read_text())
