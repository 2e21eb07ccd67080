"""The search advantage against the horizon (the paper's Fig. 4b, extended over H).

On the same planning problems (seeded push_t resets and goals), each planner plans once at the
same wall-clock budget; every plan is scored by the same L1 cost under the same model (a torch
rollout, not the solver's word). Per horizon and budget it reports, for each sampler (MPPI,
CEM, gradient descent), the per-problem ratio ``sampler cost / MIP cost`` (median, mean, and a
bootstrap interval of the mean), and the MIP's proven-optimal fraction. A ratio above 1 means
the MIP's plan is better under the model: that is the search advantage.

Tasks (``--task``):

* ``push_t`` (default): a 24-ReLU DynamicsMLP (hidden 12, 12) trained on random push_t
  transitions for ``--train-seconds`` (the same recipe as bench/formulations.py, longer), or the
  checkpoint ``--model`` (e.g. a sparsified one from ``nn2mip sparsify``);
* ``sorting``: the sorting GNN with 8 ReLUs lowered for ``--objects`` objects (default 3), from
  the sorting experiments' chain at a one-minute size (``bench/sorting_task.py``); start scenes
  are seeded resets, the goal every object at its colour's goal centre. Every planner is held
  to the sorting action region (each push at one of the objects): rows in the MIP, projection
  onto the same set for MPPI, CEM and GD (their plans are feasible by construction; each plan's
  ``region_violation`` is recorded). ``bab`` branches on the object each push goes at, then on
  the boxes (:mod:`nn2mip.control.bab`), its plans scored projected into the same region.
* ``cartpole``: CartPole-v1 with its discrete actions {0, 1}: a 16-ReLU DynamicsMLP (hidden 8, 8)
  trained on random transitions for ``--train-seconds`` (bench/solve.py's ``cartpole16`` recipe),
  problems a dataset state to reach another (seeded), every planner over the two values (the MIP
  exact over them, ``bab`` branching on them).

    python bench/search_advantage.py -o runs/search_advantage.json --plot results/search_advantage/push_t.png
    python bench/search_advantage.py --task sorting --goals 20 -o runs/sa_sorting.json --plot runs/sa_sorting.png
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
TASK_PLANNERS = {"push_t": SAMPLERS, "sorting": SAMPLERS, "cartpole": SAMPLERS}  # the default comparison per task


def train_model(transitions: int, seconds: float, seed: int):
    from formulations import push_model

    from nn2mip.train import checkpoint_meta

    model, ds, epochs = push_model(transitions, seconds, seed)
    return model, checkpoint_meta(model, ds, None), epochs


def plan_all(model, setup, probs, horizon: int, budget: float, formulation: str, seed: int,
             planners=SAMPLERS, action_region=None) -> list[dict]:
    """Every planner once on every problem: rows with the plan's cost under the model.

    ``action_region`` (e.g. the sorting push region) restricts every planner alike; each row
    then records its plan's ``region_violation`` along the plan's own predicted states."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner
    from nn2mip.control.rollout import evaluate, predict

    cost = Cost(norm="l1")
    rows = []
    for name in ("mip", *planners):
        extra = {"formulation": formulation} if name == "mip" else {}
        p = make_planner(name, model, setup, horizon=horizon, time_limit=budget, cost=cost, seed=seed,
                         action_region=action_region, **extra)
        for k, (hist, goal) in enumerate(probs):
            p.reset()
            t0 = time.perf_counter()
            viol = None
            try:
                plan = p.plan(hist, goal)
                obj, err = float(evaluate(model, *hist, plan[None], cost, goal)[0]), None
                if action_region is not None:
                    viol = float(np.max(action_region.violation(predict(model, *hist, plan)[:-1], plan)))
            except Exception as exc:  # recorded; one failed plan does not end the sweep
                obj, err = None, f"{type(exc).__name__}: {exc}"
            st = p.last_stats or {}
            # the cost of the scene held still (every predicted state the current one): what a
            # plan gains is still_cost - objective
            still = float(cost.weights(horizon).sum() * np.abs(np.asarray(hist[0][-1], float) - goal).sum())
            rows.append({"planner": name, "problem": k, "objective": obj, "seconds": round(time.perf_counter() - t0, 3),
                         "status": st.get("status"), "gap": st.get("gap"), "best_bound": st.get("best_bound"), "error": err,
                         "still_cost": still,
                         **({"region_violation": viol, "plan_source": st.get("plan_source")}
                            if action_region is not None else {})})
    return rows


