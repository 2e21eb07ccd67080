"""The figures of the sorting experiment: prediction error and closed-loop error against ReLUs."""

from __future__ import annotations

import numpy as np


def plot_prediction(data: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    cases = data["cases"]
    methods = sorted({e["method"] for n, e in cases.items() if n.startswith("prediction/")})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    cmap = plt.get_cmap("viridis")
    for ax, key, title in ((axes[0], "step1_mean", "one step"), (axes[1], "stepH_mean", "H steps")):
        for m_i, method in enumerate(methods):
            pts = sorted((e for n, e in cases.items() if n.startswith(f"prediction/{method}/")),
                         key=lambda e: e["relu_count"])
            if not pts:
                continue
            sizes = sorted(int(n) for n in pts[0]["by_objects"])
            for j, n in enumerate(sizes):
                x = [e["relu_count"] for e in pts]
                y = [e["by_objects"][str(n)][key] if str(n) in e["by_objects"] else e["by_objects"][n][key]
                     for e in pts]
                ax.plot(x, y, "o-" if method == "ours" else "s--", color=cmap(j / max(len(sizes) - 1, 1)),
                        label=f"{method}, N={n}", alpha=1.0 if method == "ours" else 0.6)
            if m_i == 0:
                still = [pts[0]["by_objects"][str(n)]["no_motion_" + key] for n in sizes]
                for j, s in enumerate(still):
                    ax.axhline(s, color=cmap(j / max(len(sizes) - 1, 1)), lw=0.8, ls=":")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("ReLUs of the shared GNN weights")
        ax.set_ylabel("mean per-object position error")
        h = next((e["by_objects"] for n, e in cases.items() if n.startswith("prediction/")), {})
        horizon = next(iter(h.values()), {}).get("horizon", "H")
        ax.set_title(f"{title if key == 'step1_mean' else f'{horizon} steps'} (trained on 2 objects; dotted: "
                     "no motion)", fontsize=9)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, ncol=2)
    save_figure(fig, path)


def plot_control(data: dict, cl: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    summ = data.get("control_summary", {})
    vars_ = [f"{a}x{b}" for a, b in cl["variations"] if f"{a}x{b}" in summ]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    x = np.arange(len(vars_))
    w = 0.8 / max(len(cl["planners"]), 1)
    colors = {"mip": "tab:blue", "mppi": "tab:orange", "cem": "tab:green"}
    for i, p in enumerate(cl["planners"]):
        d = [summ[v][p]["final_distance_mean"] for v in vars_]
        s = [summ[v][p]["success_rate"] for v in vars_]
        err = [summ[v][p].get("final_distance_sem") or 0.0 for v in vars_]
        axes[0].bar(x + i * w, d, w, yerr=err, capsize=2, label=p.upper(), color=colors.get(p))
        axes[1].bar(x + i * w, s, w, label=p.upper(), color=colors.get(p))
    init = [summ[v][cl["planners"][0]]["initial_distance_mean"] for v in vars_]
    axes[0].plot(x + w * (len(cl["planners"]) - 1) / 2, init, "k_", ms=20, label="initial")
    for ax, lab in ((axes[0], "final distance, sum over objects (mean, s.e.m.)"), (axes[1], "success rate")):
        ax.set_xticks(x + w * (len(cl["planners"]) - 1) / 2, [f"{v}\n(N={summ[v]['n_objects']})" for v in vars_])
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    m = data.get("control_model", {})
    fig.suptitle(f"sorting, one GNN ({m.get('relu_count')} ReLUs) trained on 2 objects; {cl['episodes']} episodes, "
                 f"horizon {cl['horizon']}, {cl['time_limit']:g} s/step", fontsize=9)
    save_figure(fig, path)
