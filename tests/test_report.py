"""The evaluation report: its tables from real evaluation outputs, Wilson intervals, "not evaluated" cells,
the report assets on a real Dagster instance, and ``affordgen protocol``'s help and dry run.

The evaluation outputs are real: rollout tables written by the evaluation's own writer
(``evaluation.table.summarise``), and one closed-loop rollout in the simulator (the expert's recorded
knife-cutting source demonstration replayed by ``ReplayPolicy`` at its own pose, which succeeds, and the same
replay cut short on an unseen knife, which fails), laid out as ``<task>/evaluation`` lays them out.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import pytest

from affordgen_ops.conventions import DATASET_RECIPES, TASKS, evaluation_seed
from affordgen_ops.evaluation import RolloutResult, summarise, wilson_interval
from affordgen_ops.report import read_task_results, table1_markdown, table3_markdown, write_group_summary
from affordgen_ops.report.tables import NOT_EVALUATED, cell, method_rows

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _results(task: str, mesh: str, outcomes: list[bool]) -> list[RolloutResult]:
    return [RolloutResult(task, mesh, i, 1000 + i, [{"x": 0.0, "y": 0.0, "yaw_deg": 10.0 * i}], ok,
                          "success" if ok else "step_limit", [] if ok else ["threaded", "at_rest"], 300 + i)
            for i, ok in enumerate(outcomes)]


def _write_group(storage: Path, task: str, recipe: str, group: str, meshes: dict[str, list[bool]],
                 summary_file: bool = True) -> Path:
    """A group's outputs as the evaluation asset writes them: per-mesh parquets (and its summary.json)."""
    out = storage / "evaluation" / TASKS[task].key_prefix / recipe / group
    results = [r for name, outcomes in meshes.items() for r in _results(task, name, outcomes)]
    summary = summarise(task, 0, results, out)
    if summary_file:
        write_group_summary(out, summary, {"recipe": recipe, "group": group, "poses": 10})
    return out


def test_tables_hold_wilson_intervals_and_not_evaluated_cells(tmp_path: Path):
    storage = tmp_path / "storage"
    _write_group(storage, "mug-hang", "affordgen_3x3", "source", {"mug_000": [True] * 7 + [False] * 3})
    _write_group(storage, "mug-hang", "affordgen_3x3", "unseen",
                 {"mug_002": [True, False, True, False, True], "mug_900": [False] * 5})
    # read back from the parquets alone, as for an evaluation made before the summary file existed
    _write_group(storage, "mug-hang", "demogen_1x9", "unseen", {"mug_002": [False] * 9 + [True]}, summary_file=False)
    # a stale mesh folder an earlier run left: the summary names the latest run's meshes, so it is not counted
    _write_group(storage, "mug-hang", "cpgen_9x1", "unseen", {"mug_777": [True] * 10}, summary_file=False)
    _write_group(storage, "mug-hang", "cpgen_9x1", "unseen", {"mug_002": [False] * 10})

    results = read_task_results(storage, "mug-hang")
    assert set(results) == {"affordgen_3x3", "demogen_1x9", "cpgen_9x1"}
    unseen = results["affordgen_3x3"]["unseen"]
    assert (unseen.successes, unseen.rollouts) == (3, 10) and unseen.read_from == "summary.json"
    assert unseen.interval_95 == pytest.approx(wilson_interval(3, 10), abs=1e-4)
    assert results["demogen_1x9"]["unseen"].read_from == "parquet"
    assert (results["demogen_1x9"]["unseen"].successes, results["demogen_1x9"]["unseen"].rollouts) == (1, 10)
    assert (results["cpgen_9x1"]["unseen"].successes, results["cpgen_9x1"]["unseen"].rollouts) == (0, 10)

    low, high = wilson_interval(7, 10)
    assert cell(results["affordgen_3x3"]["source"]).text == f"0.700 [{low:.3f}, {high:.3f}] (7/10)"
    assert cell(None).text == NOT_EVALUATED and cell(None).rate is None

    table = table1_markdown({"mug-hang": results})
    lines = table.splitlines()
    assert lines[0].startswith("| method | #Mesh x #Demo | teapot-pour source | teapot-pour unseen | mug-hang source")
    rows = {line.split(" | ")[1]: line for line in lines[2:]}  # by grid
    assert len(lines) == 2 + len(DATASET_RECIPES) + 3  # every recipe, then the paper's three rows
    assert "0.300 [" in rows["3x3"] and "(3/10)" in rows["3x3"]
    assert rows["3x3"].count(NOT_EVALUATED) == 6  # teapot, knife, shoe: source and unseen each
    assert "0.000 [0.000, " in rows["9x1"]  # a measured 0 is a rate with its interval, not a missing cell
    assert f"| {NOT_EVALUATED} | {NOT_EVALUATED} |" in rows["20x50"]  # a partition never evaluated: never 0
    paper = [line for line in lines if "(paper" in line]
    assert len(paper) == 3 and "0.707" in paper[0] and "0.502" in paper[1] and "0.402" in paper[2]
    labels = [label for label, _ in method_rows()]
    assert labels.index("AffordGen") < labels.index("DemoGen-style") < labels.index("CPGen-style")

    table3 = table3_markdown({"mug-hang": results})
    assert "mug-pour unseen | handbag-hang unseen | saw-cut unseen" in table3
    assert "| AffordGen (paper, 100x10) | 100x10 | 0.550 | 0.831 | 0.402 |" in table3
    assert table3.count(NOT_EVALUATED) == 3 * len(DATASET_RECIPES)


