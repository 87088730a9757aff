"""Issue 17's mechanisms on plain values: a mug on the rack's base plate is not hanging, and the retries
of a mesh without a success are seeded apart from its poses and say in one line why none succeeded."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pyarrow.parquet as pq

from affordgen_ops.conventions import is_evaluation_seed
from affordgen_ops.sim.mug_hang import RACK_BASE_TOP_M
from affordgen_ops.sim.success import PhysicalHangState, physical_hang_success
from affordgen_ops.trajectories.retry import retry_seed, why_none


def _hang(lowest_z: float, floor_z: float) -> PhysicalHangState:
    return PhysicalHangState(grasped=False, touching_table=False, touching_rack=True, touching_robot=False,
                             lowest_z=lowest_z, linear_speed=0.0, angular_speed=0.0, floor_z=floor_z)


def test_a_mug_lying_on_the_rack_base_is_not_hanging() -> None:
    on_plate = physical_hang_success(_hang(RACK_BASE_TOP_M + 0.001, RACK_BASE_TOP_M))
    assert not on_plate.success and on_plate.failed() == ["off_table"]
    # the same state judged against the table alone passed before: 13 mm is above the 10 mm clearance
    assert physical_hang_success(_hang(RACK_BASE_TOP_M + 0.001, 0.0)).success
    assert physical_hang_success(_hang(0.11, RACK_BASE_TOP_M)).success


def test_retry_seeds_are_generation_seeds_apart_from_the_run() -> None:
    seeds = [retry_seed(0, k) for k in range(5)]
    assert len(set(seeds)) == 5 and 0 not in seeds
    assert not any(is_evaluation_seed(s) for s in seeds)
    assert seeds == [retry_seed(0, k) for k in range(5)]  # deterministic


def test_why_none_is_one_line_with_the_commonest_failure() -> None:
    episodes = [{"success": False, "failure_reason": "task", "failure_detail": "unmet: on_rack"}] * 3 + \
        [{"success": False, "failure_reason": "ik", "failure_detail": "no IK solution"}]
    line = why_none(episodes, "mug_c")
    assert "\n" not in line and line.startswith("mug_c: no success in 4 poses (3 x task: unmet: on_rack")
    assert why_none([{"success": True}]) == ""


def test_a_hole_keypoint_ends_in_the_loop_with_clearance() -> None:
    import numpy as np

    from affordgen_ops.correspondence.holes import HOLE_KEYPOINTS, refine_hole
    from affordgen_ops.meshes.generators import generate

    mug = generate("mug", 1003)
    truth = np.asarray(mug.keypoints["handle_hole"])
    off = truth + np.array([0.006, 0.0, -0.005])  # on the handle's inner side, low
    placed, clearance = refine_hole(mug.mesh, off, HOLE_KEYPOINTS["handle_hole"])
    assert np.linalg.norm(placed - truth) < 0.5 * np.linalg.norm(off - truth)
    assert clearance > 0.008  # the prong (5.5 mm radius) passes
    # far from any loop (beside the body, nothing around it): the estimate is kept
    beside = np.array([-0.2, 0.0, 0.05])
    kept, none = refine_hole(mug.mesh, beside)
    assert np.allclose(kept, beside) and none == 0.0


def test_an_edge_keypoint_ends_at_the_middle_of_the_cutting_edge() -> None:
    """A point voted toward the heel and into the blade (as on ``knife_generated_4003``) ends on the edge,
    near the blade's middle; an estimate off the blade, or a mesh with no blade, is kept."""
    import numpy as np
    import trimesh

    from affordgen_ops.correspondence.edges import EDGE_KEYPOINTS, refine_edge
    from affordgen_ops.meshes.generators import generate

    knife = generate("knife", 4003)
    truth = np.asarray(knife.keypoints["blade_edge_mid"])
    off = truth + np.array([-0.012, 0.006, 0.0])  # 12 mm toward the heel, 6 mm into the blade
    placed, moved = refine_edge(knife.mesh, off, EDGE_KEYPOINTS["blade_edge_mid"])
    assert np.linalg.norm(placed - truth) < 0.5 * np.linalg.norm(off - truth) and moved > 0.01
    # on the surface, and its outermost point toward the edge there
    assert trimesh.proximity.ProximityQuery(knife.mesh).signed_distance(placed[None])[0] > -1e-4
    beside = truth + np.array([0.0, 0.0, 0.08])  # 8 cm above the blade: not this blade's edge
    kept, none = refine_edge(knife.mesh, beside)
    assert np.allclose(kept, beside) and none == 0.0
    box = trimesh.creation.box((0.2, 0.04, 0.02))  # even thickness along its length: no blade
    kept, none = refine_edge(box, np.array([0.0, -0.02, 0.0]))
    assert np.allclose(kept, [0.0, -0.02, 0.0]) and none == 0.0


def test_successful_retries_fold_into_the_mesh_parquet(tmp_path: Path) -> None:
    """A rescued mesh's retry reaches the episodes stage: rows renumbered after the mesh's own, records
    marked ``retry``, the failed retry left out, the schema and the yield's summary unchanged."""
    from affordgen_ops.episodes.trajectory import iter_episodes
    from affordgen_ops.trajectories.retry import fold_retries
    from affordgen_ops.trajectories.store import SCHEMA, read_episodes, read_metadata, write_trajectories
    from tests.test_generation import _rows

    def failed(rows):
        return replace(rows, success=False, failure_reason="task", failure_detail="unmet: on_rack")

    summary = {"attempts": 2, "successes": 0}
    main = write_trajectories(tmp_path / "trajectories.parquet", "mug-hang", "mug_x", 0,
                              [failed(_rows(0, 6)), failed(_rows(1, 4))],
                              {"summary": summary, "episodes": [{"episode": 0}, {"episode": 1}]})
    rescued = write_trajectories(tmp_path / "retry_0.parquet", "mug-hang", "mug_x", 91, [_rows(0, 5)],
                                 {"episodes": [{"episode": 0, "success": True}]})
    lost = write_trajectories(tmp_path / "retry_1.parquet", "mug-hang", "mug_x", 92, [failed(_rows(0, 3))],
                              {"episodes": [{"episode": 0, "success": False}]})
    assert fold_retries(main, [rescued, lost]) == 1
    table = pq.read_table(main)
    assert table.schema.remove_metadata().equals(SCHEMA) and table.num_rows == 6 + 4 + 5
    assert [(e["episode"], e.get("retry", False)) for e in read_episodes(main)] == [(0, False), (1, False), (2, True)]
    assert read_metadata(main)["summary"] == summary
    episodes = list(iter_episodes(main))
    assert [e.episode for e in episodes] == [2] and episodes[0].seed == 91
