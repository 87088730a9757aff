"""Generation's speed-ups (issue 16) on the real simulator and planner: each one answers exactly as the code
it replaces, and the settling rule stops holding a pressed or held object that does not move."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from affordgen_ops.experts.planning import coarse_to_fine, pose7, pose7s
from affordgen_ops.sim.assets import fixture_asset
from affordgen_ops.sim.convex import FAST_DECOMPOSITION


def test_path_poses_convert_as_one_by_one():
    """``pose7s`` of a path gives each pose's ``pose7`` bit for bit, orthogonal or not."""
    rng = np.random.default_rng(0)
    mats = np.tile(np.eye(4), (40, 1, 1))
    mats[:, :3, :3] = Rotation.random(40, random_state=1).as_matrix()
    mats[:, :3, 3] = rng.normal(size=(40, 3))
    mats[::5, :3, :3] *= 1.0000001  # not orthogonal: scipy's SVD path
    np.testing.assert_array_equal(pose7s(mats), np.stack([pose7(m) for m in mats]))
    assert pose7s(np.zeros((0, 4, 4))).shape == (0, 7)


def _actions(count: int) -> np.ndarray:
    """A reach away from the rest pose and back, the gripper closing half-way: every joint target moves."""
    from affordgen_ops.sim.scene import REST_QPOS

    away = REST_QPOS[:7] + np.array([0.4, 0.3, -0.3, 0.4, 0.3, -0.3, 0.5])
    ramp = np.sin(np.linspace(0.0, np.pi, count))[:, None]
    arm = REST_QPOS[:7] + ramp * (away - REST_QPOS[:7])
    gripper = np.where(np.arange(count) < count // 2, 1.0, -1.0)[:, None]
    return np.hstack([arm, gripper]).astype(np.float32)


@pytest.mark.sim
def test_direct_drive_steps_a_pour_as_maniskill_does(tmp_path: Path):
    """The same actions from the same reset, through ManiSkill's controllers and through ``DirectDrive``:
    the same states step by step, the teapot's liquid (moved after every control step) included."""
    import torch

    from affordgen_ops.sim import make_env
    from affordgen_ops.trajectories.simcheck import DirectDrive, Recorder, advance

    env = make_env("teapot-pour", fixture_asset("teapot", tmp_path, FAST_DECOMPOSITION), render_backend="none")
    try:
        assert DirectDrive.applies(env)
        actions = _actions(40)
        runs = {}
        for direct in (False, True):
            env.reset(seed=3, options={"reconfigure": True})
            recorder = Recorder(env, len(actions) + 1)
            drive = DirectDrive(env)
            targets = drive.targets(torch.from_numpy(actions))
            for action, target in zip(actions, targets, strict=True):
                recorder()
                drive.step(target) if direct else advance(env, action)
            recorder()
            runs[direct] = (recorder.arrays(), env.unwrapped.liquid.positions(), env.unwrapped.elapsed_steps)
        (slow, slow_liquid, slow_steps), (fast, fast_liquid, fast_steps) = runs[False], runs[True]
        for key in slow:
            np.testing.assert_array_equal(fast[key], slow[key], err_msg=key)
        np.testing.assert_array_equal(fast_liquid, slow_liquid)
        assert int(fast_steps) == int(slow_steps) == len(actions)
        assert np.abs(slow["qpos"][-1] - slow["qpos"][0]).max() > 0.05  # the arm did move
    finally:
        env.close()


@pytest.mark.sim
def test_the_batched_held_object_check_answers_as_one_by_one(tmp_path: Path):
    """A held mug checked against the scene's points and the arm's links a whole path at a time gives,
    path by path, the answer of checking each configuration alone; the box bounding the grown hulls drops
    no point the sphere-and-planes rule finds inside; and the base transform computed once
    gives mplib's goal in the base frame bit for bit."""
    import trimesh

    from affordgen_ops.sim import make_env
    from affordgen_ops.sim.convex import convex_parts
    from affordgen_ops.sim.scene import REST_QPOS
    from affordgen_ops.trajectories.arm import GenerationArmPlanner

    asset = fixture_asset("mug", tmp_path, FAST_DECOMPOSITION)
    env = make_env("mug-hang", asset, render_backend="none")
    try:
        env.reset(seed=0)
        planner = GenerationArmPlanner(env)
        _, hulls = convex_parts(asset.mesh_path, FAST_DECOMPOSITION)
        held = np.eye(4)
        held[:3, 3] = [0.0, 0.0, 0.06]  # the mug hangs just below the fingers, toward the wrist's links
        planner.attach(hulls, held)
        box = trimesh.creation.box(extents=[0.3, 0.3, 0.02])
        box.apply_translation([0.45, 0.0, 0.25])
        planner.set_obstacles(trimesh.sample.sample_surface_even(box, 1500, seed=0)[0])
        rng = np.random.default_rng(0)
        lo, hi = planner.limits[:, 0], planner.limits[:, 1]
        answers = []
        for _ in range(60):
            start = REST_QPOS[:7] + rng.normal(scale=0.6, size=7)
            path = np.clip(start + np.linspace(0, 1, 8)[:, None] * rng.normal(scale=0.2, size=7), lo, hi)
            batched = planner.attached_collides_any(path)
            assert batched == any(planner.attached_collides(q) for q in path)
            answers.append(batched)
            # the robot and the held object, coarse to fine and batched, as each configuration in turn
            assert planner._path_in_collision(path, True) == any(planner._in_collision(q, True) for q in path)
        assert any(answers) and not all(answers)  # both answers were exercised
        order = coarse_to_fine(100)
        assert sorted(order.tolist()) == list(range(100)) and order[0] == 63  # a permutation, middle first
        assert np.ptp(order[:16]) > 80  # its first batch spans the whole path
        centre = np.vstack([h.vertices for h in hulls]).mean(axis=0)
        points = centre + rng.uniform(-0.12, 0.12, size=(3000, 3))
        inside = [any(np.sum((q - c) ** 2) < r and np.all(q @ n <= d) for (n, d), c, r in
                      zip(planner._hull_planes, planner._hull_centres, planner._hull_reach_sq, strict=True))
                  for q in points]  # the rule itself, point by point, without the bounding box
        assert 50 < sum(inside) < 2950
        assert [planner._inside(q[None]) for q in points] == inside
        for _ in range(5):
            target = planner.fk(np.clip(REST_QPOS[:7] + rng.normal(scale=0.3, size=7), lo, hi))
            np.testing.assert_array_equal(planner._goal_wrt_base(pose7(target)),
                                          planner.planner.transform_goal_to_wrt_base(pose7(target)))
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.slow
def test_a_knife_pressed_on_the_food_is_not_held_for_the_whole_settling(recorded_source, tmp_path: Path):
    """At the cut's end the held knife is pressed on the food: PhysX keeps a standing velocity on it while
    its pose stays put. The earlier instantaneous rule held it for all ``max_extra_settle_steps``; the
    rule by the recorded path holds it for none, with the same verdict."""
    from affordgen_ops.trajectories.generate import GenerationConfig, generate_for_mesh
    from affordgen_ops.trajectories.plan import PlanConfig

    source = recorded_source("knife-cut")
    knife = fixture_asset("knife", tmp_path / "fixture", FAST_DECOMPOSITION)
    runs = {}
    for by_path in (False, True):
        config = GenerationConfig(plan=PlanConfig(rest_from_path=by_path))
        summary = generate_for_mesh("knife-cut", source, knife.mesh_path, knife.keypoints, 1, 0, None,
                                    mesh_name="fixture_knife", config=config)
        runs[by_path] = summary.episodes[0]
    earlier, now = runs[False], runs[True]
    assert earlier.success is now.success is True
    extra = PlanConfig().max_extra_settle_steps
    assert earlier.steps - now.steps == extra


def test_remembered_ik_answers_as_pinocchio_does(tmp_path: Path):
    """``ArmPlanner._clik`` remembers pinocchio's IK by its inputs: the first answer and the remembered
    one are pinocchio's own, bit for bit, and a caller changing its copy changes nothing remembered."""
    from affordgen_ops.experts.planning import ArmPlanner
    from affordgen_ops.sim import make_env
    from affordgen_ops.sim.scene import REST_QPOS

    env = make_env("mug-hang", fixture_asset("mug", tmp_path, FAST_DECOMPOSITION), render_backend="none")
    try:
        env.reset(seed=0)
        planner = ArmPlanner(env)
        model, link = planner.planner.pinocchio_model, planner.planner.move_group_link_id
        rng = np.random.default_rng(0)
        lo, hi = planner.limits[:, 0], planner.limits[:, 1]
        converged = 0
        for _ in range(20):
            target = planner.fk(lo + rng.uniform(size=7) * (hi - lo))
            target[:3, 3] += rng.normal(0.0, 0.05, 3)  # some reachable, some not
            goal = planner._goal_wrt_base(pose7(target))
            q0 = planner.planner.pad_qpos(np.asarray(REST_QPOS, dtype=float))
            q, ok, _ = model.compute_IK_CLIK(link, goal, q0)
            first = planner._clik(goal, q0)
            first[0][:] = 0.0  # the caller's copy
            again = planner._clik(goal, q0)
            assert np.array_equal(again[0], np.asarray(q, dtype=float)) and again[1] == bool(ok)
            converged += again[1]
        assert 0 < converged < 20
    finally:
        env.close()


@pytest.mark.sim
def test_an_unreachable_first_pose_fails_before_the_cartesian_paths(recorded_source, tmp_path: Path):
    """``transition_into`` gives up on a first pose that ``feasible_chain``'s seeds find no collision-free
    IK for (the hand in the table) before trying any Cartesian path, with ``feasible_chain``'s own error;
    asking whether a pose is reachable leaves the planner's random draws where they were."""
    from affordgen_ops.experts.planning import table_points
    from affordgen_ops.trajectories.generate import GenerationSession, demos_of
    from affordgen_ops.trajectories.plan import IK, PlanConfig, PlanError

    mug = fixture_asset("mug", tmp_path / "fixture", FAST_DECOMPOSITION)
    with GenerationSession("mug-hang", demos_of(recorded_source("mug-hang"))) as session:
        session.use(mug)
        planner = session.episode_planner(PlanConfig())
        planner.planner.set_obstacles(table_points())
        rest = planner.rest_qpos
        reachable = planner.fk(rest)
        reachable[:3, 3] += [0.05, 0.0, -0.05]
        in_table = reachable.copy()
        in_table[2, 3] = -0.02
        draws = planner.rng.get_state()[1].copy()
        assert planner._reachable(reachable, rest) and not planner._reachable(in_table, rest)
        assert np.array_equal(planner.rng.get_state()[1], draws)

        planning = planner.timings["transition_s"]
        with pytest.raises(PlanError) as failed:
            planner.transition_into("grasp", rest, in_table[None], carrying=False)
        assert planner.timings["transition_s"] == planning  # no Cartesian path was tried
        with pytest.raises(PlanError) as chained:
            planner.feasible_chain("grasp", in_table[None], rest)
        assert failed.value.reason == chained.value.reason == IK and str(failed.value) == str(chained.value)

        path, method, arms, _ = planner.transition_into("grasp", rest, reachable[None], carrying=False)
        assert method in ("screw", "slerp") and len(path) > 1
        assert np.allclose(planner.fk(planner.full_qpos(arms[0], rest)), reachable, atol=1e-3)
