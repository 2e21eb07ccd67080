"""Plots shared by the experiment drivers (PNG files written atomically)."""

from __future__ import annotations

import numpy as np


def plot_vs_relus(rows, value: str, path, ylabel: str, title: str, force: bool = False, log_y: bool = False):
    """Mean ``value`` against ReLU count, one line per planner (PNG, written atomically)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.fileio import atomic_path

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for p in sorted({r["planner"] for r in rows}):
        pts = {}
        for r in rows:
            if r["planner"] == p and r.get(value) is not None:
                pts.setdefault(r["relus"], []).append(r[value])
        xs = sorted(pts)
        ax.plot(xs, [np.mean(pts[x]) for x in xs], "o-", label=p)
    ax.set_xscale("symlog", linthresh=1)  # symlog: a 0-ReLU (linear) model still has a place
    ticks = sorted({r["relus"] for r in rows})
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(t) for t in ticks])
    ax.minorticks_off()
    if log_y:
        ax.set_yscale("log")
    ax.set_xlabel("ReLUs in the model")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path, force=force, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
