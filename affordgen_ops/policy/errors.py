"""The policy stage's errors: each is one line naming the file (store, checkpoint) and the problem."""

from __future__ import annotations

from pathlib import Path

from affordgen_ops.errors import AffordGenError


class PolicyConfigError(AffordGenError):
    """A policy configuration that cannot be built (unknown preset, horizons that do not fit)."""


class PolicyInputError(AffordGenError):
    """A file the policy stage reads cannot be used; the message names the file and why."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class DatasetError(PolicyInputError):
    """A DP3 zarr store without the DP3 keys, with mismatched lengths, NaN values or too few steps."""


class CheckpointError(PolicyInputError):
    """A checkpoint folder that is incomplete, corrupt, or made for another config, task or dataset."""
