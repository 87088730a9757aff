"""DP3 policy speed: training steps per second and inference latency per action chunk, ``cpu`` and ``full``.

    .venv/bin/python benchmarks/policy_speed.py              # both presets, markdown table
    .venv/bin/python benchmarks/policy_speed.py --presets cpu --train-steps 10 --chunks 50
    .venv/bin/python benchmarks/policy_speed.py --device cuda        # on a GPU machine: DP3's batch 512 for full

Training: full optimiser steps of the real trainer's pieces (encoder + U-Net loss, AdamW, cosine
schedule, EMA) on random clouds of 1024 points, state 9, action 8, at the preset's batch (``cpu``) or
at ``--full-batch`` (``full``: DP3's batch of 512 does not fit a CPU step in reasonable time; a GPU is
where it belongs). Inference: ``Policy.act`` at batch 1, 10 DDIM steps, after a warm-up. Each figure
is given as wall-clock time and as this process's CPU time: on a shared machine the two differ by
whatever else runs, and the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.ema import WeightAverage
from affordgen_ops.policy.inference import Policy
from affordgen_ops.policy.model import DP3Model, make_noise_scheduler, parameter_count
from affordgen_ops.policy.normalizer import LimitsNormalizer
from affordgen_ops.policy.train import make_lr_scheduler, make_optimizer, step_generator

STATE_DIM, ACTION_DIM, NUM_POINTS = 9, 8, 1024


def _normalizer(rng: np.random.Generator) -> LimitsNormalizer:
    return LimitsNormalizer.fit(rng.uniform(-1, 1, (64, ACTION_DIM)), rng.uniform(-1, 1, (64, STATE_DIM)),
                                rng.uniform(-0.5, 0.5, (64, 16, 3)))


def time_training(config: PolicyConfig, batch: int, steps: int) -> tuple[float, float]:
    """(wall, CPU) seconds per optimiser step, after one warm-up step."""
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    device = config.device
    model = DP3Model(config).to(device)
    optimizer = make_optimizer(model, config)
    lr_scheduler = make_lr_scheduler(optimizer, config, steps + 1)
    ema = WeightAverage(model, config.ema_power, config.ema_max_decay)
    scheduler = make_noise_scheduler(config)
    cloud = torch.from_numpy(rng.uniform(-1, 1, (batch, config.n_obs_steps, NUM_POINTS, 3)).astype(np.float32))
    state = torch.from_numpy(rng.uniform(-1, 1, (batch, config.n_obs_steps, STATE_DIM)).astype(np.float32))
    action = torch.from_numpy(rng.uniform(-1, 1, (batch, config.horizon, ACTION_DIM)).astype(np.float32))
    cloud, state, action = cloud.to(device), state.to(device), action.to(device)
    walls, cpus = [], []
    for step in range(steps + 1):
        wall, cpu = time.perf_counter(), time.process_time()
        loss = model.loss(scheduler, cloud, state, action, step_generator(0, step))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        lr_scheduler.step()
        ema.update(model)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if step:  # the first step warms up allocators and kernels
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
    return statistics.median(walls), statistics.median(cpus)


def time_inference(config: PolicyConfig, chunks: int) -> tuple[float, float]:
    """(wall, CPU) median milliseconds of one ``Policy.act`` (batch 1, 10 DDIM steps)."""
    rng = np.random.default_rng(1)
    policy = Policy(DP3Model(config), _normalizer(rng), config, device=config.device)
    cloud = rng.uniform(-0.5, 0.5, (NUM_POINTS, 3)).astype(np.float32)
    state = rng.uniform(-1, 1, STATE_DIM).astype(np.float32)
    policy.reset()
    for _ in range(2):
        policy.act(cloud, state)
    walls, cpus = [], []
    for _ in range(chunks):
        wall, cpu = time.perf_counter(), time.process_time()
        policy.act(cloud, state)
        if config.device.startswith("cuda"):
            torch.cuda.synchronize()
        walls.append(1e3 * (time.perf_counter() - wall))
        cpus.append(1e3 * (time.process_time() - cpu))
    return statistics.median(walls), statistics.median(cpus)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", nargs="+", default=["cpu", "full"], choices=["cpu", "full"])
    parser.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    parser.add_argument("--train-steps", type=int, default=3, help="timed training steps per preset")
    parser.add_argument("--full-batch", type=int, default=8, help="training batch of 'full' on a CPU")
    parser.add_argument("--chunks", type=int, default=30, help="timed action chunks for 'cpu' (full: a fifth)")
    args = parser.parse_args(argv)

    load = os.getloadavg()[0]
    rows = []
    for preset in args.presets:
        config = PolicyConfig.from_preset(preset, device=args.device).with_shapes(STATE_DIM, ACTION_DIM, NUM_POINTS,
                                                                                  None)
        batch = config.batch_size if preset == "cpu" or args.device != "cpu" else args.full_batch
        params = parameter_count(DP3Model(config))
        train_wall, train_cpu = time_training(config, batch, args.train_steps)
        chunks = args.chunks if preset == "cpu" else max(3, args.chunks // 5)
        infer_wall, infer_cpu = time_inference(config, chunks)
        rows.append((preset, list(config.down_dims), params, batch, 1 / train_wall, train_cpu, infer_wall, infer_cpu))
        print(f"{preset}: done", file=sys.stderr)

    device = args.device if args.device == "cpu" else torch.cuda.get_device_name(0)
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch "
          f"{torch.__version__}, {torch.get_num_threads()} threads, device {device}; load average at start "
          f"{load:.1f}\n")
    print("| preset | down_dims | parameters | train batch | train steps/s (wall) | train CPU s/step "
          "| act() ms/chunk (wall) | act() CPU ms/chunk | <= 50 ms (wall / CPU) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for preset, dims, params, batch, steps_per_s, cpu_step, wall_ms, cpu_ms in rows:
        verdict = " / ".join("yes" if ms <= 50 else "no" for ms in (wall_ms, cpu_ms)) if preset == "cpu" else "-"
        print(f"| {preset} | {dims} | {params / 1e6:.1f}M | {batch} | {steps_per_s:.3f} | {cpu_step:.2f} "
              f"| {wall_ms:.0f} | {cpu_ms:.0f} | {verdict} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
