"""The figure of the gym closed loop: each case's return against the model's ReLUs."""

from __future__ import annotations

from nn2mip.experiments.common import save_figure


def plot(data: dict, task: str, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = data["cases"]
    fig, ax = plt.subplots(figsize=(5.6, 3.6))
    colors = {"mip": "tab:red", "mppi": "tab:blue", "mb_ppo": "tab:purple", "ppo": "tab:green", "sac": "tab:orange",
              "random": "tab:gray", "mppi_true": "black"}
    style = {"mip": ("o", 10), "mppi": ("s", 6), "mb_ppo": ("^", 4)}  # sizes: equal values stay visible
    for planner in ("mip", "mppi", "mb_ppo"):
        pts = sorted((c["relus"], c["return_mean"], c["return_std"]) for c in cases.values()
                     if c.get("planner") == planner)
        if pts:
            xs, ys, es = zip(*pts)
            marker, size = style[planner]
            ax.errorbar(xs, ys, yerr=es, marker=marker, ms=size, ls="-", capsize=3, color=colors[planner],
                        label=planner)
    for algo in ("ppo", "sac"):
        if algo in cases:
            ax.axhline(cases[algo]["return_mean"], ls="--", color=colors[algo],
                       label=f"{algo} ({cases[algo].get('interactions')} steps)")
    for ref, label in (("random", "random torques"), ("mppi_true", "MPPI, true simulator")):
        if ref in cases:
            ax.axhline(cases[ref]["return_mean"], ls=":", color=colors[ref], label=label)
    ax.set_xscale("symlog", linthresh=1)
    ticks = sorted({c["relus"] for c in cases.values() if "relus" in c})
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(t) for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("ReLUs in the dynamics model")
    ax.set_ylabel("episode return" + {"cartpole": " (steps balanced)", "reacher": " (-sum distance)"}.get(
        task, " (-final distance)"))
    s = data["settings"]
    ax.set_title(f"{task}: {s['transitions']} interactions; {s['episodes']} episodes x {s['steps']} steps, "
                 f"H={s['horizon']}, {s['time_limit']:g} s/step", fontsize=8)
    ax.legend(fontsize=7)
    save_figure(fig, path)
