"""Does the ``cpu`` DP3 policy learn? Held-out action error on the synthetic reaching store, per training seed.

    .venv/bin/python benchmarks/policy_synthetic.py                     # 3 seeds, 200 steps each
    .venv/bin/python benchmarks/policy_synthetic.py --steps 1000 --points 1024 --batch-size 64

The store (``affordgen_ops.policy.synthetic``) asks for a step toward a box seen only in the point
cloud. Training episodes come from store seed 1, held-out ones from store seed 2 (other boxes, other
starts); the policy never sees the held-out store before it is scored. The error is the MSE of the
executed actions in normalised units (``offline_eval``), next to the error of always answering the
held-out store's own mean action (ratio 1.0 = no better than that constant), and next to a linear
least-squares map from the newest state alone to the executed actions, fitted on the training store:
the state tells where the gripper is but not where the box is, so a policy below that line reads the
box from the cloud.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.dataset import WindowDataset, load_store
from affordgen_ops.policy.inference import Policy, executed_slice
from affordgen_ops.policy.offline_eval import evaluate_offline
from affordgen_ops.policy.synthetic import write_synthetic_store
from affordgen_ops.policy.train import train_policy


def state_only_mse(policy: Policy, train: Path, held_out: Path, max_windows: int) -> float:
    """Held-out MSE (normalised units) of a linear map from the newest state to the executed actions."""
    config, norm = policy.config, policy.normalizer

    def arrays(path: Path, limit: int | None) -> tuple[np.ndarray, np.ndarray]:
        windows = WindowDataset(load_store(path), config.horizon, config.n_obs_steps, config.n_action_steps)
        count = len(windows) if limit is None else min(limit, len(windows))
        chosen = np.unique(np.linspace(0, len(windows) - 1, count).round().astype(int))
        batch = windows.batch(chosen)
        x = norm.normalize("state", batch.state[:, -1])
        y = norm.normalize("action", batch.action[:, executed_slice(config)]).reshape(len(chosen), -1)
        return np.hstack([x, np.ones((len(x), 1), np.float32)]), y

    x_train, y_train = arrays(train, None)
    x_test, y_test = arrays(held_out, max_windows)
    weights, *_ = np.linalg.lstsq(x_train, y_train, rcond=None)
    return float(((x_test @ weights - y_test) ** 2).mean())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--points", type=int, default=64, help="points per cloud in the synthetic stores")
    parser.add_argument("--episodes", type=int, default=40, help="training episodes (held out: a fifth)")
    args = parser.parse_args(argv)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        train = write_synthetic_store(Path(tmp) / "train.zarr", args.episodes, seed=1, num_points=args.points)
        held_out = write_synthetic_store(Path(tmp) / "held_out.zarr", max(1, args.episodes // 5), seed=2,
                                         num_points=args.points)
        for seed in args.seeds:
            config = PolicyConfig.from_preset("cpu", steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                                              seed=seed, device="cpu", checkpoint_every=10**9)
            cpu = time.process_time()
            result = train_policy(train, config, Path(tmp) / f"policy_{seed}")
            seconds = time.process_time() - cpu
            policy = Policy.load(Path(tmp) / f"policy_{seed}")
            report = evaluate_offline(policy, held_out, max_windows=256)
            rows.append((seed, result.final_loss, report, state_only_mse(policy, train, held_out, 256), seconds))
            print(f"seed {seed}: done", file=sys.stderr)

    print(f"cpu preset {list(config.down_dims)}, {args.steps} steps x batch {args.batch_size}, lr {args.lr}, "
          f"{args.points} points; {args.episodes} training episodes (store seed 1), held out: store seed 2\n")
    print("| seed | final loss | held-out MSE | mean-action MSE | ratio | state-only linear MSE | worst dim (MSE) "
          "| train CPU s |")
    print("|---|---|---|---|---|---|---|---|")
    for seed, loss, report, state_only, seconds in rows:
        worst = max(range(len(report.mse_per_dim)), key=report.mse_per_dim.__getitem__)
        print(f"| {seed} | {loss:.4f} | {report.mse:.4f} | {report.mean_action_mse:.4f} | "
              f"{report.ratio_to_mean_action:.3f} | {state_only:.4f} | {worst} ({report.mse_per_dim[worst]:.4f}) "
              f"| {seconds:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