def test_the_unseen_group_can_be_a_folder_of_meshes(tmp_path: Path):
    from affordgen_ops.errors import AffordGenError
    from affordgen_ops.evaluation.meshes import has_ground_truth
    from affordgen_ops.report.protocol import library_unseen, prepare_eval_meshes
    from assets.evaluation import evaluation_meshes

    library = REPO / "data" / "meshes"
    folder = prepare_eval_meshes(library, "mug-hang", 2, tmp_path / "eval", seed=7001)
    assert folder == tmp_path / "eval"
    names = sorted(p.name for p in folder.glob("*.obj"))
    assert names == sorted([library_unseen(library, "mug")[0].name, "mug_900.obj"])  # the library's, then generated
    assert all(has_ground_truth(p) for p in folder.glob("*.obj"))
    groups = evaluation_meshes(TASKS["mug-hang"], library, 0, 4, unseen_dir=folder)
    assert [p.name for p in groups["unseen"]] == names and groups["seen"] == []
    assert [p.stem for p in groups["source"]] == [TASKS["mug-hang"].source_mesh_key]
    assert prepare_eval_meshes(library, "mug-hang", 1, tmp_path / "unused", seed=7001) is None  # enough in the library
    (tmp_path / "empty").mkdir()
    with pytest.raises(AffordGenError, match="no mesh file"):
        evaluation_meshes(TASKS["mug-hang"], library, 0, 4, unseen_dir=tmp_path / "empty")


