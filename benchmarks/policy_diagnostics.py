"""Why does a trained policy fail in closed loop? Four measurements on its own training episodes.

A policy that fails on unseen meshes may fail for the data (demonstrations that do not reproduce), the
observation path (what the policy sees in the environment differs from what it was trained on) or the
policy itself (undertrained: it ignores the point cloud and acts the average of its demonstrations).
Each is measured on the episodes the policy was *trained* on, at their own start poses, so a failure here
is not about new shapes:

- **replay**: the episode's recorded actions, open loop, from its start pose (the physical verdict). A
  demonstration that does not replay teaches a motion that does not work.
- **observation gap**: mean symmetric Chamfer distance (mm) between the training cloud at frame 0 and what
  the environment's camera gives the policy there (``evaluation.observation``), and how far the policy's
  first action chunk moves between the two (rad).
- **in-sample error**: mean absolute arm-joint error (rad) of the policy's chunk against the recorded
  actions at frames ``--times``, fed the training cloud and state.
- **vision**: every episode starts at the same joint state, so only the cloud tells them apart. The spread
  (std over episodes, rad) of the policy's first-chunk joint-0 target against the spread of the
  demonstrations' joint 0 two seconds later: a policy that reads the cloud follows the demonstrations'
  spread; one that ignores it has none.
- **closed loop** (``--closed-loop K``): the policy itself from the first K episodes' start poses.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/policy_diagnostics.py --task mug-hang \\
        --checkpoint storage/policy/mug_hang/affordgen_3x3 \\
        --dataset storage/dataset/mug_hang/affordgen_3x3/dataset.zarr --closed-loop 2
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from affordgen_ops.conventions import TASKS

LOOK_AHEAD_STEPS = 40  #: two seconds at 20 Hz: where the demonstrations have visibly parted


@dataclass
class EpisodeDiagnosis:
    mesh: str
    episode: str
    pose: tuple[float, float]
    replay: str = ""
    chamfer_mm: float = float("nan")
    gap_rad: float = float("nan")
    errors: dict[int, float] = field(default_factory=dict)
    first_j0: float = float("nan")
    demo_j0: float = float("nan")
    closed_loop: str = ""


def episode_files(episodes: Path | None, dataset: Path | None, limit: int | None) -> list[Path]:
    """The episode MCAPs a DP3 store was exported from (its ``episodes`` attribute), or those in a folder."""
    if dataset is not None:
        import zarr

        records = zarr.open(str(dataset), mode="r").attrs.get("episodes", [])
        files = [Path(r["folder"]) / r["file"] for r in records]
    else:
        files = sorted(episodes.glob("*/episode_*.mcap")) or sorted(episodes.glob("episode_*.mcap"))
    return files[:limit] if limit else files


def chamfer_mm(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    return 1000.0 * 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def first_chunk(policy, cloud: np.ndarray, state: np.ndarray) -> np.ndarray:
    policy.reset(seed=0)
    return np.asarray(policy.act(np.asarray(cloud, np.float32)[:, :3], np.asarray(state, np.float32)))


def diagnose(task: str, checkpoint: Path, files: list[Path], times: list[int],
             closed_loop: int) -> list[EpisodeDiagnosis]:
    from affordgen_ops.canonical_store import MESH_FILE
    from affordgen_ops.conventions import stage_dir
    from affordgen_ops.demos import read_demo
    from affordgen_ops.evaluation.observation import joint_state, point_cloud
    from affordgen_ops.evaluation.replay_policy import ReplayPolicy
    from affordgen_ops.evaluation.rollout import run_rollout
    from affordgen_ops.policy.inference import Policy
    from affordgen_ops.sim import make_env
    from affordgen_ops.sim.assets import ObjectAsset

    policy = Policy.load(checkpoint)
    category = TASKS[task].category
    env, rows = None, []
    for k, path in enumerate(files):
        demo = read_demo(path)
        start = demo.object_matrix(0, 0)
        mesh_file = Path(demo.mesh["path"])
        if not mesh_file.is_file():
            # moved with its storage root: <root>/episodes/<task>/<mesh>/episode_*.mcap -> its canonical mesh
            mesh_file = stage_dir(path.parents[3], "canonical_meshes", category, path.parent.name) / MESH_FILE
        asset = ObjectAsset(category, mesh_file, {}, name=path.parent.name)
        if env is None:
            env = make_env(task, asset)
        elif env.unwrapped.object_asset.identity != asset.identity:
            env.reset(seed=0, options={"object_asset": asset})
        row = EpisodeDiagnosis(path.parent.name, path.name, (float(start[0, 3]), float(start[1, 3])))
        seed = int(demo.seed or 0)
        replay = run_rollout(env, ReplayPolicy(demo.action, task, policy.config.n_action_steps), task,
                             row.mesh, 0, [start], seed)
        row.replay = "success" if replay.success else ",".join(replay.reasons) or replay.ended_by
        env.reset(seed=seed, options={"object_pose": start, "reconfigure": True})
        live = point_cloud(env, policy.config.num_points)
        row.chamfer_mm = chamfer_mm(live, demo.points[0][:, :3])
        trained = first_chunk(policy, demo.points[0], demo.qpos[0])
        row.gap_rad = float(np.abs(first_chunk(policy, live, joint_state(env))[:, :7] - trained[:, :7]).mean())
        row.first_j0 = float(trained[-1, 0])
        row.demo_j0 = float(demo.action[min(LOOK_AHEAD_STEPS, len(demo.action) - 1), 0])
        for t in times:
            if t < len(demo.action):
                chunk = first_chunk(policy, demo.points[t], demo.qpos[t])
                row.errors[t] = float(np.abs(chunk[:, :7] - demo.action[t:t + len(chunk), :7][:len(chunk)]).mean())
        if k < closed_loop:
            result = run_rollout(env, policy, task, row.mesh, 0, [start], seed)
            row.closed_loop = "success" if result.success else ",".join(result.reasons) or result.ended_by
        rows.append(row)
        print(f"  {row.mesh}/{row.episode}: replay {row.replay}", file=sys.stderr, flush=True)
    if env is not None:
        env.close()
    return rows


def table(rows: list[EpisodeDiagnosis], times: list[int]) -> str:
    head = ["mesh", "episode", "start (x, y) m", "replay", "Chamfer live vs train (mm)",
            "first chunk, live vs train (rad)"]
    head += [f"error at frame {t} (rad)" for t in times] + ["closed loop"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        cells = [r.mesh, r.episode, f"{r.pose[0]:.3f}, {r.pose[1]:.3f}", r.replay, f"{r.chamfer_mm:.1f}",
                 f"{r.gap_rad:.3f}"] + [f"{r.errors[t]:.3f}" if t in r.errors else "" for t in times]
        lines.append("| " + " | ".join(cells + [r.closed_loop or "not run"]) + " |")
    replays = sum(r.replay == "success" for r in rows)
    spread_policy = float(np.std([r.first_j0 for r in rows]))
    spread_demo = float(np.std([r.demo_j0 for r in rows]))
    ahead = f"demonstrations {LOOK_AHEAD_STEPS} steps in"
    closed = [r for r in rows if r.closed_loop]
    lines += ["", "| summary | value |", "| --- | ---: |",
              f"| replays that succeed | {replays}/{len(rows)} |",
              f"| mean Chamfer, live vs training cloud (mm) | {np.mean([r.chamfer_mm for r in rows]):.1f} |",
              f"| mean first-chunk change, live vs training cloud (rad) | {np.mean([r.gap_rad for r in rows]):.3f} |",
              f"| spread of joint 0 over episodes: policy's first chunk (rad) | {spread_policy:.3f} |",
              f"| spread of joint 0 over episodes: {ahead} (rad) | {spread_demo:.3f} |",
              f"| closed loop from training poses | {sum(r.closed_loop == 'success' for r in closed)}/{len(closed)} |"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=sorted(TASKS))
    parser.add_argument("--checkpoint", type=Path, required=True, help="a policy folder (affordgen policy train)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--dataset", type=Path, help="the DP3 store it was trained on (its episodes are read)")
    source.add_argument("--episodes", type=Path, help="a folder of episodes: <mesh>/episode_*.mcap or episode_*.mcap")
    parser.add_argument("--max-episodes", type=int, default=None)
    parser.add_argument("--times", type=int, nargs="+", default=[0, 60, 120, 200, 300])
    parser.add_argument("--closed-loop", type=int, default=0, help="roll the policy out from the first K start poses")
    args = parser.parse_args(argv)
    files = episode_files(args.episodes, args.dataset, args.max_episodes)
    if not files:
        print(f"{args.dataset or args.episodes}: no episodes listed or found", file=sys.stderr)
        return 2
    rows = diagnose(args.task, args.checkpoint, files, args.times, args.closed_loop)
    print(table(rows, args.times))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
