"""The report of the pruning ablation: the per-budget table and the figure (ours vs L1 pruning)."""

from __future__ import annotations

import numpy as np

from nn2mip.experiments.common import save_figure

GNN_TASKS = ("sorting",)  # tasks whose models are GNNs (per-object errors)


def plot(data: dict, tasks, path) -> None:
    """Prediction error vs remaining ReLUs, ours vs L1 pruning, one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loops = {t: sorted((e for n, e in data["cases"].items() if n.startswith(f"{t}/closed_loop/")),
                       key=lambda e: e["budget"]) for t in tasks}
    n_rows = 2 if any(loops.values()) else 1
    fig, axes = plt.subplots(n_rows, len(tasks), figsize=(4.8 * len(tasks), 3.6 * n_rows), squeeze=False,
                             constrained_layout=True)
    styles = {"ours": ("tab:blue", "ours (ReLU/ID/zero)"), "l1_prune": ("tab:red", "L1 channel pruning")}
    for ax, task in zip(axes[0], tasks):
        cases = data["cases"]
        for method, (col, label) in styles.items():
            pts = sorted((e for n, e in cases.items() if n.startswith(f"{task}/{method}/relu")),
                         key=lambda e: e["relu_count"])
            if not pts:
                continue
            x = [e["relu_count"] for e in pts]
            h = pts[0]["horizon"]
            ax.plot(x, [e["horizon_step_pct"] for e in pts], "o-", color=col, label=f"{label}, step {h}")
            ax.plot(x, [e["one_step_pct"] for e in pts], "s--", color=col, alpha=0.6, label=f"{label}, step 1")
        full = cases.get(f"{task}/ours/full")
        if full:
            ax.axhline(full["horizon_step_pct"], color="gray", lw=1, ls=":",
                       label=f"full model ({full['relu_count']} ReLUs), step {full['horizon']}")
        ax.set_xlabel("remaining ReLUs")
        ax.set_ylabel("mean per-object error, % of range" if task in GNN_TASKS else "median RMSE, % of data range")
        ax.set_title(f"{task} ({data['settings']['scale']})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if n_rows == 2:
        for ax, task in zip(axes[1], tasks):
            ax.set_title(f"{task}: MIP-MPC with each model")
            if not loops[task]:
                ax.text(0.5, 0.5, "closed loop not run", ha="center", va="center", transform=ax.transAxes)
                ax.set_axis_off()
                continue
            b = [e["budget"] for e in loops[task]]
            for method, (col, label) in styles.items():
                y = [e["summary"][method].get("distance_mean") for e in loops[task]]
                # standard errors over goals where the per-goal distances are recorded (push_experiment protocol)
                se = [np.std(e["final_distances"][method]) / np.sqrt(len(e["final_distances"][method]))
                      if e.get("final_distances") else 0.0 for e in loops[task]]
                goals = loops[task][0].get("goals")
                ax.errorbar(b, y, yerr=se, fmt="o-", color=col, capsize=3,
                            label=label + (f" (mean +- s.e., {goals} goals)" if goals else ""))
            start = loops[task][0]["summary"]["ours"].get("initial_distance_mean")
            if start is not None:
                ax.axhline(start, color="gray", lw=1, ls=":", label="initial distance")
            ax.set_xlabel("ReLU budget")
            ax.set_ylabel("final distance to goal (mean)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    save_figure(fig, path)


def table(data: dict, cfgs) -> list:
    """One row per task and budget: both methods' errors side by side."""
    rows = []
    for cfg in cfgs:
        for b in cfg.schedule:
            row = {"task": cfg.task, "relus": b}
            for m in ("ours", "l1_prune"):
                e = data["cases"].get(f"{cfg.task}/{m}/relu{b}")
                if e:
                    row[m] = table_row(e)
            n = row.get("ours", {}).get("relu_count")
            same = data["cases"].get(f"{cfg.task}/l1_prune/relu{n}")
            if same is not None:  # L1 pruning at the ReLU count our model ended with
                row["l1_prune_same_count"] = table_row(same)
            cl = data["cases"].get(f"{cfg.task}/closed_loop/relu{b}")
            if cl:
                row["closed_loop_final_distance"] = {m: s.get("distance_mean") for m, s in cl["summary"].items()}
            rows.append(row)
    return rows


def table_row(e: dict) -> dict:
    return {"relu_count": e["relu_count"], "one_step_pct": e["one_step_pct"], "horizon_step_pct": e["horizon_step_pct"],
            "val_rollout_loss": e["val_rollout_loss"]}


def format_table(rows) -> str:
    nan = float("nan")
    lines = ["", "prediction error (% of range; MLP tasks: median RMSE, sorting: mean per object) at step 1 / the "
             "last step; L1 at the budget and at our count",
             f"  {'task':<8} {'budget':>6}  {'ours (ReLUs)':>20}  {'L1 at budget':>14}  {'L1 at our count':>16}  "
             "closed loop (final distance)"]

    def cell(e):
        return f"{e.get('one_step_pct', nan):.2f} / {e.get('horizon_step_pct', nan):.2f}"
    for r in rows:
        o = r.get("ours", {})
        cl = r.get("closed_loop_final_distance")
        cls = "" if not cl else "  ".join(f"{k} {v:.3g}" if v is not None else f"{k} -" for k, v in cl.items())
        lines.append(f"  {r['task']:<8} {r['relus']:>6}  {cell(o) + ' (' + str(o.get('relu_count')) + ')':>20}  "
                     f"{cell(r.get('l1_prune', {})):>14}  {cell(r.get('l1_prune_same_count', {})):>16}  {cls}")
    return "\n".join(lines)