# ------------------------------------------------------------------------------------------ real simulator
@pytest.mark.sim
@pytest.mark.slow
def test_report_assets_on_a_real_instance_from_real_rollouts(recorded_source, tmp_path: Path):
    from affordgen_ops.evaluation import EvaluationJob, PolicySource, ReplayPolicy, evaluate_policy
    from affordgen_ops.evaluation.meshes import EvaluationMesh
    from affordgen_ops.sim.scene import TablePose
    from assets.report import OVERALL_REPORT_KEY, build_overall_report, build_task_report, report_asset_key
    from assets.resources import StorageRoot

    task = TASKS["knife-cut"]
    demo = sorted((recorded_source("knife-cut") / "demos").glob("*.mcap"))[0]
    storage = tmp_path / "storage"
    policy = ReplayPolicy.from_demo(demo)
    meshes = REPO / "data" / "meshes" / "knife"
    own_pose = tuple(TablePose.from_matrix(p) for p in policy.source_poses)
    runs = {  # (recipe, group): (mesh, start pose or None: drawn, step limit)
        ("affordgen_3x3", "source"): (task.source_mesh_key, own_pose, None),
        ("demogen_1x9", "unseen"): ("knife_003", None, 16),  # cut short: it must fail, with its reasons
    }
    for (recipe, group), (key, start, limit) in runs.items():
        out = storage / "evaluation" / task.key_prefix / recipe / group
        mesh = EvaluationMesh(key, meshes / f"{key}.obj", True)
        job = EvaluationJob(mesh, 0, evaluation_seed(0), out / key / "rollouts" / "000.mcap", start)
        summary = evaluate_policy(task.name, PolicySource("replay", demo), [mesh], 1, 0, out, jobs=[job],
                                  cache_dir=tmp_path / "cache", max_steps=limit)
        write_group_summary(out, summary, {"recipe": recipe, "group": group, "poses": 1})

    with dg.instance_for_test() as instance:
        result = dg.materialize([build_task_report(task), build_overall_report()], instance=instance,
                                resources={"storage": StorageRoot(root=str(storage))})
        assert result.success
        meta = instance.get_latest_materialization_event(report_asset_key(task)).asset_materialization.metadata
        overall = instance.get_latest_materialization_event(OVERALL_REPORT_KEY).asset_materialization.metadata
    table = meta["table"].value
    rows = {line.split(" | ")[1]: line for line in table.splitlines()[2:]}
    low, high = wilson_interval(1, 1)
    assert f"| 1.000 [{low:.3f}, {high:.3f}] (1/1) | {NOT_EVALUATED} | {NOT_EVALUATED} |" in rows["3x3"]
    assert f"| {NOT_EVALUATED} | {NOT_EVALUATED} | 0.000 [0.000, " in rows["1x9"]
    assert "0.510" in table and "(paper" in table  # the paper's knife-cut number, named as such
    assert meta["chart"].value.startswith("![") and meta["evaluated_groups"].value == 2
    folder = storage / "report" / task.key_prefix
    assert (folder / "report.md").read_text().count("knife_003") >= 1 and (folder / "success_per_mesh.png").is_file()
    copied = [Path(p) for p in meta["rollouts"].value]
    assert len(copied) == 2 and all(p.is_file() and p.parent == folder / "rollouts" for p in copied)
    assert {p.name.split("__")[3] for p in copied} == {"success", "failure"}
    data = json.loads((folder / "report.json").read_text())
    measured = [c for c in data["cells"] if c["status"] == "measured"]
    assert {(c["recipe"], c["group"], c["successes"], c["rollouts"]) for c in measured} == {
        ("affordgen_3x3", "source", 1, 1), ("demogen_1x9", "unseen", 0, 1)}
    assert "Table 3" in (storage / "report" / "all" / "report.md").read_text()
    assert "knife-cut source" in overall["table"].value and "saw-cut unseen" in overall["table"].value


# ------------------------------------------------------------------------------------------ command line
def _cli(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "AFFORDGEN_STORAGE_ROOT": str(tmp_path / "storage"),
           "DAGSTER_HOME": str(tmp_path / "dagster_home")}
    return subprocess.run([str(BIN / "affordgen"), *args], capture_output=True, text=True, cwd=REPO, env=env,
                          timeout=300)


