"""A per-mesh success chart (PNG): each mesh's success rate with its 95 % Wilson interval."""

from __future__ import annotations

import io

import numpy as np


def success_chart_png(meshes: dict[str, dict], title: str = "") -> bytes:
    """Bars of ``success_rate`` per mesh (``EvaluationSummary.to_json()["meshes"]``), interval whiskers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, m in meshes.items() if m.get("rollouts")]
    rates = np.array([meshes[n]["success_rate"] for n in names], dtype=float)
    low = np.array([meshes[n]["interval_95"][0] for n in names], dtype=float)
    high = np.array([meshes[n]["interval_95"][1] for n in names], dtype=float)
    fig, ax = plt.subplots(figsize=(max(3.0, 0.5 * len(names) + 1.5), 3.0), dpi=80)
    x = np.arange(len(names))
    ax.bar(x, rates, color="tab:blue", alpha=0.8)
    if len(names):
        ax.errorbar(x, rates, yerr=[rates - low, high - rates], fmt="none", ecolor="black", capsize=3, linewidth=1)
    ax.set_xticks(x, names, rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0, 1)
    ax.set_ylabel("success rate")
    ax.set_title(title, fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    return buffer.getvalue()
