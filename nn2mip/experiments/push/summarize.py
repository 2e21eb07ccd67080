"""The paired MPPI/MIP ratios of finished pushing runs: per run (``add_paired``, the targets) and
across runs (``--summarize``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nn2mip.experiments.push.records import machine, write_result
from nn2mip.experiments.stats import paired


def add_paired(result: dict) -> dict:
    """``result["paired"][relus][planner]``: :func:`paired` of each planner against the MIP."""
    result["paired"] = {m: {p: paired(v["final_distances"], "mip", p) for p in v["final_distances"] if p != "mip"}
                        for m, v in result["models"].items() if "mip" in v["final_distances"]}
    # the pushing targets, measured here: at the best model (lowest MIP final error), MPPI's
    # final error over MIP's >= 2; the MIP's median step seconds and optimal fraction at <= 24 ReLUs
    with_both = {m: v for m, v in result["models"].items() if {"mip", "mppi"} <= set(v["summary"])}
    if with_both:
        best = min(with_both, key=lambda m: with_both[m]["summary"]["mip"]["distance_mean"])
        small = [v["mip_steps"] for m, v in with_both.items() if int(m) <= 24 and v.get("mip_steps")]
        ratio = with_both[best]["ratio_mppi_over_mip"]
        result["targets"] = {
            "best_model_relus": int(best), "ratio_mppi_over_mip_at_best": ratio,
            "ratio_ci95_at_best": result["paired"][best]["mppi"]["ratio_ci95"],
            "two_x_met": bool(ratio >= 2.0),
            "ratio_mppi_over_mip_by_model": {m: v["ratio_mppi_over_mip"] for m, v in with_both.items()},
            "mip_step_seconds_median_le24": {m: v["mip_steps"]["step_seconds_median"] for m, v in with_both.items()
                                             if int(m) <= 24},
            "mip_optimal_fraction_le24": (float(np.average([x["optimal_fraction"] for x in small],
                                                           weights=[x["steps"] for x in small])) if small else None),
            "horizon": result["config"]["horizon"], "time_limit": result["config"]["time_limit"]}
    return result


def summarize_levers(paths, out: Path) -> dict:
    """One row per comparison JSON of ``paths`` (runs of this script with different levers):
    its protocol (horizon, budget, region, MPPI settings, model) and, per model, MIP and MPPI
    mean final error with the paired MPPI/MIP ratio and its 95% interval -> ``OUT/levers.json``
    and ``OUT/levers.png`` (the ratios with their intervals; the target ratio is 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.fileio import atomic_path

    rows = []
    for p in map(Path, paths):
        r = json.loads(p.read_text())
        c = r["config"]
        for m, v in r["models"].items():
            fd = v["final_distances"]
            if not {"mip", "mppi"} <= set(fd):
                continue
            pr = paired(fd, "mip", "mppi")
            rows.append({"run": p.parent.name, "relus": int(m), "hidden": c.get("hidden"),
                         "transitions": r.get("data", {}).get("transitions", c.get("transitions")), "horizon": c["horizon"], "time_limit": c["time_limit"],
                         "region_quantile": c.get("region_quantile"), "region_end_radius": c.get("region_end_radius"),
                         "region_max_push": c.get("region_max_push"), "mppi_options": c["planner_options"].get("mppi"),
                         "mip_options": c["planner_options"].get("mip"), "goals": pr["goals"],
                         "mip_mean": float(np.mean(fd["mip"][:pr["goals"]])),
                         "mppi_mean": float(np.mean(fd["mppi"][:pr["goals"]])),
                         "ratio_mppi_over_mip": pr["ratio_mppi_over_mip"], "ratio_ci95": pr["ratio_ci95"],
                         "mip_closer_fraction": pr["mip_closer_fraction"],
                         "frame": c.get("frame", "world"), "adaptive_region": c.get("adaptive_region", False),
                         "region_data": r.get("data", {}).get("region_data", False),
                         "aggregation_rounds": r.get("data", {}).get("aggregation_rounds", 0),
                         "polished": bool(r.get("spectrum", {}).get("polished_from")),
                         "ensemble": 1 + len(r.get("spectrum", {}).get("ensemble") or []),
                         "mip_optimal_fraction": (v.get("mip_steps") or {}).get("optimal_fraction")})
    res = {"machine": machine(), "target_ratio": 2.0, "rows": rows}
    write_result(out / "levers.json", res)
    if rows:
        fig, ax = plt.subplots(figsize=(9, 0.45 * len(rows) + 1.2))
        y = np.arange(len(rows))
        ratio = np.array([r["ratio_mppi_over_mip"] for r in rows])
        ci = np.array([r["ratio_ci95"] for r in rows])
        ax.errorbar(ratio, y, xerr=[ratio - ci[:, 0], ci[:, 1] - ratio], fmt="o", capsize=3)
        ax.axvline(1.0, color="grey", lw=0.8)
        ax.axvline(2.0, color="red", lw=0.8, ls="--", label="target 2x")
        ax.set_yticks(y, [f"{r['run']}: {r['relus']} ReLUs, H={r['horizon']}, "
                          f"{r['time_limit']:g} s, {r['goals']} goals, {r['transitions'] // 1000}k"
                          + (" region data" if r["region_data"] else "") + (f", {r['frame']} frame" if r["frame"] != "world" else "")
                          + (", adaptive" if r["adaptive_region"] else "")
                          + (f", closed-loop data x{r['aggregation_rounds']}" if r["aggregation_rounds"] else "")
                          + (", polished" if r["polished"] else "")
                          + (f", mean of {r['ensemble']} models" if r["ensemble"] > 1 else "") for r in rows], fontsize=7)
        ax.invert_yaxis()  # the first run on top
        ax.set_xlabel("MPPI / MIP final keypoint error (paired, 95% bootstrap interval)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        with atomic_path(out / "levers.png", force=True, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=90, bbox_inches="tight")  # long run labels
        plt.close(fig)
    return res