def test_protocol_help_and_dry_run_through_the_cli(tmp_path: Path):
    helped = _cli(["protocol", "--help"], tmp_path)
    assert helped.returncode == 0, helped.stderr
    for option in ("--preset", "--task", "--eval-meshes", "--eval-seed", "--dry-run", "--json"):
        assert option in helped.stdout

    dry = _cli(["protocol", "--task", "mug-hang", "--preset", "cpu", "--dry-run", "--json"], tmp_path)
    assert dry.returncode == 0, dry.stderr
    plan = json.loads(dry.stdout)
    assert plan["recipes"] == ["affordgen_3x3", "demogen_1x9", "cpgen_9x1"]
    labels = [r["label"] for r in plan["runs"]]
    assert labels[0] == "source_demos/mug-hang" and labels[-2:] == ["mug_hang/report", "report"]
    for recipe in plan["recipes"]:
        assert labels.index(f"mug_hang/dataset/{recipe}") < labels.index(f"mug_hang/policy/{recipe}") \
            < labels.index(f"mug_hang/evaluation/{recipe}")
    evaluation = next(r for r in plan["runs"] if r["label"] == "mug_hang/evaluation/affordgen_3x3")
    config = evaluation["config"]["mug_hang__evaluation"]["config"]
    assert config["poses"] == 10 and config["unseen_meshes"] == 4 and config["unseen_dir"]
    # honest: the estimate says the CPU protocol does not fit the 90 minutes
    assert plan["estimate"]["total_low_min"] > 90
    assert not (tmp_path / "storage").exists() and not (tmp_path / "dagster_home").exists()  # nothing ran

    table = _cli(["protocol", "--preset", "cpu", "--dry-run", "--eval-meshes", str(tmp_path)], tmp_path)
    assert table.returncode == 0, table.stderr
    assert "| **total** |" in table.stdout and f"mug-hang: {tmp_path}" in table.stdout
    missing = _cli(["protocol", "--preset", "cpu", "--dry-run", "--eval-meshes", str(tmp_path / "none")], tmp_path)
    assert missing.returncode == 2 and missing.stderr.strip().endswith("not a folder of meshes")
    assert len(missing.stderr.strip().splitlines()) == 1


def test_protocol_runs_through_the_instance_and_a_failure_skips_what_needs_it(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch):
    """The real command on a library without the source mug: the source's run fails in one line, everything
    that needs it is skipped, the reports still run (as unpartitioned runs of the code location) and say
    "not evaluated"; the runs are on the instance under DAGSTER_HOME."""
    import shutil

    library = tmp_path / "library" / "mug"
    library.mkdir(parents=True)
    for key in ("mug_001", "mug_002", "mug_003", "mug_004"):  # the three seen mugs and one unseen; no mug_000
        for suffix in (".obj", ".json"):
            shutil.copyfile(REPO / "data" / "meshes" / "mug" / f"{key}{suffix}", library / f"{key}{suffix}")
    home = tmp_path / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    env = {**os.environ, "AFFORDGEN_MESH_LIBRARY": str(tmp_path / "library"),
           "AFFORDGEN_STORAGE_ROOT": str(tmp_path / "storage"), "DAGSTER_HOME": str(home)}
    done = subprocess.run([str(BIN / "affordgen"), "protocol", "--task", "mug-hang", "--preset", "cpu", "--json"],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=600)
    assert done.returncode == 1, done.stderr
    out = json.loads(done.stdout)
    assert [f["label"] for f in out["failed"]] == ["source_demos/mug-hang"]
    status = {r["label"]: r["status"] for r in out["runs"]}
    assert status["mug_hang/evaluation/affordgen_3x3"] == "skipped" and status["mug/mug_001"] == "skipped"
    assert status["mug_hang/report"] == "ran" and status["report"] == "ran"
    assert [(m["recipe"], m["source"]["status"], m["unseen"]["status"]) for m in out["methods"]] == [
        (r, NOT_EVALUATED, NOT_EVALUATED) for r in ("affordgen_3x3", "demogen_1x9", "cpgen_9x1")]
    eval_dir = Path(out["eval_meshes"]["mug-hang"])  # one unseen mug in the library: three generated beside it
    assert sorted(p.name for p in eval_dir.glob("*.obj")) == ["mug_002.obj", "mug_900.obj", "mug_901.obj",
                                                                "mug_902.obj"]
    assert "not evaluated" in (tmp_path / "storage" / "report" / "mug_hang" / "report.md").read_text()
    monkeypatch.setenv("DAGSTER_HOME", str(home))
    with dg.DagsterInstance.get() as instance:
        runs = instance.get_runs()
        assert len(runs) == 3 and all(r.tags.get("affordgen/launched_by", "").startswith("affordgen protocol")
                                      for r in runs)
        assert instance.get_latest_materialization_event(dg.AssetKey(["report"])) is not None
