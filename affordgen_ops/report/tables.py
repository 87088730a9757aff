"""The paper's table layouts, filled with our results: methods as rows, per task its mesh groups as columns.

Table 1 (in-category tasks): one row per training-set recipe (the AffordGen #Mesh x #Demo grid, then the
DemoGen-style and CPGen-style recipes of the same budgets, ``conventions.DATASET_RECIPES`` order), per task
a ``source`` and an ``unseen`` column. Table 3 (cross-category: mug-pour, handbag-hang, saw-cut): the same
rows, the ``unseen`` column per task (a cross-category task has no source mesh of its own category). Every
cell of ours is ``rate [low, high] (successes/rollouts)`` with the 95 % Wilson interval; a partition that
has not been evaluated reads "not evaluated" (never 0), one whose meshes all failed "failed (...)".
The paper's numbers follow in rows named "(paper, ...)", without intervals: the paper gives none.
"""

from __future__ import annotations

from dataclasses import dataclass

from affordgen_ops.conventions import DATASET_RECIPES, TASKS
from affordgen_ops.evaluation.stats import wilson_interval
from affordgen_ops.report.paper import PAPER_LABELS, PAPER_TABLE1_UNSEEN, PAPER_TABLE3
from affordgen_ops.report.results import GroupResult

NOT_EVALUATED = "not evaluated"
#: The in-category tasks (Table 1) and the cross-category ones (Table 3), in the paper's order.
TABLE1_TASKS = tuple(t.name for t in TASKS.values() if t.source_category == t.category)
TABLE3_TASKS = tuple(t.name for t in TASKS.values() if t.source_category != t.category)
METHOD_LABELS = {"affordgen": "AffordGen", "demogen": "DemoGen-style", "cpgen": "CPGen-style"}
METHOD_ORDER = ("affordgen", "demogen", "cpgen")

Results = dict[str, dict[str, dict[str, GroupResult]]]  #: task -> recipe -> group -> result


@dataclass(frozen=True)
class Cell:
    """One table cell: a measured rate with its interval, or why there is none."""

    status: str  #: "measured", "not evaluated" or "failed"
    successes: int = 0
    rollouts: int = 0
    low: float = 0.0
    high: float = 1.0
    detail: str = ""

    @property
    def rate(self) -> float | None:
        return self.successes / self.rollouts if self.rollouts else None

    @property
    def text(self) -> str:
        if self.status == "measured":
            return f"{self.rate:.3f} [{self.low:.3f}, {self.high:.3f}] ({self.successes}/{self.rollouts})"
        return f"{self.status} ({self.detail})" if self.detail else self.status

    def to_json(self) -> dict:
        rate = self.rate
        return {"status": self.status, "success_rate": None if rate is None else round(rate, 4),
                "interval_95": [round(self.low, 4), round(self.high, 4)] if self.status == "measured" else None,
                "successes": self.successes, "rollouts": self.rollouts, "detail": self.detail}


def cell(result: GroupResult | None) -> Cell:
    """The cell of one group's result (None: not evaluated)."""
    if result is None:
        return Cell(NOT_EVALUATED)
    if result.rollouts == 0:
        errors = [m["error"] for m in result.meshes.values() if m.get("error")]
        if errors:
            return Cell("failed", detail=f"{len(errors)} mesh(es) could not be simulated: {errors[0][:80]}")
        return Cell(NOT_EVALUATED, detail="no rollout")
    return measured(result.successes, result.rollouts)


def measured(successes: int, rollouts: int) -> Cell:
    """A measured cell; the interval from the counts (the summary files keep it rounded to 4 places)."""
    low, high = wilson_interval(successes, rollouts)
    return Cell("measured", int(successes), int(rollouts), low, high)


def method_rows(recipes: list[str] | None = None) -> list[tuple[str, str]]:
    """(label, recipe key) per row: AffordGen's grid first, then DemoGen-style and CPGen-style."""
    keys = list(DATASET_RECIPES) if recipes is None else list(recipes)
    position = {k: i for i, k in enumerate(DATASET_RECIPES)}
    ordered = sorted(keys, key=lambda k: (METHOD_ORDER.index(DATASET_RECIPES[k].method), position[k]))
    return [(METHOD_LABELS[DATASET_RECIPES[k].method], k) for k in ordered]


def _grid(recipe: str) -> str:
    r = DATASET_RECIPES[recipe]
    return f"{r.meshes}x{r.demos_per_mesh}"


def lookup(results: Results, task: str, recipe: str, group: str) -> Cell:
    return cell(results.get(task, {}).get(recipe, {}).get(group))


def _table(results: Results, tasks: tuple[str, ...], groups: tuple[str, ...], recipes: list[str] | None,
           paper: dict[str, dict[str, float]]) -> str:
    head = ["method", "#Mesh x #Demo"] + [f"{t} {g}" for t in tasks for g in groups]
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + " |"]
    for label, recipe in method_rows(recipes):
        cells = [lookup(results, t, recipe, g).text for t in tasks for g in groups]
        lines.append(f"| {label} | {_grid(recipe)} | " + " | ".join(cells) + " |")
    for method, values in paper.items():
        cells = [f"{values[t]:.3f}" if (g == "unseen" and t in values) else "-" for t in tasks for g in groups]
        lines.append(f"| {PAPER_LABELS[method]} | {'100x10' if method == 'affordgen' else '1000 demos'} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def table1_markdown(results: Results, recipes: list[str] | None = None,
                    tasks: tuple[str, ...] = TABLE1_TASKS) -> str:
    """Table 1's layout: per in-category task, source and unseen; the paper's unseen numbers below."""
    return _table(results, tasks, ("source", "unseen"), recipes, PAPER_TABLE1_UNSEEN)


def table3_markdown(results: Results, recipes: list[str] | None = None,
                    tasks: tuple[str, ...] = TABLE3_TASKS) -> str:
    """Table 3's layout: per cross-category task, unseen; the paper's AffordGen numbers below."""
    return _table(results, tasks, ("unseen",), recipes, {"affordgen": PAPER_TABLE3})


def task_table_markdown(results: Results, task: str, recipes: list[str] | None = None) -> str:
    """One task's table: its groups as columns (source for an in-category task, seen, unseen)."""
    if task in TABLE1_TASKS:
        paper = {m: {task: v[task]} for m, v in PAPER_TABLE1_UNSEEN.items()}
        groups: tuple[str, ...] = ("source", "seen", "unseen")
    else:
        paper = {"affordgen": {task: PAPER_TABLE3[task]}} if task in PAPER_TABLE3 else {}
        groups = ("seen", "unseen")
    return _table(results, (task,), groups, recipes, paper)


def mesh_table_markdown(results: Results, task: str, group: str = "unseen") -> str:
    """Per evaluated recipe and mesh of ``group``: rate, interval, how the rollouts failed."""
    lines = ["| recipe | mesh | success | failure reasons |", "| --- | --- | ---: | --- |"]
    for _, recipe in method_rows([r for r in DATASET_RECIPES if group in results.get(task, {}).get(r, {})]):
        for name, mesh in results[task][recipe][group].meshes.items():
            if mesh.get("rollouts"):
                text = measured(int(mesh["successes"]), int(mesh["rollouts"])).text
            else:
                text = f"failed ({mesh['error'][:80]})" if mesh.get("error") else NOT_EVALUATED
            reasons = ", ".join(f"{k} x{v}" for k, v in mesh.get("reasons", {}).items()) or "-"
            lines.append(f"| {recipe} | {name} | {text} | {reasons} |")
    return "\n".join(lines)
