"""Regrasp: a grasp chosen among several candidates by running them in the simulator.

A pinch on a handle's bar holds or slips by physics the plan cannot see: how far the grip sits from the
object's centre of mass along the bar sets the torque the fingers' friction must hold as the object is
lifted and carried (a teapot held by its handle pivots about the fingers; a mug can swing so that its
body meets the rack at the skill's start). A person who feels the object slip puts it down and takes it
again a little further along the handle. ``run_with_regrasp`` does that: it runs the episode with the
grasp as replayed, and when that run fails -- the object not held or lost on the way, the skill's start
out of collision-free reach with the grip measured, or the task unmet -- runs it again from a fresh
scene at the same pose with the grasp slid along what it holds (``Episode.slide_axis``, the bar the
fingers reach; ``plan.grasp_slide_axis``) by ``REGRASP_SLIDES_M``, and keeps the first run that
succeeds (else the first run, whose failure is the grasp as replayed). Orientation and approach are
unchanged; the carry and the skill are planned from each candidate's own measured grip, as always.

Each candidate is a full, recorded run of the same pose and seed, so what is kept is exactly what the
physics did with that grasp: nothing is stitched. A mesh whose handle is no bar (``slide_axis`` zero) has
one candidate and runs exactly as without regrasp.

``generate`` runs it in place of ``simcheck.run_episode`` (same arguments and result);
``PlanConfig.regrasp`` False makes it exactly ``run_episode``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from affordgen_ops.sim.scene import TablePose
from affordgen_ops.trajectories.plan import Episode, EpisodePlanner
from affordgen_ops.trajectories.simcheck import Execution
from affordgen_ops.trajectories.simcheck import run_episode as _run_episode

#: Slides (m, along the bar) of the grasp candidates tried after the replayed one fails, in order.
REGRASP_SLIDES_M = (0.01, -0.01)


def grasp_candidates(episode: Episode, slides_m: tuple[float, ...] = REGRASP_SLIDES_M) -> list[Episode]:
    """The replayed grasp first, then the same grasp slid along ``episode.slide_axis`` by each of
    ``slides_m`` (none where the grasped part is no bar)."""
    axis = np.asarray(episode.slide_axis, dtype=float)
    if not np.any(axis):
        return [episode]
    return [episode] + [replace(episode, grasp_shift=episode.grasp_shift + s * axis) for s in slides_m]


def run_with_regrasp(env, planner: EpisodePlanner, episode: Episode, pose: TablePose, seed: int,
                     lead_s: float = 0.0, fresh_scene: bool = True,
                     slides_m: tuple[float, ...] = REGRASP_SLIDES_M, **run_options) -> Execution:
    """``simcheck.run_episode`` over the grasp candidates (``grasp_candidates``): the first success, else
    the replayed grasp's run. Every candidate starts from a freshly built scene (``fresh_scene`` is for
    the first only: later ones always rebuild, or the failed run's contacts would carry over);
    ``run_options`` go to ``run_episode`` as they are (e.g. ``fast``)."""
    if not getattr(planner.config, "regrasp", True):
        slides_m = ()
    first: Execution | None = None
    spent = {"simulation_s": 0.0, "planning_s": 0.0}  # the failed candidates' time counts too
    for k, candidate in enumerate(grasp_candidates(episode, slides_m)):
        run = _run_episode(env, planner, candidate, pose, seed, lead_s, fresh_scene or k > 0, **run_options)
        if run.success or first is None:
            run.metrics["regrasp_slide_m"] = 0.0 if k == 0 else float(slides_m[k - 1])
            run.metrics["regrasp_candidates_run"] = float(k + 1)
        if run.success:
            run.simulation_s += spent["simulation_s"]
            run.planning_s += spent["planning_s"]
            return run
        spent["simulation_s"] += run.simulation_s
        spent["planning_s"] += run.planning_s
        first = first or run
    first.metrics["regrasp_candidates_run"] = float(k + 1)
    first.simulation_s = spent["simulation_s"]
    first.planning_s = spent["planning_s"]
    return first
