"""A CPGen-style run at a glance: the stretched copies' boxes against the category's boxes they span."""

from __future__ import annotations

import io
from typing import Any


def stretch_png(record: dict[str, Any], reference_boxes: dict[str, tuple[float, float, float]]) -> bytes:
    """Length against width (and height against length) of every copy, coloured by outcome, over the
    reference boxes: whether the copies cover the category, and where the failures lie."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(7.0, 3.4), dpi=80)
    rows = record["meshes"]
    colour = {True: "tab:green", False: "tab:red"}
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2)), strict=True):
        for row in rows:
            if "extents_m" not in row:
                continue
            ok = bool(row.get("successes"))
            ax.scatter(row["extents_m"][i], row["extents_m"][j], s=14, c=colour[ok], alpha=0.8)
        refs = list(reference_boxes.values())
        ax.scatter([r[i] for r in refs], [r[j] for r in refs], marker="x", c="k", s=24, label="category boxes")
        ax.set_xlabel("xyz"[i] + " extent (m)")
        ax.set_ylabel("xyz"[j] + " extent (m)")
    axes[0].legend(fontsize=7, loc="best")
    plan = record["plan"]
    fig.suptitle(f"{plan['task']} cpgen: {record['successes']}/{record['attempts']} succeeded "
                 "(green: success, red: failure)", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()
