"""One frame in three views (front camera's side, top, side), coloured by segment: the asset's picture."""

from __future__ import annotations

import io

import numpy as np

from affordgen_ops.sim.camera import SEGMENT_COLORS, SEGMENT_NAMES


def frame_png(xyz: np.ndarray, segment: np.ndarray, title: str = "") -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xyz = np.asarray(xyz)
    colours = SEGMENT_COLORS[np.asarray(segment, np.int64)] / 255.0
    colours = np.where(colours.sum(axis=1, keepdims=True) > 2.5, [0.35, 0.35, 0.35], colours)  # white robot: grey
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.6), dpi=80)
    for ax, (a, b, name) in zip(axes, ((1, 2, "front (y, z)"), (0, 1, "top (x, y)"), (0, 2, "side (x, z)")),
                                strict=True):
        ax.scatter(xyz[:, a], xyz[:, b], c=colours, s=3, linewidths=0)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        if a == 1:  # as the front camera sees it: +y on the left
            ax.invert_xaxis()
        ax.tick_params(labelsize=7)
    if name := ", ".join(f"{SEGMENT_NAMES[int(s)]} {int((segment == s).sum())}" for s in np.unique(segment)):
        fig.suptitle(f"{title}  ({name})", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()
