"""Per-dimension limits normaliser (DP3's LinearNormalizer in 'limits' mode): each field to [-1, 1].

Fitted once on the training set (actions, states, and the three point coordinates over every point),
saved beside the checkpoint as JSON, and applied unchanged at inference: a policy that saw other
limits would read its inputs wrongly. A dimension that never varies maps to 0 instead of dividing by 0.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from affordgen_ops.policy.errors import CheckpointError
from affordgen_ops.storage import write_json_atomic

#: Fields of a DP3 sample that the normaliser knows.
FIELDS = ("action", "state", "point_cloud")
#: A range below this is treated as constant (DP3's range_eps).
RANGE_EPS = 1e-4


@dataclass(frozen=True)
class FieldLimits:
    """``normalised = x * scale + offset`` per dimension, from the data's min and max."""

    minimum: np.ndarray
    maximum: np.ndarray

    @property
    def scale(self) -> np.ndarray:
        span = self.maximum - self.minimum
        return np.where(span < RANGE_EPS, 1.0, 2.0 / np.maximum(span, RANGE_EPS))

    @property
    def offset(self) -> np.ndarray:
        span = self.maximum - self.minimum
        centre = (self.maximum + self.minimum) / 2.0
        return np.where(span < RANGE_EPS, -centre, -1.0 - self.scale * self.minimum)

    @classmethod
    def fit(cls, values: np.ndarray) -> FieldLimits:
        flat = np.asarray(values, dtype=np.float64).reshape(-1, values.shape[-1])
        return cls(flat.min(axis=0), flat.max(axis=0))


class LimitsNormalizer:
    """Normalises and unnormalises the fields of a sample; works on numpy arrays and torch tensors."""

    def __init__(self, limits: dict[str, FieldLimits]) -> None:
        self.limits = limits
        self._torch: dict[tuple[str, str], tuple[torch.Tensor, torch.Tensor]] = {}

    @classmethod
    def fit(cls, action: np.ndarray, state: np.ndarray, point_cloud: np.ndarray) -> LimitsNormalizer:
        return cls({"action": FieldLimits.fit(action), "state": FieldLimits.fit(state),
                    "point_cloud": FieldLimits.fit(point_cloud)})

    def _params(self, name: str, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (name, f"{like.device}/{like.dtype}")
        if key not in self._torch:
            lim = self.limits[name]
            self._torch[key] = (torch.as_tensor(lim.scale, dtype=like.dtype, device=like.device),
                                torch.as_tensor(lim.offset, dtype=like.dtype, device=like.device))
        return self._torch[key]

    def normalize(self, name: str, x: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        if isinstance(x, torch.Tensor):
            scale, offset = self._params(name, x)
            return x * scale + offset
        lim = self.limits[name]
        return (x * lim.scale + lim.offset).astype(np.float32)

    def unnormalize(self, name: str, x: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        if isinstance(x, torch.Tensor):
            scale, offset = self._params(name, x)
            return (x - offset) / scale
        lim = self.limits[name]
        return ((x - lim.offset) / lim.scale).astype(np.float32)

    def dim(self, name: str) -> int:
        return int(self.limits[name].minimum.shape[0])

    # -- JSON ---------------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        return {name: {"min": lim.minimum.tolist(), "max": lim.maximum.tolist()} for name, lim in self.limits.items()}

    def save(self, path: Path) -> Path:
        return write_json_atomic(path, {"mode": "limits", "output_range": [-1.0, 1.0], "fields": self.to_dict()})

    @classmethod
    def load(cls, path: Path) -> LimitsNormalizer:
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(path, "normaliser missing (the checkpoint cannot be used without it)")
        try:
            data = json.loads(path.read_text())
            fields = data["fields"]
            limits = {name: FieldLimits(np.asarray(fields[name]["min"], dtype=np.float64),
                                        np.asarray(fields[name]["max"], dtype=np.float64)) for name in FIELDS}
        except (ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(path, f"not a policy normaliser ({type(exc).__name__}: {exc})") from None
        for name, lim in limits.items():
            if lim.minimum.shape != lim.maximum.shape or lim.minimum.ndim != 1 or not np.all(np.isfinite(
                    np.concatenate([lim.minimum, lim.maximum]))):
                raise CheckpointError(path, f"normaliser field {name!r} has malformed or non-finite limits")
        return cls(limits)
