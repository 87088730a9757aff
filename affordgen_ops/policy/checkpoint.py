"""Policy folders and resumable training checkpoints: safetensors and JSON only, never pickles.

A policy folder holds
- ``policy.safetensors``: the EMA weights (``ema.*``, what inference uses) and the raw ones (``model.*``);
  its header names the config's architecture hash, so weights cannot be paired with another config;
- ``config.json`` (``PolicyConfig``), ``normalizer.json`` (the training set's limits) and
  ``training.json`` (steps, seconds, losses, the dataset's fingerprint).

A training checkpoint is a folder ``step_XXXXXXXX`` under the run's checkpoint folder holding
``state.safetensors`` (raw and EMA weights, the optimiser's moments) and ``state.json`` (step,
losses, optimiser and scheduler counters, the config's training identity and the dataset's
fingerprint). It is written under a hidden temporary name and renamed whole, so a run killed while
writing leaves only a hidden folder that the next run removes.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.errors import CheckpointError
from affordgen_ops.policy.normalizer import LimitsNormalizer
from affordgen_ops.storage import atomic_path, write_json_atomic

WEIGHTS_FILE = "policy.safetensors"
CONFIG_FILE = "config.json"
NORMALIZER_FILE = "normalizer.json"
TRAINING_FILE = "training.json"
FORMAT = "affordgen-dp3/1"

STATE_FILE = "state.safetensors"
STATE_JSON = "state.json"
STEP_PREFIX = "step_"


def architecture_hash(config: PolicyConfig) -> str:
    return hashlib.sha256(json.dumps(config.architecture(), sort_keys=True).encode()).hexdigest()[:16]


def _prefixed(prefix: str, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v.detach().cpu().contiguous() for k, v in state.items()}


def _unprefixed(prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    cut = len(prefix) + 1
    return {k[cut:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}


# --------------------------------------------------------------------------------------------
# Policy folders
# --------------------------------------------------------------------------------------------


def save_policy(folder: Path, config: PolicyConfig, normalizer: LimitsNormalizer, raw: dict[str, torch.Tensor],
                ema: dict[str, torch.Tensor], training: dict[str, Any]) -> Path:
    """Write a policy folder's four files, each atomically (training.json last: it marks completion)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / WEIGHTS_FILE) as tmp:
        save_file({**_prefixed("ema", ema), **_prefixed("model", raw)}, str(tmp),
                  metadata={"format": FORMAT, "architecture": architecture_hash(config)})
    write_json_atomic(folder / CONFIG_FILE, config.to_dict())
    normalizer.save(folder / NORMALIZER_FILE)
    write_json_atomic(folder / TRAINING_FILE, training)
    return folder


@dataclass(frozen=True)
class PolicyFiles:
    """A policy folder's contents, checked against each other."""

    config: PolicyConfig
    normalizer: LimitsNormalizer
    ema: dict[str, torch.Tensor]
    raw: dict[str, torch.Tensor]
    training: dict[str, Any]


def read_config(path: Path) -> PolicyConfig:
    if not path.is_file():
        raise CheckpointError(path, "config missing (not a policy folder?)")
    try:
        return PolicyConfig.from_dict(json.loads(path.read_text()))
    except (ValueError, TypeError) as exc:
        raise CheckpointError(path, f"not a policy config ({exc})") from None


