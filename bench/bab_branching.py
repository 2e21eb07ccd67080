"""Branching rules of branch and bound on the sorting task: which object first, and filling the batch.

On the sorting GNN of ``bench/sorting_task.py`` (8 ReLUs, lowered for ``--objects`` objects) with
its push region, :class:`nn2mip.control.bab.BaBPlanner` plans every problem with each variant
(interleaved problem by problem, so a shared machine's load falls on all alike):

* ``earliest``: the object of the earliest undecided step first, the batch filled (the defaults);
* ``influence``: the undecided step whose push box has the largest width x sensitivity first;
* ``no_fill``: ``fill_batch=False`` (each round splits each chosen subdomain once).

``--task push_t`` (no region: ``earliest`` and ``no_fill`` only) runs the 24-ReLU pushing MLP of
``bench/search_advantage.py`` on its seeded push-T problems.

Either exactly ``--rounds`` rounds (no warm start, no local search: the incumbents come from the
subdomains' own candidate plans, the same on any machine) or, with ``--budget``, the planner's
defaults at that many seconds a plan. Per horizon and variant: the certified bound, the plan's
cost under the model, subdomains, pruned and seconds per problem, and the per-problem ratios of
each variant's bound and cost over ``earliest``'s (bound above 1: the variant certifies more).
Prints and writes (``-o``) one JSON object.

    python bench/bab_branching.py --horizons 2,3 --problems 10 --rounds 20 -o runs/bab_branching.json
    python bench/bab_branching.py --horizons 1,2,3 --problems 10 --budget 1 -o runs/bab_branching_1s.json
    python bench/bab_branching.py --task push_t --horizons 2,5,10 --problems 8 --budget 1   # fill_batch only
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

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/sorting_task.py

VARIANTS = {"earliest": {}, "influence": {"object_order": "influence"}, "no_fill": {"fill_batch": False}}


def run(model, setup, probs, region, horizon: int, rounds: int, budget, batch: int, variants) -> dict:
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner
    from nn2mip.control.rollout import evaluate, predict

    cost = Cost(norm="l1")
    fixed = {} if budget else {"max_rounds": rounds, "warm_fraction": 0.0, "local_samples": 0}
    planners = {name: make_planner("bab", model, setup, horizon=horizon, time_limit=budget or 600.0, cost=cost,
                                   action_region=region, batch=batch, **fixed, **VARIANTS[name])
                for name in variants}
    rows = {name: [] for name in variants}
    for k, (hist, goal) in enumerate(probs):
        for name, p in planners.items():
            p.reset()
            t0 = time.perf_counter()
            plan = p.plan(hist, goal)
            st = p.last_stats
            obj = float(evaluate(model, *hist, plan[None], cost, goal)[0])
            viol = (float(np.max(region.violation(predict(model, *hist, plan)[:-1], plan))) if region is not None
                    else 0.0)
            rows[name].append({"problem": k, "variant": name, "objective": obj, "best_bound": st["best_bound"],
                               "gap": st["gap"], "subdomains": st["subdomains"], "pruned": st["pruned"],
                               "rounds": st["rounds"], "seconds": round(time.perf_counter() - t0, 3),
                               "region_violation": viol})
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizons", default="2,3")
    ap.add_argument("--problems", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--budget", type=float, help="seconds a plan (the planner's defaults) instead of --rounds")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--task", default="sorting", choices=("sorting", "push_t"),
                    help="push_t: the 24-ReLU pushing MLP of bench/search_advantage.py (trained for 30 s), no "
                         "region: only fill_batch is compared")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="the quick GNN, H=2, 2 problems, 3 rounds")
    ap.add_argument("-o", "--output")
    args = ap.parse_args(argv)
    if args.quick:
        args.horizons, args.problems, args.rounds = "2", 2, 3
    torch.set_num_threads(1)
    if args.task == "sorting":
        from sorting_task import sorting_task

        task = sorting_task(args.objects, args.problems, seed=args.seed, quick=args.quick)
        model, setup, region = task.model, task.setup(), task.region
        probs = [((y0[None], np.zeros((0, 4))), goal) for y0, goal in task.problems]
        info = {"relus": task.relus, "n_objects": task.n_objects, "region": task.region.describe()}
        variants = tuple(VARIANTS)
    else:
        from search_advantage import train_model

        from nn2mip.control.factory import planner_setup
        from nn2mip.envs import make
        from nn2mip.experiments.spectra import problems

        model, meta, epochs = train_model(3000, 5.0 if args.quick else 30.0, args.seed)
        env = make("push_t")
        setup, region = planner_setup(meta, env), None
        probs = problems(env, args.problems, setup["history"], 1000 + args.seed)
        info = {"relus": 24, "hidden": [12, 12], "epochs": epochs}
        variants = ("earliest", "no_fill")
    out = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]},
           "task": args.task, "model": info,
           "settings": {k: v for k, v in vars(args).items() if k != "output"}, "cases": []}
    for h in [int(x) for x in args.horizons.split(",")]:
        rows = run(model, setup, probs, region, h, args.rounds, args.budget, args.batch, variants)
        base = rows["earliest"]
        summary = {}
        for rule, rs in rows.items():
            summary[rule] = {
                "median_bound": float(np.median([r["best_bound"] for r in rs])),
                "median_objective": float(np.median([r["objective"] for r in rs])),
                "median_gap": float(np.median([r["gap"] for r in rs])),
                "median_seconds": float(np.median([r["seconds"] for r in rs])),
                "median_subdomains": float(np.median([r["subdomains"] for r in rs])),
                "median_bound_over_earliest": float(np.median([r["best_bound"] / b["best_bound"]
                                                               for r, b in zip(rs, base)])),
                "bound_over_earliest": [r["best_bound"] / b["best_bound"] for r, b in zip(rs, base)],
                "cost_over_earliest": [r["objective"] / b["objective"] for r, b in zip(rs, base)],
                "max_region_violation": float(max(r["region_violation"] for r in rs))}
        out["cases"].append({"horizon": h, "summary": summary, "rows": [r for rs in rows.values() for r in rs]})
        print(f"H={h}: " + ", ".join(f"{k} bound {v['median_bound']:.1f} gap {v['median_gap']:.3f} "
                                     f"{v['median_seconds']:.1f}s" for k, v in summary.items()),
              file=sys.stderr, flush=True)
    text = json.dumps(out, indent=1)
    if args.output:
        Path(args.output).write_text(text)
    print(json.dumps([{"horizon": c["horizon"], **c["summary"]} for c in out["cases"]], indent=1))
    return out


if __name__ == "__main__":
    main()
