"""The figures of a pushing run: closed-loop final errors (Fig. 5), open-loop costs (Fig. 4b).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot(result: dict, out: Path, name: str = "comparison.png") -> None:
    """Final error per model and planner (bars: means; dots: goals) and, with more than one
    model, final error against the number of ReLUs (Fig. 5) next to it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.fileio import atomic_path

    models = sorted(result["models"], key=int)
    planners = list(result["config"]["planners"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    ax = axes[0]
    width = 0.8 / len(planners)
    for j, p in enumerate(planners):
        pos = np.arange(len(models)) + (j - (len(planners) - 1) / 2) * width
        got = [(x, result["models"][m]["final_distances"][p]) for x, m in zip(pos, models)
               if p in result["models"][m]["final_distances"]]
        if not got:
            continue
        xs, vals = zip(*got)
        ax.bar(xs, [np.mean(v) for v in vals], width, label=p, alpha=0.7)
        ax.scatter(np.repeat(xs, [len(v) for v in vals]), np.concatenate(vals), s=5, color="k", zorder=3)
    ax.set_xticks(np.arange(len(models)), [f"{m} ReLUs" for m in models])
    ax.set_ylabel("final mean keypoint distance (px)")
    c = result["config"]
    region = "push region" if result.get("region") else "no action region"
    ax.set_title(f"Push-T closed loop, H={c['horizon']}, {c['time_limit']:g} s/step, {c['episodes']} goals x "
                 f"{c['steps']} pushes, {region}", fontsize=8)
    ax.legend(fontsize=7)
    ax = axes[1]
    for p in planners:
        xs = [int(m) for m in models if p in result["models"][m]["final_distances"]]
        if xs:
            ys = [np.mean(result["models"][str(x)]["final_distances"][p]) for x in xs]
            se = [np.std(result["models"][str(x)]["final_distances"][p]) /
                  np.sqrt(len(result["models"][str(x)]["final_distances"][p])) for x in xs]
            ax.errorbar(xs, ys, yerr=se, marker="o", capsize=3, label=p)
    ax.set_xlabel("ReLUs in the model")
    ax.set_ylabel("final distance (mean +- s.e.)")
    ax.set_title("final error vs ReLUs (Fig. 5, pushing)", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out / name, force=True, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def plot_openloop(res: dict, out: Path) -> None:
    """Mean cost under the model vs ReLUs per planner (Fig. 4b), and MIP gaps."""
    from nn2mip.experiments.plots import plot_vs_relus

    plot_vs_relus(res["rows"], "objective", out / "open_loop.png", "L1 cost under the model (mean)",
                  f"Push-T open loop, H={res['horizon']}, {res['time_limit']:g} s, {res['goals']} problems",
                  force=True)
