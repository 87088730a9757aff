"""Loading a policy by a picklable description, in whichever process runs the rollouts."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from affordgen_ops.errors import AffordGenError


@dataclass(frozen=True)
class PolicySource:
    """``kind`` "checkpoint": a trained policy's folder (``Policy.load``); "replay": a demonstration MCAP."""

    kind: str
    path: Path
    n_action_steps: int = 8  #: replay only


def load_policy(source: PolicySource):
    """The policy ``source`` names; a missing or unreadable one is one ``AffordGenError`` naming it."""
    path = Path(source.path)
    if source.kind == "replay":
        from affordgen_ops.evaluation.replay_policy import ReplayPolicy

        if not path.is_file():
            raise AffordGenError(f"{path.name}: no demonstration file here")
        return ReplayPolicy.from_demo(path, source.n_action_steps)
    if source.kind != "checkpoint":
        raise AffordGenError(f"unknown policy kind {source.kind!r} (expected checkpoint or replay)")
    if not path.is_dir():
        raise AffordGenError(f"{path}: no checkpoint folder here")
    try:
        from affordgen_ops.policy.inference import Policy
    except ImportError as exc:
        raise AffordGenError(f"{path.name}: cannot load a checkpoint, the policy package is incomplete ({exc})") \
            from None
    return Policy.load(path)
