"""Closed-loop evaluation of a policy in a task's environment (paper, "Evaluation"; issue 14).

One module per concept: ``policy_protocol`` (what a policy must offer, checked against the task),
``replay_policy`` (a recorded demonstration replayed open-loop: a real policy for tests and baselines),
``policies`` (loading a checkpoint or a replay by a picklable ``PolicySource``), ``meshes`` (a mesh file
as the simulator takes it, with or without ground-truth keypoints), ``observation`` (the training path:
front camera, crop, farthest point sampling), ``limits`` (step limits, workspace, success hold),
``poses`` (evaluation poses and seeds, disjoint from generation's), ``rollout`` (one rollout),
``recording`` (its MCAP), ``stats`` (Wilson intervals), ``table`` (per-mesh rollout tables and the
summary), ``parallel`` (rollouts across processes).
"""

from affordgen_ops.evaluation.limits import STEP_LIMITS, SUCCESS_HOLD_STEPS, left_workspace
from affordgen_ops.evaluation.parallel import EvaluationJob, evaluate_policy, plan_jobs
from affordgen_ops.evaluation.policies import PolicySource, load_policy
from affordgen_ops.evaluation.policy_protocol import RolloutPolicy, check_policy
from affordgen_ops.evaluation.replay_policy import ReplayPolicy
from affordgen_ops.evaluation.rollout import RolloutResult, run_rollout
from affordgen_ops.evaluation.stats import wilson_interval
from affordgen_ops.evaluation.table import EvaluationSummary, summarise, write_mesh_table

__all__ = [
    "STEP_LIMITS",
    "SUCCESS_HOLD_STEPS",
    "EvaluationJob",
    "EvaluationSummary",
    "PolicySource",
    "ReplayPolicy",
    "RolloutPolicy",
    "RolloutResult",
    "check_policy",
    "evaluate_policy",
    "left_workspace",
    "load_policy",
    "plan_jobs",
    "run_rollout",
    "summarise",
    "wilson_interval",
    "write_mesh_table",
]
