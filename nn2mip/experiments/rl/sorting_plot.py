"""The figure of the sorting comparison with RL: each policy's final distance over the planner's,
per variation, with its paired 95% bootstrap interval."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: the planners the RL policies are compared with (their episodes are recorded, not re-run)
PLANNERS = ("mip", "mppi")


def plot(result: dict, path: Path) -> None:
    """Final distance (with the start) and success rate per variation and planner or policy, and
    the paired RL / planner ratios with their intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vs = list(result["variations"])
    names = list(PLANNERS) + result["algos"]
    colors = {"mip": "tab:blue", "mppi": "tab:orange", "ppo": "tab:red", "sac": "tab:purple"}
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), constrained_layout=True)
    x = np.arange(len(vs))
    w = 0.8 / len(names)
    for i, nm in enumerate(names):
        rows = [(result["variations"][v]["recorded"] if nm in PLANNERS else result["variations"][v]["rl"])
                .get(nm, {}).get("summary") for v in vs]
        d = [r["distance_mean"] if r else np.nan for r in rows]
        e = [(r.get("distance_sem") or 0.0) if r else 0.0 for r in rows]
        axes[0].bar(x + i * w, d, w, yerr=e, capsize=2, label=nm.upper(), color=colors.get(nm))
        axes[1].bar(x + i * w, [r["success_rate"] if r else np.nan for r in rows], w, label=nm.upper(),
                    color=colors.get(nm))
    init = [result["variations"][v]["recorded"]["mip"]["summary"]["initial_distance_mean"] for v in vs]
    axes[0].plot(x + w * (len(names) - 1) / 2, init, "k_", ms=20, label="start")
    for ax, lab in ((axes[0], "final distance, sum over objects (mean, s.e.m.)"), (axes[1], "success rate")):
        ax.set_xticks(x + w * (len(names) - 1) / 2, [f"{v}\nN={result['variations'][v]['n_objects']}" for v in vs],
                      fontsize=7)
        ax.set_ylabel(lab, fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    ax = axes[2]
    rows = [(f"{a}/{p} {v}", q) for v in vs for a, by in result["variations"][v]["paired"].items()
            for p, q in by.items()]
    for i, (lab, q) in enumerate(rows):
        r = next(val for k, val in q.items() if k.startswith("ratio_") and k != "ratio_ci95")
        lo, hi = q["ratio_ci95"]
        ax.errorbar([r], [i], xerr=[[r - lo], [hi - r]], fmt="o", color="tab:red", ms=3, capsize=2)
    ax.axvline(1.0, color="gray", lw=0.8)
    ax.set_yticks(range(len(rows)), [lab for lab, _ in rows], fontsize=7)
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.set_xlabel("RL / planner final distance (paired, 95% bootstrap)", fontsize=8)
    b = "/".join(sorted({f"{n / 1000:g}k" for by in result["budget"]["rl_per_policy"].values() for n in by.values()}))
    eps = sorted(set(result["scale"]["episodes"].values()))
    fig.suptitle(f"sorting, same starts as sorting_control ({'/'.join(map(str, eps))} episodes per variation); "
                 f"PPO/SAC {b} interactions per variation, deterministic", fontsize=9)
    fig.savefig(path, dpi=120)
    plt.close(fig)
