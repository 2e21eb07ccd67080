"""The search advantage against the horizon (the paper's Fig. 4b, extended over H).

On the same planning problems (seeded push_t resets and goals), each planner plans once at the
same wall-clock budget; every plan is scored by the same L1 cost under the same model (a torch
rollout, not the solver's word). Per horizon and budget it reports, for each sampler (MPPI,
CEM, gradient descent), the per-problem ratio ``sampler cost / MIP cost`` (median, mean, and a
bootstrap interval of the mean), and the MIP's proven-optimal fraction. A ratio above 1 means
the MIP's plan is better under the model: that is the search advantage.

The model is a 24-ReLU DynamicsMLP (hidden 12, 12) trained on random push_t transitions for
``--train-seconds`` (the same recipe as bench/formulations.py, longer).

    python bench/search_advantage.py -o runs/search_advantage.json --plot results/search_advantage/push_t.png
    python bench/search_advantage.py --quick          # H in {1, 2}, 3 problems, 1 s: a smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/formulations.py: the same model recipe

SAMPLERS = ("mppi", "cem", "gd", "bab")  # compared against the MIP; bab: branch and bound on linear bounds


def train_model(transitions: int, seconds: float, seed: int):
    from formulations import push_model

    from nn2mip.train import checkpoint_meta

    model, ds, epochs = push_model(transitions, seconds, seed)
    return model, checkpoint_meta(model, ds, None), epochs


def plan_all(model, setup, probs, horizon: int, budget: float, formulation: str, seed: int,
             planners=SAMPLERS) -> list[dict]:
    """Every planner once on every problem: rows with the plan's cost under the model."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner
    from nn2mip.control.rollout import evaluate

    cost = Cost(norm="l1")
    rows = []
    for name in ("mip", *planners):
        extra = {"formulation": formulation} if name == "mip" else {}
        p = make_planner(name, model, setup, horizon=horizon, time_limit=budget, cost=cost, seed=seed, **extra)
        for k, (hist, goal) in enumerate(probs):
            p.reset()
            t0 = time.perf_counter()
            try:
                plan = p.plan(hist, goal)
                obj, err = float(evaluate(model, *hist, plan[None], cost, goal)[0]), None
            except Exception as exc:  # recorded; one failed plan does not end the sweep
                obj, err = None, f"{type(exc).__name__}: {exc}"
            st = p.last_stats or {}
            rows.append({"planner": name, "problem": k, "objective": obj, "seconds": round(time.perf_counter() - t0, 3),
                         "status": st.get("status"), "gap": st.get("gap"), "error": err})
    return rows


