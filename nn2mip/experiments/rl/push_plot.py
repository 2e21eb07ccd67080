"""The figure of the pushing comparison with RL: each policy's final distance over each planner's,
per model, with its 95% interval."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rl = result["rl"]
    rec = result["recorded"]
    labels, vals, dots = [], [], []
    for algo, r in rl.items():
        labels.append(f"{algo}\n{r['steps']} pushes")
        vals.append(r["summary"]["distance_mean"])
        dots.append(r["final_distances"])
    for relus, planners in rec.items():
        for pl, r in planners.items():
            labels.append(f"{pl}\n{relus} ReLUs")
            vals.append(r["summary"]["distance_mean"])
            dots.append(r["final_distances"])
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 0.55 * len(labels) + 4), 3.4),
                             gridspec_kw={"width_ratios": [max(len(labels), 1), 4]})
    ax = axes[0]
    x = np.arange(len(labels))
    ax.bar(x, vals, color=["tab:red" if i < len(rl) else "tab:blue" for i in x], alpha=0.7)
    for i, d in enumerate(dots):
        ax.plot(np.full(len(d), i) + np.linspace(-0.2, 0.2, len(d)), d, "k.", ms=3)
    ax.axhline(result["initial_distance_mean"], color="gray", ls="--", lw=0.8, label="start (mean)")
    ax.set_xticks(x, labels, fontsize=6)
    ax.set_ylabel("final keypoint distance", fontsize=8)
    ax.set_title(f"same {result['scale']['goals']} goals, deterministic policies", fontsize=9)
    ax.legend(fontsize=6)
    ax = axes[1]  # RL / planner ratios with their intervals, the 10-push RL episodes
    rows = [(f"{a}/{pl} {m}", p) for m, pls in result["paired"].items() for pl, by in pls.items()
            for a, p in by.items() if pl in ("mip", "mppi")]
    for i, (lab, p) in enumerate(rows):
        r = next(v for k, v in p.items() if k.startswith("ratio_") and k != "ratio_ci95")
        lo, hi = p["ratio_ci95"]
        ax.errorbar([r], [i], xerr=[[r - lo], [hi - r]], fmt="o", color="tab:red", ms=3, capsize=2)
    ax.axvline(1.0, color="gray", lw=0.8)
    ax.set_yticks(range(len(rows)), [lab for lab, _ in rows], fontsize=6)
    ax.set_xscale("log")
    ticks = [t for t in (0.5, 1, 2, 3, 5, 8, 12) if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks], fontsize=7)
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("RL / planner final distance (95% CI)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
