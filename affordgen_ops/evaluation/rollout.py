"""One closed-loop rollout of a policy in a task's environment, on one mesh at one start pose.

Observe (``observation``: the training path; skipped for a policy whose ``observes`` is False), act (the
policy's chunk of joint targets, executed one control step each), judge (the physical verdict every
step): until success holds (``limits.SUCCESS_HOLD_STEPS``), the task's step limit, or an object leaving
the workspace. The result
says which, the verdict's unmet checks, and -- on a mesh with ground-truth keypoints -- the keypoint
verdict beside it at the end.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.evaluation.limits import STEP_LIMITS, SUCCESS_HOLD_STEPS, left_workspace
from affordgen_ops.evaluation.observation import joint_state, point_cloud
from affordgen_ops.evaluation.policy_protocol import ACTION_DIM, PolicyMismatchError
from affordgen_ops.sim.scene import TablePose

ENDINGS = ("success", "step_limit", "left_workspace", "error")


@dataclass
class RolloutResult:
    task: str
    mesh: str
    index: int
    seed: int
    poses: list[dict[str, float]]  #: each object's start (x, y, yaw_deg)
    success: bool  #: the physical verdict
    ended_by: str  #: one of ``ENDINGS``
    reasons: list[str]  #: the physical verdict's unmet checks at the end, or the error
    steps: int = 0
    metrics: dict[str, float] = field(default_factory=dict)
    keypoint_success: bool | None = None  #: ground-truth keypoint verdict; None without ground truth
    mcap: str | None = None
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _pose_dict(pose) -> dict[str, float]:
    p = pose if isinstance(pose, TablePose) else TablePose.from_matrix(pose)
    return {"x": round(p.x, 5), "y": round(p.y, 5), "yaw_deg": round(p.yaw_deg, 3)}


def run_rollout(env, policy, task: str, mesh: str, index: int, poses: list, seed: int,
                record: Path | None = None, max_steps: int | None = None) -> RolloutResult:
    """Run one rollout from ``poses`` (one per object: ``TablePose`` or 4x4) with the env's current mesh."""
    from affordgen_ops.trajectories.simcheck import advance

    start = time.perf_counter()
    u = env.unwrapped
    key = "object_poses" if len(poses) > 1 else "object_pose"
    env.reset(seed=seed, options={key: list(poses) if len(poses) > 1 else poses[0], "reconfigure": True})
    policy.reset()
    limit = max_steps or STEP_LIMITS[task]
    need = SUCCESS_HOLD_STEPS.get(task, 1)
    num_points = getattr(policy.config, "num_points", None) or 1024
    recorder = None
    if record is not None:
        from affordgen_ops.evaluation.recording import RolloutRecorder

        recorder = RolloutRecorder(env)
    observes = bool(getattr(policy, "observes", True))  # a policy that never looks is not rendered for
    steps, held, ended = 0, 0, "step_limit"
    verdict = u.physical_verdict()
    while steps < limit and ended == "step_limit":
        cloud = point_cloud(env, num_points) if observes else np.zeros((0, 3), dtype=np.float32)
        if recorder is not None:
            recorder.observed(cloud)
        chunk = np.asarray(policy.act(cloud, joint_state(env)), dtype=np.float32)
        if chunk.ndim != 2 or chunk.shape[1] != ACTION_DIM or len(chunk) == 0:
            raise PolicyMismatchError(f"the policy returned actions of shape {chunk.shape}, not (Ta, {ACTION_DIM})")
        n = int(getattr(policy.config, "n_action_steps", len(chunk)) or len(chunk))
        for action in chunk[:n]:
            if recorder is not None:
                recorder(env, action)
            advance(env, action)
            steps += 1
            verdict = u.physical_verdict()
            held = held + 1 if verdict.success else 0
            if held >= need:
                ended = "success"
            elif any(left_workspace(u.object_matrix(i)[:3, 3]) for i in range(len(u.objects))):
                ended = "left_workspace"
            if ended != "step_limit" or steps >= limit:
                break
    unheld = ended == "step_limit" and verdict.success  # passing, but not yet for the hold
    verdict_reasons = ["success_not_held"] if unheld else verdict.failed()
    keypoint = u.evaluate_state() if u.has_keypoints() else None
    result = RolloutResult(
        task, mesh, index, int(seed), [_pose_dict(p) for p in poses], ended == "success", ended,
        [] if ended == "success" else (verdict_reasons + ([ended] if ended != "step_limit" else [])),
        steps, dict(verdict.metrics), None if keypoint is None else bool(keypoint.success),
    )
    if recorder is not None:
        result.mcap = str(recorder.write(record, result.success, seed, {
            "task": task, "mesh": mesh, "index": index, "poses": result.poses, "ended_by": ended,
            "reasons": result.reasons, "steps": steps, "keypoint_success": result.keypoint_success,
            "mesh_file": str(u.object_asset.mesh_path)}))
    result.seconds = round(time.perf_counter() - start, 3)
    return result
