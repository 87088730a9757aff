"""The ``cpu`` policy learns a task whose answer is known, and the command line trains and evaluates it.

The synthetic store (``affordgen_ops.policy.synthetic``): reach toward a box seen only in the point
cloud. Held-out episodes come from another seed (other boxes, other starts).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from affordgen_cli import main
from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.inference import Policy
from affordgen_ops.policy.offline_eval import evaluate_offline
from affordgen_ops.policy.synthetic import write_synthetic_store
from affordgen_ops.policy.train import train_policy

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    folder = tmp_path_factory.mktemp("learning")
    train = write_synthetic_store(folder / "train.zarr", n_episodes=40, seed=1, steps=24, num_points=64)
    held_out = write_synthetic_store(folder / "held_out.zarr", n_episodes=8, seed=2, steps=24, num_points=64)
    return train, held_out


@pytest.mark.slow
def test_cpu_policy_predicts_held_out_actions_far_better_than_the_mean_action(stores, tmp_path):
    train, held_out = stores
    config = PolicyConfig.from_preset("cpu", steps=200, batch_size=16, lr=3e-4, device="cpu", checkpoint_every=10**6)
    assert config.down_dims == (64, 128, 256)
    result = train_policy(train, config, tmp_path / "policy")
    report = evaluate_offline(Policy.load(tmp_path / "policy"), held_out, max_windows=128)
    # measured on this machine: ratio about 0.2 after 200 steps (a constant mean-action guess is 1.0)
    assert report.ratio_to_mean_action < 0.4, report
    assert result.final_loss < 0.3 * sum(result.losses[:20]) / 20


def test_cli_train_and_evaluate_offline(stores, tmp_path, capsys):
    train, held_out = stores
    out = tmp_path / "cli_policy"
    code = main(["policy", "train", "--dataset", str(train), "--config", "cpu", "--steps", "6", "--batch-size", "8",
                 "--seed", "0", "--device", "cpu", "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 6 and summary["final_loss"] > 0 and summary["seconds"] > 0
    assert (out / "policy.safetensors").is_file()
    code = main(["policy", "evaluate-offline", "--checkpoint", str(out), "--dataset", str(held_out),
                 "--max-windows", "16", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["mse_per_dim"]) == 8 and report["mse"] > 0 and report["windows"] == 16


def test_cli_bad_store_is_one_line_and_overwrites_nothing(stores, tmp_path, capsys):
    bad = tmp_path / "bad.zarr"
    bad.mkdir()
    out = tmp_path / "existing"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code = main(["policy", "train", "--dataset", str(bad), "--steps", "2", "--out", str(out), "--json"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and str(bad) in err and "not a zarr store" in err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    code = main(["policy", "evaluate-offline", "--checkpoint", str(out), "--dataset", str(stores[1])])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "config.json: config missing" in err


def test_killed_cli_run_resumes_from_its_checkpoint(stores, tmp_path):
    """A real kill (SIGKILL) of ``affordgen policy train``; running it again resumes, it does not start over."""
    train, _ = stores
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "affordgen_cli", "policy", "train", "--dataset", str(train), "--steps", "40",
            "--batch-size", "4", "--checkpoint-every", "3", "--device", "cpu", "--out", str(out), "--json"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    checkpoints = out / "checkpoints"
    while time.monotonic() < deadline and not list(checkpoints.glob("step_*")) and process.poll() is None:
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL  # killed, not finished
    reached = max(int(p.name.split("_")[1]) for p in checkpoints.glob("step_*"))
    assert 3 <= reached < 40 and not (out / "policy.safetensors").exists()
    finished = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=True)
    summary = json.loads(finished.stdout)
    assert summary["resumed_from"] == reached and summary["steps"] == 40
    assert not checkpoints.exists() and (out / "policy.safetensors").is_file()
