"""A picture of a training run's loss, for the asset's metadata and the docs.

Each step's loss swings with its random diffusion steps, so the curve shows the raw losses faintly
and their running mean over ``window`` steps on top, on a log scale.
"""

from __future__ import annotations

import io

import numpy as np


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at every step (fewer at the start)."""
    cumulative = np.cumsum(np.concatenate([[0.0], values]))
    ends = np.arange(1, len(values) + 1)
    starts = np.maximum(0, ends - window)
    return (cumulative[ends] - cumulative[starts]) / (ends - starts)


def loss_curve_png(losses: list[float], title: str = "", window: int = 50) -> bytes:
    """A small PNG of the loss per step and its running mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = np.asarray(losses, dtype=float)
    steps = np.arange(1, len(values) + 1)
    fig, ax = plt.subplots(figsize=(4.8, 3.0), dpi=80)
    if len(values):
        ax.plot(steps, values, color="tab:blue", alpha=0.25, linewidth=0.8, label="step")
        ax.plot(steps, running_mean(values, window), color="tab:blue", linewidth=1.6, label=f"mean of {window}")
        if np.all(values > 0):
            ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("denoising loss (MSE)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    return buffer.getvalue()
