"""``affordgen policy``: train a DP3 policy on a DP3 store, and measure it offline on a held-out store.

Examples::

    affordgen policy train --dataset storage/dataset/mug_hang/affordgen_4x5/dataset.zarr \\
        --config cpu --steps 2000 --seed 0 --out runs/mug_hang_cpu --json
    affordgen policy evaluate-offline --checkpoint runs/mug_hang_cpu --dataset heldout.zarr --json

A killed ``train`` resumes from its last checkpoint when run again with the same arguments. The
closed-loop ``policy rollout`` lives with the evaluation's command line (``affordgen_cli.rollout_cmd``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from affordgen_cli.rollout_cmd import register_rollout
from affordgen_ops.policy.config import PRESETS


def register(subparsers: argparse._SubParsersAction) -> None:
    policy = subparsers.add_parser("policy", help="DP3 policy: train, evaluate offline")
    actions = policy.add_subparsers(dest="policy_command", required=True)
    _register_train(actions)
    _register_evaluate_offline(actions)
    register_rollout(actions)


def _register_train(actions: argparse._SubParsersAction) -> None:
    train = actions.add_parser("train", help="train (or resume) a DP3 policy on a DP3 zarr store")
    train.add_argument("--dataset", required=True, type=Path, help="DP3 zarr store (affordgen dataset export)")
    train.add_argument("--config", default="cpu", choices=sorted(PRESETS), help="model size preset")
    train.add_argument("--steps", type=int, help="optimiser steps (default: the preset's)")
    train.add_argument("--epochs", type=int, help="train for this many passes over the windows instead of --steps")
    train.add_argument("--batch-size", type=int, help="windows per step (default: the preset's)")
    train.add_argument("--lr", type=float, help="peak learning rate (default 1e-4, DP3's)")
    train.add_argument("--seed", type=int, default=0, help="same store, config and seed: same weights on the CPU")
    train.add_argument("--device", help="cuda or cpu (default: cuda when available)")
    train.add_argument("--checkpoint-every", type=int, help="steps between resumable checkpoints (default 500)")
    train.add_argument("--out", required=True, type=Path, help="policy folder to write")
    train.add_argument("--json", action="store_true", help="print the result as JSON")
    train.set_defaults(func=run_train)


def _register_evaluate_offline(actions: argparse._SubParsersAction) -> None:
    evaluate = actions.add_parser("evaluate-offline", help="action error of a policy on a held-out DP3 store")
    evaluate.add_argument("--checkpoint", required=True, type=Path, help="policy folder (policy train --out)")
    evaluate.add_argument("--dataset", required=True, type=Path, help="held-out DP3 zarr store")
    evaluate.add_argument("--max-windows", type=int, default=512, help="windows to evaluate, evenly spread")
    evaluate.add_argument("--weights", choices=("ema", "raw"), default="ema", help="EMA (default) or raw weights")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the sampler's noise")
    evaluate.add_argument("--json", action="store_true", help="print the report as JSON")
    evaluate.set_defaults(func=run_evaluate_offline)


def run_train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from affordgen_ops.policy.config import PolicyConfig
    from affordgen_ops.policy.dataset import load_store
    from affordgen_ops.policy.train import StepReport, train_policy

    store = load_store(args.dataset)  # checked before anything is written
    config = PolicyConfig.from_preset(args.config, steps=args.steps, epochs=args.epochs, batch_size=args.batch_size,
                                      lr=args.lr, seed=args.seed, device=args.device,
                                      checkpoint_every=args.checkpoint_every)
    bar = tqdm(desc=f"policy {args.config}", unit="step", file=sys.stderr, dynamic_ncols=True)

    def progress(report: StepReport) -> None:
        if bar.total is None:
            bar.reset(total=report.total_steps)
            bar.update(report.step - 1)
        bar.update(1)
        bar.set_postfix(loss=f"{report.loss:.4f}", lr=f"{report.lr:.2e}", refresh=False)

    try:
        result = train_policy(store, config, args.out, progress=progress)
    finally:
        bar.close()
    summary = {"final_loss": result.final_loss, "steps": result.steps, "seconds": round(result.seconds, 3),
               "resumed_from": result.resumed_from, "parameters": result.parameters, "out": str(result.folder),
               "config": args.config, "device": result.config.device}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{result.folder}: {result.steps} steps in {result.seconds:.1f} s, final loss {result.final_loss:.5f}")
    return 0


def run_evaluate_offline(args: argparse.Namespace) -> int:
    from affordgen_ops.policy.inference import Policy
    from affordgen_ops.policy.offline_eval import evaluate_offline

    policy = Policy.load(args.checkpoint, weights=args.weights)
    report = evaluate_offline(policy, args.dataset, max_windows=args.max_windows, seed=args.seed)
    if args.json:
        print(json.dumps({"checkpoint": str(args.checkpoint), **report.to_dict()}, indent=2))
    else:
        dims = " ".join(f"{v:.4f}" for v in report.mse_per_dim)
        print(f"{args.dataset}: MSE {report.mse:.5f} over {report.windows} windows "
              f"(mean action {report.mean_action_mse:.5f}, ratio {report.ratio_to_mean_action:.3f}); per dim {dims}")
    return 0