def _summary(rs: np.ndarray, rng, boot: int) -> dict:
    means = rng.choice(rs, size=(boot, rs.size)).mean(1)
    return {"problems": int(rs.size), "median": float(np.median(rs)), "mean": float(rs.mean()),
            "mean_interval_95": [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))]}


def ratios(rows: list[dict], boot: int = 2000, seed: int = 0) -> dict:
    """Per sampler: the per-problem ratio sampler cost / MIP cost, summarised; and, where rows
    carry ``still_cost``, ``gain``: the ratio of what each plan gains over the scene held still,
    ``(still - sampler) / (still - MIP)`` (below 1: the sampler gains less), on the problems
    where the MIP gains anything."""
    mip = {r["problem"]: r["objective"] for r in rows if r["planner"] == "mip"}
    out = {}
    rng = np.random.default_rng(seed)
    for s in sorted((set(SAMPLERS) | {r["planner"] for r in rows}) - {"mip"}):
        mine = [r for r in rows if r["planner"] == s and r["objective"] is not None
                and mip.get(r["problem"]) not in (None, 0.0)]
        rs = np.array([r["objective"] / mip[r["problem"]] for r in mine], float)
        if rs.size == 0:
            out[s] = None
            continue
        out[s] = {**_summary(rs, rng, boot), "mip_better_share": float(np.mean(rs > 1 + 1e-9))}
        gains = np.array([(r["still_cost"] - r["objective"]) / (r["still_cost"] - mip[r["problem"]]) for r in mine
                          if r.get("still_cost") is not None
                          and r["still_cost"] - mip[r["problem"]] > 1e-9 * (1 + abs(r["still_cost"]))], float)
        if gains.size:
            out[s]["gain"] = _summary(gains, rng, boot)
        # a planner that certifies a bound (bab): its gap, and its bound against the MIP's proven one
        mip_bound = {r["problem"]: r.get("best_bound") for r in rows if r["planner"] == "mip"}
        cert = [r for r in mine if r.get("best_bound") is not None and r.get("gap") is not None]
        if cert:
            both = [(r["best_bound"], mip_bound[r["problem"]]) for r in cert if mip_bound.get(r["problem"]) is not None]
            out[s]["certified"] = {
                "problems": len(cert), "median_gap": float(np.median([r["gap"] for r in cert])),
                "optimal_share": float(np.mean([r["status"] == "optimal" for r in cert])),
                **({"median_bound_over_mip_bound": float(np.median([b / m for b, m in both if m > 0])),
                    "tighter_than_mip_share": float(np.mean([b > m + 1e-9 * (1 + abs(m)) for b, m in both]))}
                   if both else {})}
    m = [r for r in rows if r["planner"] == "mip"]
    out["mip_proven_optimal_share"] = float(np.mean([r["status"] == "optimal" for r in m])) if m else None
    out["mip_median_seconds"] = float(np.median([r["seconds"] for r in m])) if m else None
    src = [r["plan_source"] for r in m if r.get("plan_source")]
    if src:  # how often the MIP's plan was its solver's incumbent, not its MPPI warm start
        out["mip_solver_plan_share"] = float(np.mean([s == "solver" for s in src]))
    viol = [r["region_violation"] for r in rows if r.get("region_violation") is not None]
    if viol:
        out["max_region_violation"] = float(max(viol))
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    with_gain = any((c["ratios"].get(s) or {}).get("gain") for c in result["cases"] for s in SAMPLERS)
    fig, axes = plt.subplots(1, 2 if with_gain else 1, figsize=(11 if with_gain else 6, 4), squeeze=False)
    styles = {"mppi": "C0", "cem": "C1", "gd": "C2", "bab": "C3"}
    panels = [(axes[0, 0], None, "sampler cost / MIP cost (mean, 95 % interval)")]
    if with_gain:  # what each plan gains over the scene held still, sampler's / MIP's
        panels.append((axes[0, 1], "gain", "sampler gain / MIP gain over holding still (mean, 95 %)"))
    what = result.get("task", "push_t")
    if result["model"].get("n_objects"):
        what += f" (N = {result['model']['n_objects']})"
    for ax, key, ylabel in panels:
        for budget, dash in zip(result["budgets"], ("-", "--", ":")):
            for s in SAMPLERS:
                hs, med, lo, hi = [], [], [], []
                for c in result["cases"]:
                    r = c["ratios"].get(s)
                    r = (r or {}).get(key) if key else r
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
        ax.set_ylabel(ylabel, fontsize=8 if key else None)
        ax.legend(fontsize=7)
    axes[0, 0].set_title(f"{what}, {result['model']['relus']} ReLUs: the search advantage over the horizon",
                         fontsize=9 if with_gain else None)
    save_figure(fig, path)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizons", default="1,2,3,5,8")
    ap.add_argument("--budgets", default="1", help="seconds per plan, comma-separated (e.g. 1,10)")
    ap.add_argument("--goals", type=int, default=20)
    ap.add_argument("--formulation", default="bigm")
    ap.add_argument("--task", default="push_t", choices=sorted(TASK_PLANNERS))
    ap.add_argument("--objects", type=int, default=3, help="sorting: objects in the scene (default 3)")
    ap.add_argument("--planners", help="compared against the MIP (default: mppi,cem,gd,bab)")
    ap.add_argument("--transitions", type=int, default=3000)
    ap.add_argument("--train-seconds", type=float, default=30.0)
    ap.add_argument("--model", help="push_t: plan with this checkpoint (nn2mip train / sparsify) instead of training one")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="H in {1, 2}, 3 problems, 1 s, 5 s of training")
    ap.add_argument("-o", "--output", help="write the JSON here (atomically)")
    ap.add_argument("--plot", help="write the ratio-against-horizon figure here (PNG)")
    args = ap.parse_args(argv)
    if args.quick:
        args.horizons, args.budgets, args.goals, args.train_seconds = "1,2", "1", 3, 5.0
    horizons = [int(h) for h in args.horizons.split(",")]
    planners = tuple(p for p in (args.planners or ",".join(TASK_PLANNERS[args.task])).split(",") if p and p != "mip")
    budgets = [float(b) for b in args.budgets.split(",")]
    torch.set_num_threads(1)

    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import problems

    t0 = time.perf_counter()
    region = None
    if args.model and args.task != "push_t":
        ap.error("--model takes a push_t checkpoint (sorting and cartpole train their own models)")
    if args.task == "sorting":
        from sorting_task import sorting_task

        task = sorting_task(args.objects, args.goals, seed=args.seed, quick=args.quick)
        model, setup, region = task.model, task.setup(), task.region
        probs = [((y0[None], np.zeros((0, 4))), goal) for y0, goal in task.problems]
        model_info = {"relus": task.relus, "n_objects": task.n_objects, **task.info}
    elif args.task == "cartpole":
        from formulations import push_problems

        from nn2mip.envs.collect import collect
        from nn2mip.train import checkpoint_meta, train_dynamics

        ds = collect("cartpole", transitions=args.transitions, seed=args.seed, progress=False)
        t1 = time.perf_counter()
        train_dynamics(ds, hidden=(8, 8), epochs=1, rollout=2, progress=False, seed=args.seed)
        epochs = max(1, int(args.train_seconds / max(time.perf_counter() - t1, 1e-3)))
        model, _ = train_dynamics(ds, hidden=(8, 8), epochs=epochs, rollout=2, progress=False, seed=args.seed)
        model = model.double().eval()
        setup = planner_setup(checkpoint_meta(model, ds, None), make("cartpole"))
        pairs, _, _ = push_problems(ds, args.goals, 1000 + args.seed)
        probs = [((y0[None], np.zeros((0, 1))), goal) for y0, goal in pairs]
        model_info = {"relus": 16, "hidden": [8, 8], "epochs": epochs, "transitions": args.transitions,
                      "action_values": [float(v) for v in setup["action_values"]]}
    else:
        if args.model:
            from nn2mip.checkpoint import load_checkpoint
            from nn2mip.sparsify.spectrum import count_relus

            model, meta = load_checkpoint(args.model)
            model_info = {"checkpoint": args.model, "relus": count_relus(model)}
        else:
            model, meta, epochs = train_model(args.transitions, args.train_seconds, args.seed)
            model_info = {"relus": 24, "hidden": [12, 12], "epochs": epochs, "transitions": args.transitions}
        env = make("push_t")
        setup = planner_setup(meta, env)
        probs = problems(env, args.goals, setup["history"], 1000 + args.seed)
    result = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]},
              "task": args.task, "model": model_info,
              "formulation": args.formulation, "horizons": horizons, "budgets": budgets, "goals": args.goals,
              "cases": []}
    for budget in budgets:
        for h in horizons:
            rows = plan_all(model, setup, probs, h, budget, args.formulation, args.seed, planners, region)
            case = {"horizon": h, "budget": budget, "ratios": ratios(rows), "rows": rows}
            result["cases"].append(case)
            r = case["ratios"]
            print(f"H={h} {budget:g}s: " + ", ".join(
                f"{s} {r[s]['mean']:.3f} [{r[s]['mean_interval_95'][0]:.3f}, {r[s]['mean_interval_95'][1]:.3f}]"
                + (f" (gain {r[s]['gain']['mean']:.3f})" if r[s].get("gain") else "")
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
