"""Rollouts across processes: one environment per worker, the policy loaded once per worker.

``evaluate_policy`` checks the policy against the task and every mesh in this process first (one line per
bad mesh, which then fails its own row only), then runs each (mesh, rollout) as a job. With one worker the
jobs run here; with more, in a ``ProcessPoolExecutor`` of spawned processes (SAPIEN and torch do not
survive a fork), each building its environment on its first job and swapping the mesh between jobs.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from affordgen_ops.conventions import TASKS, evaluation_seed
from affordgen_ops.errors import AffordGenError
from affordgen_ops.evaluation.meshes import EvaluationMesh, evaluation_asset
from affordgen_ops.evaluation.policies import PolicySource, load_policy
from affordgen_ops.evaluation.policy_protocol import PolicyMismatchError, check_policy
from affordgen_ops.evaluation.rollout import RolloutResult, run_rollout
from affordgen_ops.evaluation.table import EvaluationSummary, summarise


@dataclass(frozen=True)
class EvaluationJob:
    mesh: EvaluationMesh
    index: int
    run_seed: int
    record: Path | None = None  #: where its MCAP goes (None: not recorded)
    poses: tuple | None = None  #: explicit start poses (one per object); None: drawn (``poses.evaluation_pose``)


def plan_jobs(meshes: list[EvaluationMesh], poses: int, user_seed: int, out_dir: Path | None,
              record: bool = True) -> list[EvaluationJob]:
    run_seed = evaluation_seed(user_seed)
    return [EvaluationJob(m, i, run_seed, Path(out_dir) / m.name / "rollouts" / f"{i:03d}.mcap"
                          if (record and out_dir is not None) else None)
            for m in meshes for i in range(poses)]


class _Worker:
    """A task's environment and policy, living in one process."""

    def __init__(self, task: str, source: PolicySource, cache_dir: Path | None, max_steps: int | None = None,
                 policy=None) -> None:
        self.task = task
        self.max_steps = max_steps
        self.policy = policy if policy is not None else load_policy(source)
        self.cache_dir = cache_dir
        self.env = None
        self.assets: dict[str, object] = {}

    def run(self, job: EvaluationJob) -> RolloutResult:
        from affordgen_ops.evaluation.poses import evaluation_pose, rollout_seed
        from affordgen_ops.sim import make_env

        name = job.mesh.name
        seed = rollout_seed(job.run_seed, name, job.index)
        try:
            asset = self.assets.get(name) or evaluation_asset(job.mesh, TASKS[self.task].category, self.cache_dir)
            self.assets[name] = asset
            if self.env is None:
                self.env = make_env(self.task, asset)
            elif self.env.unwrapped.object_asset.identity != asset.identity:
                self.env.reset(seed=0, options={"object_asset": asset})
            poses = list(job.poses) if job.poses is not None else evaluation_pose(self.env, job.run_seed, name,
                                                                                 job.index)
            return run_rollout(self.env, self.policy, self.task, name, job.index, poses, seed, job.record,
                               self.max_steps)
        except PolicyMismatchError:
            raise
        except (AffordGenError, RuntimeError, ValueError) as exc:  # this mesh cannot be simulated: its row only
            if self.env is not None and not isinstance(exc, AffordGenError):
                self.env.close()
                self.env = None
            line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if job.mesh.path.name not in line:
                line = f"{job.mesh.path.name}: {line}"
            return RolloutResult(self.task, name, job.index, seed, [], False, "error", [line])

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


_WORKER: _Worker | None = None


def _init(task: str, source: PolicySource, cache_dir: Path | None, max_steps: int | None) -> None:
    global _WORKER
    _WORKER = _Worker(task, source, cache_dir, max_steps)


def _run(job: EvaluationJob) -> RolloutResult:
    return _WORKER.run(job)


def check_meshes(task: str, meshes: list[EvaluationMesh], cache_dir: Path | None) -> dict[str, str]:
    """Each mesh that cannot become an asset (unreadable, wrong category), with its one-line reason."""
    errors = {}
    for mesh in meshes:
        try:
            evaluation_asset(mesh, TASKS[task].category, cache_dir)
        except AffordGenError as exc:
            errors[mesh.name] = str(exc)
    return errors


def evaluate_policy(task: str, source: PolicySource, meshes: list[EvaluationMesh], poses: int, user_seed: int,
                    out_dir: Path | None = None, workers: int = 1, record: bool = True,
                    cache_dir: Path | None = None, jobs: list[EvaluationJob] | None = None,
                    max_steps: int | None = None,
                    progress: Callable[[RolloutResult], None] | None = None) -> EvaluationSummary:
    """``poses`` rollouts of the policy on every mesh (or the given ``jobs``), the summary and per-mesh tables."""
    if task not in TASKS:
        raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    from affordgen_ops.sim.camera import NUM_POINTS

    policy = load_policy(source)
    check_policy(policy, task, NUM_POINTS, where=Path(source.path).name)
    errors = check_meshes(task, meshes, cache_dir)
    good = [m for m in meshes if m.name not in errors]
    todo = jobs if jobs is not None else plan_jobs(good, poses, user_seed, out_dir, record)
    todo = [j for j in todo if j.mesh.name not in errors]
    results: list[RolloutResult] = []
    if workers <= 1 or len(todo) <= 1:
        worker = _Worker(task, source, cache_dir, max_steps, policy)
        try:
            for job in todo:
                results.append(worker.run(job))
                if progress:
                    progress(results[-1])
        finally:
            worker.close()
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init,
                                 initargs=(task, source, cache_dir, max_steps)) as pool:
            for future in as_completed([pool.submit(_run, j) for j in todo]):
                results.append(future.result())
                if progress:
                    progress(results[-1])
    return summarise(task, user_seed, results, out_dir, errors)