def load_policy_files(folder: Path) -> PolicyFiles:
    """Read a policy folder; a missing file or weights of another config are one ``CheckpointError``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckpointError(folder, "no such policy folder")
    config = read_config(folder / CONFIG_FILE)
    normalizer = LimitsNormalizer.load(folder / NORMALIZER_FILE)
    if normalizer.dim("state") != config.state_dim or normalizer.dim("action") != config.action_dim:
        raise CheckpointError(folder / NORMALIZER_FILE, f"normaliser is for state/action dims "
                              f"{normalizer.dim('state')}/{normalizer.dim('action')}, config.json says "
                              f"{config.state_dim}/{config.action_dim}")
    weights = folder / WEIGHTS_FILE
    if not weights.is_file():
        raise CheckpointError(weights, "weights missing")
    try:
        from safetensors import safe_open

        with safe_open(str(weights), framework="pt") as handle:
            metadata = handle.metadata() or {}
        tensors = load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(weights, f"unreadable weights ({exc})") from None
    if metadata.get("format") != FORMAT:
        raise CheckpointError(weights, f"not an AffordGen DP3 checkpoint (format {metadata.get('format')!r})")
    if metadata.get("architecture") != architecture_hash(config):
        raise CheckpointError(weights, "weights were trained with another config than config.json "
                              f"(architecture {metadata.get('architecture')} != {architecture_hash(config)})")
    training_path = folder / TRAINING_FILE
    training = json.loads(training_path.read_text()) if training_path.is_file() else {}
    return PolicyFiles(config, normalizer, _unprefixed("ema", tensors), _unprefixed("model", tensors), training)


def load_weights_into(module: torch.nn.Module, weights: dict[str, torch.Tensor], source: Path) -> None:
    """``load_state_dict`` whose shape or name mismatch is one line naming the checkpoint."""
    try:
        module.load_state_dict(weights, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise CheckpointError(source, f"weights do not fit the model its config describes ({first})") from None


# --------------------------------------------------------------------------------------------
# Training checkpoints
# --------------------------------------------------------------------------------------------


@dataclass
class TrainingState:
    """What a resumed run needs: the step reached and every tensor and counter that changes with it."""

    step: int
    raw: dict[str, torch.Tensor]
    ema: dict[str, torch.Tensor]
    optimizer: dict[str, Any]
    lr_scheduler: dict[str, Any]
    ema_step: int
    losses: list[float]
    identity: str
    dataset: str
    seconds: float


def _flatten_optimizer(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors, scalars = {}, {}
    for pid, slots in state["state"].items():
        for name, value in slots.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optim.{pid}.{name}"] = value.detach().cpu().contiguous()
            else:
                scalars[f"{pid}.{name}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for key, value in _unprefixed("optim", tensors).items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = value
    for key, value in meta["scalars"].items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def save_training_state(checkpoint_dir: Path, state: TrainingState, keep: int = 1) -> Path:
    """Write ``step_XXXXXXXX`` atomically (hidden temporary folder, one rename), then drop older ones."""
    checkpoint_dir = Path(checkpoint_dir)
    checkpoint_dir.mkdir(parents=True, exist_ok=True)
    name = f"{STEP_PREFIX}{state.step:08d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".tmp", dir=checkpoint_dir))
    try:
        optim_tensors, optim_meta = _flatten_optimizer(state.optimizer)
        save_file({**_prefixed("model", state.raw), **_prefixed("ema", state.ema), **optim_tensors},
                  str(tmp / STATE_FILE), metadata={"format": FORMAT})
        meta = {"step": state.step, "ema_step": state.ema_step, "losses": state.losses, "identity": state.identity,
                "dataset": state.dataset, "seconds": state.seconds, "optimizer": optim_meta,
                "lr_scheduler": state.lr_scheduler}
        (tmp / STATE_JSON).write_text(json.dumps(meta))
        for file in (tmp / STATE_FILE, tmp / STATE_JSON):
            with open(file, "rb") as handle:
                os.fsync(handle.fileno())
        final = checkpoint_dir / name
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for old in completed_checkpoints(checkpoint_dir)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def completed_checkpoints(checkpoint_dir: Path) -> list[Path]:
    """Finished checkpoints, oldest first (hidden temporary folders are never among them)."""
    checkpoint_dir = Path(checkpoint_dir)
    if not checkpoint_dir.is_dir():
        return []
    return sorted(p for p in checkpoint_dir.iterdir() if p.is_dir() and p.name.startswith(STEP_PREFIX))


def remove_unfinished(checkpoint_dir: Path) -> None:
    """Remove what a killed run left half-written (hidden ``.step_*.tmp`` folders)."""
    if Path(checkpoint_dir).is_dir():
        for leftover in Path(checkpoint_dir).glob(f".{STEP_PREFIX}*.tmp"):
            shutil.rmtree(leftover, ignore_errors=True)


def load_training_state(folder: Path) -> TrainingState:
    try:
        meta = json.loads((folder / STATE_JSON).read_text())
        tensors = load_file(str(folder / STATE_FILE))
    except (OSError, ValueError, SafetensorError) as exc:
        raise CheckpointError(folder, f"unreadable training checkpoint ({exc})") from None
    return TrainingState(
        step=int(meta["step"]), raw=_unprefixed("model", tensors), ema=_unprefixed("ema", tensors),
        optimizer=_unflatten_optimizer(tensors, meta["optimizer"]), lr_scheduler=meta["lr_scheduler"],
        ema_step=int(meta["ema_step"]), losses=[float(x) for x in meta["losses"]], identity=meta["identity"],
        dataset=meta["dataset"], seconds=float(meta.get("seconds", 0.0)),
    )
