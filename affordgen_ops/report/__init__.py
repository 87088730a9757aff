"""The evaluation report and the protocols that produce it (paper, Tables 1 and 3; issue 14).

One module per concept: ``paper`` (the paper's published numbers, kept apart from ours), ``results``
(reading ``<storage>/evaluation/<task>/<recipe>/<group>/``: the evaluation's ``summary.json``, or its
rollout parquets), ``tables`` (Table 1's and Table 3's layouts as markdown, every rate with its 95 %
Wilson interval, a missing partition "not evaluated"), ``charts`` (the per-mesh success chart),
``rollouts`` (a few rollout MCAPs copied beside the report), ``build`` (a task's report and the report
over all tasks, written atomically) and ``protocol`` (the CPU and GPU protocols' presets and their
expected wall time).
"""

from affordgen_ops.report.build import ReportOutput, write_overall_report, write_task_report
from affordgen_ops.report.results import GroupResult, read_group, read_task_results, write_group_summary
from affordgen_ops.report.tables import Cell, method_rows, table1_markdown, table3_markdown, task_table_markdown

__all__ = [
    "Cell",
    "GroupResult",
    "ReportOutput",
    "method_rows",
    "read_group",
    "read_task_results",
    "table1_markdown",
    "table3_markdown",
    "task_table_markdown",
    "write_group_summary",
    "write_overall_report",
    "write_task_report",
]
