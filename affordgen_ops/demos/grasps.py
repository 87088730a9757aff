"""The grasp time, detected from the gripper's width, never copied from a plan (paper, "Source Demonstration
Pre-processing"): a recorded and an imported demonstration are annotated the same way.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.errors import AffordGenError

#: Gripper width (m) below the open width at which the fingers count as closing; hysteresis for opening.
CLOSE_DROP_M = 0.004
#: A step whose width is within this of the open width is still open (the closing's onset is the last one).
ONSET_TOLERANCE_M = 2e-4
#: A closure that ends narrower than this holds nothing: not a grasp.
EMPTY_WIDTH_M = 0.002


def detect_grasps(
    width: np.ndarray, close_drop: float = CLOSE_DROP_M, empty: float = EMPTY_WIDTH_M
) -> list[tuple[int, int]]:
    """(grasp step, release step) of every closure of the gripper that ends holding something.

    The grasp step is the closing's onset: the last step at which the fingers were still at their open
    width before they closed by more than ``close_drop``. The release step is when they opened again by
    ``close_drop`` from their closed width (``len(width)`` if never). A closure that ends narrower
    than ``empty`` closed on nothing and is skipped.
    """
    w = np.asarray(width, dtype=float).reshape(-1)
    out: list[tuple[int, int]] = []
    t, n = 0, len(w)
    while t < n:
        ref = w[t]
        onset = t
        while t < n and w[t] > ref - close_drop:  # open phase: track the widest recent value
            if w[t] >= ref - ONSET_TOLERANCE_M:
                onset = t
            ref = max(ref, w[t])
            t += 1
        if t >= n:
            break
        closed = w[t]
        while t < n and w[t] < closed + close_drop:
            closed = min(closed, w[t])
            t += 1
        if closed > empty:
            out.append((onset, t))
    return out


def detect_grasp_step(width: np.ndarray) -> int:
    """The first grasp's step; raises ``AffordGenError`` if the gripper never closes on anything."""
    grasps = detect_grasps(width)
    if not grasps:
        raise AffordGenError("the gripper never closes on an object: no grasp time")
    return grasps[0][0]
