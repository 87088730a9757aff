"""Regression episodes of the scripted experts on their source meshes, one per failure mode fixed.

The success rates themselves come from ``benchmarks/expert_success.py`` over 50 poses; these pin the
initial poses (episode seeds) at which an earlier expert failed, so the fix stays fixed:

- teapot-pour seed 0: planning each pour pose on its own let IK change branch mid-tilt, and the joint
  swing shook the teapot out of the fingers ("the object slipped out of the gripper during a line motion");
- teapot-pour seed 41: the teapot turned in the fingers on the way to the cup, and the tilt planned for
  the old grip broke off its IK branch ("the pour's poses leave the arm's IK branch");
- mug-hang seed 0: the grip turned a little during the long carry, and the threading planned for the
  old grip was out of reach ("no collision-free IK").

The teapot seeds failed on ``teapot_000``, the teapot source until 2026-12-15; they are kept on the
designated source (``teapot_002``), where the same two failure modes would show.
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.sim


@pytest.mark.parametrize(("task", "seed"), [("teapot-pour", 0), ("teapot-pour", 41), ("mug-hang", 0)])
def test_expert_succeeds_where_it_used_to_fail(task: str, seed: int) -> None:
    from affordgen_ops.experts import run_episode
    from affordgen_ops.sim import make_env

    env = make_env(task)
    try:
        result = run_episode(env, seed)
    finally:
        env.close()
    assert result.success, (result.failure, result.verdict)
    assert result.skill_start is not None and result.skill_start < result.skill_end <= result.steps


def test_the_pour_stays_on_one_ik_branch() -> None:
    """Every pour direction the expert accepts moves no joint more than its limit between two tilt poses."""
    import numpy as np

    from affordgen_ops.experts import expert_class
    from affordgen_ops.sim import make_env

    env = make_env("teapot-pour")
    try:
        env.reset(seed=0, options={"reconfigure": True})
        expert = expert_class("teapot-pour")(env)
        u = env.unwrapped
        grasp = expert.choose_grasp()
        in_hand = np.linalg.inv(grasp) @ u.object_matrix()
        plan = expert.pour_plan(in_hand, expert.planner.current_qpos())
        assert plan is not None
        arm = np.array([q[expert.planner.arm_idx] for q in plan[1]])
        assert len(arm) == expert.POUR_STEPS + 1
        assert np.abs(np.diff(arm, axis=0)).max() <= expert.MAX_JOINT_JUMP_RAD
    finally:
        env.close()
