"""Errors a user can act on: each renders as one line naming the file and the problem."""

from __future__ import annotations

from pathlib import Path


class AffordGenError(Exception):
    """Base of every error the CLI and the assets show as one line, without a traceback."""


class MeshInputError(AffordGenError):
    """A mesh file (or its sidecar) cannot be used; the message names the file and why."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path.name}: {problem}")

    def __reduce__(self):
        """Rebuilt from its own arguments, so that it crosses process boundaries (a worker pool, Dask)."""
        return type(self), (self.path, self.problem)