def ratios(rows: list[dict], boot: int = 2000, seed: int = 0) -> dict:
    """Per sampler: the per-problem ratio sampler cost / MIP cost, summarised."""
    mip = {r["problem"]: r["objective"] for r in rows if r["planner"] == "mip"}
    out = {}
    rng = np.random.default_rng(seed)
    for s in sorted((set(SAMPLERS) | {r["planner"] for r in rows}) - {"mip"}):
        rs = np.array([r["objective"] / mip[r["problem"]] for r in rows
                       if r["planner"] == s and r["objective"] is not None
                       and mip.get(r["problem"]) not in (None, 0.0)], float)
        if rs.size == 0:
            out[s] = None
            continue
        means = rng.choice(rs, size=(boot, rs.size)).mean(1)
        out[s] = {"problems": int(rs.size), "median": float(np.median(rs)), "mean": float(rs.mean()),
                  "mean_interval_95": [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))],
                  "mip_better_share": float(np.mean(rs > 1 + 1e-9))}
    m = [r for r in rows if r["planner"] == "mip"]
    out["mip_proven_optimal_share"] = float(np.mean([r["status"] == "optimal" for r in m])) if m else None
    out["mip_median_seconds"] = float(np.median([r["seconds"] for r in m])) if m else None
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    fig, ax = plt.subplots(figsize=(6, 4))
    styles = {"mppi": "C0", "cem": "C1", "gd": "C2", "bab": "C3"}
    for budget, dash in zip(result["budgets"], ("-", "--", ":")):
        for s in SAMPLERS:
            hs, med, lo, hi = [], [], [], []
            for c in result["cases"]:
                r = c["ratios"].get(s)
                if c["budget"] == budget and r:
                    hs.append(c["horizon"])
                    med.append(r["mean"])
                    lo.append(r["mean"] - r["mean_interval_95"][0])
                    hi.append(r["mean_interval_95"][1] - r["mean"])
            if hs:
                ax.errorbar(hs, med, yerr=[lo, hi], color=styles[s], ls=dash, marker="o", capsize=3,
                            label=f"{s}, {budget:g} s")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("horizon H")
    ax.set_ylabel("sampler cost / MIP cost (mean, 95 % interval)")
    ax.set_title(f"push_t, {result['model']['relus']} ReLUs: the search advantage over the horizon")
    ax.legend(fontsize=7)
    save_figure(fig, path)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizons", default="1,2,3,5,8")
    ap.add_argument("--budgets", default="1", help="seconds per plan, comma-separated (e.g. 1,10)")
    ap.add_argument("--goals", type=int, default=20)
    ap.add_argument("--formulation", default="bigm")
    ap.add_argument("--planners", default=",".join(SAMPLERS), help="compared against the MIP (default: %(default)s)")
    ap.add_argument("--transitions", type=int, default=3000)
    ap.add_argument("--train-seconds", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="H in {1, 2}, 3 problems, 1 s, 5 s of training")
    ap.add_argument("-o", "--output", help="write the JSON here (atomically)")
    ap.add_argument("--plot", help="write the ratio-against-horizon figure here (PNG)")
    args = ap.parse_args(argv)
    if args.quick:
        args.horizons, args.budgets, args.goals, args.train_seconds = "1,2", "1", 3, 5.0
    horizons = [int(h) for h in args.horizons.split(",")]
    planners = tuple(p for p in args.planners.split(",") if p and p != "mip")
    budgets = [float(b) for b in args.budgets.split(",")]
    torch.set_num_threads(1)

    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import problems

    t0 = time.perf_counter()
    model, meta, epochs = train_model(args.transitions, args.train_seconds, args.seed)
    env = make("push_t")
    setup = planner_setup(meta, env)
    probs = problems(env, args.goals, setup["history"], 1000 + args.seed)
    result = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]},
              "model": {"relus": 24, "hidden": [12, 12], "epochs": epochs, "transitions": args.transitions},
              "formulation": args.formulation, "horizons": horizons, "budgets": budgets, "goals": args.goals,
              "cases": []}
    for budget in budgets:
        for h in horizons:
            rows = plan_all(model, setup, probs, h, budget, args.formulation, args.seed, planners)
            case = {"horizon": h, "budget": budget, "ratios": ratios(rows), "rows": rows}
            result["cases"].append(case)
            r = case["ratios"]
            print(f"H={h} {budget:g}s: " + ", ".join(
                f"{s} {r[s]['mean']:.3f} [{r[s]['mean_interval_95'][0]:.3f}, {r[s]['mean_interval_95'][1]:.3f}]"
                for s in planners if r.get(s)) + f"; MIP proven {r['mip_proven_optimal_share']:.0%}",
                file=sys.stderr, flush=True)
    result["seconds"] = round(time.perf_counter() - t0, 1)
    text = json.dumps(result, indent=1)
    if args.output:
        from nn2mip.fileio import atomic_path

        with atomic_path(Path(args.output), force=True) as tmp:
            Path(tmp).write_text(text)
    if args.plot:
        plot(result, Path(args.plot))
    print(json.dumps({k: v for k, v in result.items() if k != "cases"}
                     | {"summary": [{"horizon": c["horizon"], "budget": c["budget"], **c["ratios"]}
                                    for c in result["cases"]]}, indent=1))
    return result


if __name__ == "__main__":
    main()
