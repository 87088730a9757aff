"""``make demo``'s plan: which meshes each task runs on, and the summary table it ends with.

The chain itself runs in ``make demo`` (about 15 minutes); these check the choices it makes, fast."""

from __future__ import annotations

from affordgen_ops.conventions import TASKS, mesh_split, source_keys
from pipelines.demo import DEMO_PLANS, DOWNSTREAM_STAGES, DemoReport, TaskRow, choose_meshes, summary_markdown

KNIVES = [f"knife_{i:03d}" for i in range(5)]


def test_generation_meshes_are_no_source_and_training_meshes_are_seen() -> None:
    assert choose_meshes(KNIVES, "knife", 2) == [k for k in KNIVES if k not in source_keys("knife")][:2]
    training = choose_meshes(KNIVES, "knife", 4, training=True)
    assert len(training) == 4 and all(mesh_split(k) == "seen" for k in training)
    assert choose_meshes(KNIVES, "knife", None) == [k for k in KNIVES if k not in source_keys("knife")]


def test_small_plan_covers_every_task_and_trains_one() -> None:
    small = DEMO_PLANS["small"]
    assert set(small.tasks) == set(TASKS) and small.source_episodes >= 1 and small.poses >= 1
    assert small.downstream_tasks == ("knife-cut",)
    assert small.meshes("knife-cut") == 4 and small.poses_for("knife-cut") == 6 and small.meshes("mug-hang") == 2
    assert set(small.stage_config) <= set(DOWNSTREAM_STAGES)
    assert DEMO_PLANS["full"].meshes("mug-hang") is None
    only = small.only(["mug-hang"])
    assert only.tasks == ("mug-hang",) and only.downstream_tasks == ()


def test_summary_table_has_a_row_per_task_and_the_later_stages() -> None:
    report = DemoReport(DEMO_PLANS["small"], rows={
        "knife-cut": TaskRow("knife-cut", 1, ["knife_000"], attempts=6, successes=5, seconds=61.0,
                             files=["storage/trajectories/knife_cut"])})
    report.stages.append(("knife_cut/policy", "affordgen_4x5", "ran", "steps 300"))
    table = summary_markdown(report)
    assert "| knife-cut | 1 | knife_000 | 5 / 6 | 83% | 61 | storage/trajectories/knife_cut |" in table
    assert "| knife_cut/policy | affordgen_4x5 | ran | steps 300 |" in table
