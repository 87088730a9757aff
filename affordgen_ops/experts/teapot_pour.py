"""Teapot pouring expert: side grasp of the handle's outer bar, carry, tilt the spout over the cup.

1. Grasp stage: the gripper approaches the handle horizontally from outside, toward the body, and
   closes across the bar at the affording point (``handle_grip``; the bar's centre from the mesh).
2. Transition: lift, then a collision-aware move to a pose upright beside the cup, the pour
   direction (object axis toward the function point) pointing at the cup.
3. Skill: the teapot tilts 45 degrees about the horizontal axis across the pour direction, in nine
   5-degree poses solved as one chain of nearby IK solutions and followed as one joint path (so the
   arm never changes IK branch with the teapot tilted), ending with the function point
   (``spout_tip``) 6 cm above the cup's opening; hold.

Mug pouring (``mug_pour.py``) is this expert with the mug's ``pour_lip`` as the function point.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.experts.base import Expert, chord_center, flip_closing, grasp_frame, rot_axis, rot_z
from affordgen_ops.experts.planning import PlanningError
from affordgen_ops.sim.success import pour_direction

Z = np.array([0.0, 0.0, 1.0])


def side_handle_grasps(
    mesh, grip: np.ndarray, depth: float = 0.006, pitches_deg: tuple[float, ...] = (0.0, 30.0, 50.0, 65.0)
) -> list[np.ndarray]:
    """Object-frame TCP poses closing across a handle's outer bar, approached from outside and above.

    The outward direction is the horizontal one from the object's vertical axis to the grip point; the
    approach comes in against it, horizontal or pitched down (the fingers still straddle the bar).
    Both finger orders are returned: which one the arm reaches depends on the object's yaw.
    """
    outward = np.array([grip[0], grip[1], 0.0])
    outward /= np.linalg.norm(outward)
    center = chord_center(mesh, grip, -outward)
    if center is None:
        center = grip - outward * 0.006
    closing = np.cross(Z, -outward)
    frames = []
    for pitch in np.radians(pitches_deg):
        approach = -outward * np.cos(pitch) - Z * np.sin(pitch)
        frame = grasp_frame(approach, closing, center + approach * depth)
        frames += [frame, flip_closing(frame)]
    return frames


class PourExpert(Expert):
    TILT_DEG = 45.0
    HEIGHT_ABOVE_RIM_M = 0.06
    PRE_POUR_RAISE_M = 0.06
    INSET = 0.0  #: the function point's target, as a fraction of the rim radius back from the cup's centre
    MAX_REACH_M = 0.7  #: horizontal TCP distance from the robot's base preferred for the pour
    HOLD_STEPS = 15
    POUR_STEPS = 9  #: poses along the tilt (5 degrees apart), each solved by IK from the one before
    MAX_JOINT_JUMP_RAD = 0.35  #: between two of them; more means the IK changed branch mid-pour

    def grasp_candidates(self) -> list[np.ndarray]:
        grip = self.asset.keypoint(self.spec.affording_point)
        return side_handle_grasps(self.mesh, grip)

    def pour_poses(self, in_hand: np.ndarray, yaw_dir: float, steps: int = 5) -> list[np.ndarray]:
        """TCP poses from upright above the cup to poured, for a pour direction of world yaw ``yaw_dir``.

        The object pivots about its function point, which sinks from ``PRE_POUR_RAISE_M`` above its
        final height to ``HEIGHT_ABOVE_RIM_M`` over the cup's opening: the spout never leaves the cup's
        column while the body rises away from the cup.
        """
        f = self.asset.keypoint(self.spec.function_point)
        d_canon = pour_direction(f)
        upright = rot_z(yaw_dir - np.arctan2(d_canon[1], d_canon[0]))
        axis = np.cross(Z, upright @ d_canon)
        d_world = upright @ d_canon
        target_f = self.u.rim_center() + Z * self.HEIGHT_ABOVE_RIM_M - d_world * self.INSET * self.u.cup.rim_radius
        hand = np.linalg.inv(in_hand)
        poses = []
        for k in range(steps + 1):
            frac = k / steps
            rot = rot_axis(axis, np.radians(self.TILT_DEG) * frac) @ upright
            obj = np.eye(4)
            obj[:3, :3] = rot
            obj[:3, 3] = target_f + Z * self.PRE_POUR_RAISE_M * (1 - frac) - rot @ f
            poses.append(obj @ hand)
        return poses

    def pour_plan(self, in_hand: np.ndarray, qpos: np.ndarray) -> tuple[float, list[np.ndarray]] | None:
        """The pour direction (world yaw) to use and the IK solutions of its poses, or None.

        The direction the object already faces if reachable, else the nearest reachable one: the less
        the hand turns, the calmer the transition.
        """
        f = self.asset.keypoint(self.spec.function_point)
        facing = self.u.object_matrix()[:3, :3] @ pour_direction(f)
        current = np.arctan2(facing[1], facing[0])
        saved = self.planner.obstacles
        self.planner.set_obstacles(self.static_points(exclude=(0,)))
        try:
            base = self.planner._base[:2, 3]
            offsets = sorted(np.radians(np.arange(-180, 180, 15)), key=abs)

            def reach(offset: float) -> float:
                return float(np.linalg.norm(self.pour_poses(in_hand, current + offset, steps=1)[0][:2, 3] - base))

            # poses the arm reaches without stretching first (beyond MAX_REACH_M paths get erratic)
            offsets = [o for o in offsets if reach(o) <= self.MAX_REACH_M] + [
                o for o in offsets if reach(o) > self.MAX_REACH_M
            ]
            for offset in offsets:
                solutions = self.pour_chain(in_hand, current + offset, qpos)
                if solutions is not None:
                    return current + offset, solutions
            return None
        finally:
            self.planner.set_obstacles(saved)

    def pour_chain(
        self, in_hand: np.ndarray, yaw: float, qpos: np.ndarray, use_env: bool = True
    ) -> list[np.ndarray] | None:
        """IK solutions of the pour's poses, each seeded by the one before, or None if the chain breaks.

        The first solution may be far from ``qpos`` (the transition gets there); after it, the tilt must
        stay on one IK branch: a large joint jump between two poses 5 degrees apart swings the object
        round and shakes it out of the fingers.
        """
        arm = self.planner.arm_idx
        q, out = qpos, []
        for pose in self.pour_poses(in_hand, yaw, steps=self.POUR_STEPS):
            nxt = self.planner.ik(pose, q, use_env=use_env)
            if nxt is None or (out and np.abs(nxt[arm] - q[arm]).max() > self.MAX_JOINT_JUMP_RAD):
                return None
            out.append(nxt)
            q = nxt
        return out

    def _pour_chain_from(self, grip: np.ndarray, yaw: float, qpos: np.ndarray) -> list[np.ndarray] | None:
        # the spout reaching over the rim may graze the cup's collision margin: then without the scene
        return self.pour_chain(grip, yaw, qpos) or self.pour_chain(grip, yaw, qpos, use_env=False)

    def skill_check(self, in_hand: np.ndarray, q_lift: np.ndarray) -> list[np.ndarray] | None:
        plan = self.pour_plan(in_hand, q_lift)
        return None if plan is None else plan[1]

    def script(self) -> None:
        in_hand = self.pick(self.choose_grasp())
        plan = self.pour_plan(in_hand, self.planner.current_qpos())
        if plan is None:
            raise PlanningError("no reachable pouring pose over the cup")
        yaw = plan[0]
        self.planner.set_obstacles(self.static_points(exclude=(0,)))
        self.transit(self.pour_poses(in_hand, yaw)[0])
        grip = self.tcp_to_object()  # re-measured: the grip may have shifted on the way
        chain = self._pour_chain_from(grip, yaw, self.planner.current_qpos())
        if chain is None:
            # The tilt breaks off from where the transition arrived: it came in on another IK branch, or
            # the grip turned on the way. Plan the pour again for the grip as it is (another direction if
            # need be) and go over, in joint space, to the start of that chain.
            replan = self.pour_plan(grip, self.planner.current_qpos())
            if replan is None:
                raise PlanningError("the pour's poses leave the arm's IK branch")
            yaw, chain = replan
            self.move_to_qpos(chain[0])
        self.mark_skill_start()
        here = self.planner.current_qpos()
        self.runner.follow(self.planner.through(chain[1:], here, use_env=False), settle_steps=0)
        self._check_hold("pour")
        self.runner.hold(self.HOLD_STEPS)
        self.mark_skill_end()


class TeapotPourExpert(PourExpert):
    pass
