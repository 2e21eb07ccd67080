"""The figure of the prediction-accuracy study: multi-step error against the model's ReLUs, ours vs
L1 pruning, per task."""

from __future__ import annotations

from nn2mip.experiments.common import (
    save_figure,
)


def plot(data: dict, task: str, path) -> None:
    """Median error vs step with a 25-75th percentile band per model (paper Fig. 4a); one panel
    per group of cases (``N4/...``: the sorting test episodes with 4 objects)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    groups: dict = {}
    for n, e in data["cases"].items():
        g, _, model = n.rpartition("/")
        groups.setdefault(g, {})[model] = e
    order = sorted(groups, key=lambda g: (len(g), g))
    cols = min(3, len(order))
    rows = -(-len(order) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 3.8 * rows), squeeze=False)
    for ax in axes.flat[len(order):]:
        ax.set_axis_off()
    for ax, g in zip(axes.flat, order):
        cases = groups[g]
        names = [n for n in cases if n != "no_motion"]
        colors = plt.cm.viridis(np.linspace(0, 0.9, max(len(names), 1)))
        for n, col in zip(names, colors):
            p = cases[n]["percentiles_pct"]
            steps = np.arange(1, len(p["50"]) + 1)
            label = (f"full model, {cases[n]['relu_count']} ReLUs" if n == "full"
                     else f"budget {cases[n]['budget']}: {cases[n]['relu_count']} ReLUs")
            ax.plot(steps, p["50"], color=col, label=label)
            ax.fill_between(steps, p["25"], p["75"], color=col, alpha=0.2, linewidth=0)
        if "no_motion" in cases:
            p = cases["no_motion"]["percentiles_pct"]
            ax.plot(np.arange(1, len(p["50"]) + 1), p["50"], "k--", lw=1, label="no motion")
        ax.set_xlabel("prediction step")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("RMSE, % of data range")
        where = f", {g[1:]} objects" if g.startswith("N") else ""
        ax.set_title(f"{task}{where}: prediction error ({data['settings']['scale']})", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=90 if len(order) == 1 else 70)  # several panels: keep the PNG small
