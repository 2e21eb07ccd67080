"""ReLU formulations on CBC: big-M (the baseline) against big-M plus the ideal-formulation cuts.

Per problem, both formulations in the same run, each on a freshly compiled program: the root LP
bound (big-M's relaxation, and the ideal cut loop's bound after its rounds), the root gap
``|optimum - root bound| / |optimum|``, the time to a proven optimum (wall and this process's
CPU: CBC runs single-threaded in-process) under a time limit, and the status. The optimum is
the best proven objective of either (or the best incumbent, flagged, when neither proves one).

Problems:

* ``random``: 4->32->32->1 ReLU MLPs (seeds 0, 1, 2), maximise the output over ``[-1, 1]^4``;
* ``push``: a DynamicsMLP with 24 ReLUs (hidden 12, 12) trained for a few seconds on random
  push_t transitions (4 keypoints, straight pushes), unrolled over H = 2 and 5 from dataset
  states, minimising the L1 distance of every predicted state to another dataset state.

The targets it checks: at 24 ReLUs and H = 5, >= 80 % proven optimal within 10 s with a root gap
>= 3x smaller than big-M's; every random net proven optimal within 60 s.

    python bench/formulations.py -o /tmp/formulations.json            # ~15 min on a shared core
    python bench/formulations.py --quick                              # ~1 min
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import mip
import numpy as np
import torch
from torch import nn

import nn2mip

FORMULATIONS = ("bigm", "ideal")


def random_net(seed: int) -> nn.Sequential:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(4, 32), nn.ReLU(), nn.Linear(32, 32), nn.ReLU(), nn.Linear(32, 1)).double().eval()


def push_model(transitions: int, seconds: float, seed: int = 0):
    """A 24-ReLU DynamicsMLP fitted to random push_t data for about ``seconds``; with its dataset."""
    from nn2mip.envs.collect import collect
    from nn2mip.train import train_dynamics

    ds = collect("push_t", transitions=transitions, seed=seed, progress=False)
    t0 = time.perf_counter()
    epochs = 1
    model, _ = train_dynamics(ds, hidden=(12, 12), epochs=epochs, rollout=2, progress=False, seed=seed)
    per_epoch = max(time.perf_counter() - t0, 1e-3)
    epochs = max(1, int(seconds / per_epoch))
    model, _ = train_dynamics(ds, hidden=(12, 12), epochs=epochs, rollout=2, progress=False, seed=seed)
    return model.double().eval(), ds, epochs


def push_problems(ds, count: int, seed: int):
    rng = np.random.default_rng(seed)
    obs = ds.obs.reshape(-1, ds.obs.shape[-1])
    acts = ds.actions.reshape(-1, ds.actions.shape[-1])
    picks = rng.choice(obs.shape[0], size=(count, 2), replace=False)
    box = (obs.min(0), obs.max(0))
    margin = 0.1 * (box[1] - box[0])
    return [(obs[i], obs[j]) for i, j in picks], (box[0] - margin, box[1] + margin), (acts.min(0), acts.max(0))


def solve_random(seed, formulation, time_limit):
    prog = nn2mip.compile(random_net(seed), input_bounds=(-1, 1), formulation=formulation)
    prog.model.objective = mip.maximize(prog.outputs[0] + 0)
    return prog, _timed(prog, time_limit), +1


def solve_push(model, problem, H, boxes, formulation, time_limit):
    y0, goal = problem
    sb, ab = boxes
    prog = nn2mip.compile(model, horizon=H, state_dim=y0.size, action_dim=ab[0].size, state_bounds=sb,
                          action_bounds=ab, initial=y0, formulation=formulation)
    prog.minimize_distance(goal, norm="l1")
    return prog, _timed(prog, time_limit), -1


def _timed(prog, time_limit):
    c0, t0 = time.process_time(), time.perf_counter()
    sol = prog.solve(time_limit=time_limit)
    return sol, time.perf_counter() - t0, time.process_time() - c0


def case(build, time_limit):
    """Both formulations of one problem; ``build(formulation, time_limit)`` -> (prog, (sol, wall, cpu), sense)."""
    rows, first_lp = {}, None
    for f in FORMULATIONS:
        prog, (sol, wall, cpu), sense = build(f, time_limit)
        rep = prog.cut_report
        if rep is not None and rep.bounds:
            first_lp = rep.bounds[0]  # the loop's first LP is big-M's relaxation (the same model before cuts)
        rows[f] = {"status": sol.status, "objective": _num(sol.objective), "bound": _num(sol.best_bound),
                   "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "binaries": prog.stats["binaries"],
                   "root_bound": None if rep is None else _num(rep.root_bound),
                   "cuts": rep.cuts if rep else 0, "cut_rounds": len(rep.cuts_per_round) if rep else 0,
                   "cut_s": round(rep.seconds, 3) if rep else 0.0}
    rows["bigm"]["root_bound"] = _num(first_lp)
    proven = [r["objective"] for r in rows.values() if r["status"] == "optimal" and r["objective"] is not None]
    found = [r["objective"] for r in rows.values() if r["objective"] is not None]
    if proven:
        opt, exact = (max(proven) if sense > 0 else min(proven)), True
    elif found:
        opt, exact = (max(found) if sense > 0 else min(found)), False
    else:
        opt, exact = None, False
    for r in rows.values():
        r["root_gap"] = None if opt is None or r["root_bound"] is None else abs(opt - r["root_bound"]) / max(abs(opt), 1e-9)
    out = {"optimum": opt, "optimum_proven": exact, "formulations": rows}
    if len(proven) == 2:
        out["optima_agree"] = bool(abs(proven[0] - proven[1]) <= 1e-6 * max(1.0, abs(opt)))
    b, c = rows["bigm"], rows["ideal"]
    out["ratios"] = {"root_gap_bigm_over_ideal": _ratio(b["root_gap"], c["root_gap"]),
                     "cpu_ideal_over_bigm": _ratio(c["cpu_s"], b["cpu_s"])}
    return out


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else round(a / b, 4)


def _num(v):
    return float(v) if v is not None and np.isfinite(v) else None


def summary(cases, group, within):
    sel = [c for c in cases if c["group"] == group]
    out = {"problems": len(sel)}
    for f in FORMULATIONS:
        rows = [c["formulations"][f] for c in sel]
        ok = [r["status"] == "optimal" and r["wall_s"] <= within for r in rows]
        out[f] = {f"proven_optimal_within_{within:g}s": sum(ok) / max(len(sel), 1),
                  "median_root_gap": _median([r["root_gap"] for r in rows]),
                  "median_cpu_s": _median([r["cpu_s"] for r in rows])}
    gb, gi = out["bigm"]["median_root_gap"], out["ideal"]["median_root_gap"]
    out["median_root_gap_bigm_over_ideal"] = _ratio(gb, gi)
    return out


def _median(v):
    v = [x for x in v if x is not None]
    return float(np.median(v)) if v else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one random net, two push problems at H = 2, 10 s limit")
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per solve (default 60)")
    ap.add_argument("--push-h2", type=int, default=3, help="push problems at H = 2 (default 3)")
    ap.add_argument("--push-h5", type=int, default=4, help="push problems at H = 5 (default 4)")
    ap.add_argument("--train-seconds", type=float, default=8.0, help="training time of the push model")
    ap.add_argument("-o", "--output", help="also write the JSON here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    seeds = [0] if args.quick else [0, 1, 2]
    n2, n5 = (2, 0) if args.quick else (args.push_h2, args.push_h5)
    tl = 10.0 if args.quick else args.time_limit
    t0 = time.perf_counter()
    cases = []
    for seed in seeds:
        res = case(lambda f, limit, s=seed: solve_random(s, f, limit), tl)
        cases.append({"group": "random_4x32x32x1", "seed": seed, **res})
        print(json.dumps(cases[-1]), flush=True)
    model, ds, epochs = push_model(800 if args.quick else 2000, 2.0 if args.quick else args.train_seconds)
    problems, sb, ab = push_problems(ds, n2 + n5, seed=1)
    for k, prob in enumerate(problems):
        H = 2 if k < n2 else 5
        res = case(lambda f, limit, p=prob, H=H: solve_push(model, p, H, (sb, ab), f, limit), tl)
        cases.append({"group": f"push_relu24_h{H}", "problem": k, "horizon": H, **res})
        print(json.dumps(cases[-1]), flush=True)
    groups = sorted({c["group"] for c in cases})
    report = {
        "bench": "formulations", "solver": "cbc", "time_limit_s": tl, "seconds": round(time.perf_counter() - t0, 1),
        "machine": {"python": platform.python_version(), "mip": mip.__version__, "cpus": os.cpu_count(),
                    "load": os.getloadavg()[0]},
        "push_model": {"hidden": [12, 12], "train_epochs": epochs, "transitions": ds.transitions},
        "summary": {g: summary(cases, g, 10.0 if g.startswith("push") else tl) for g in groups},
        "cases": cases,
    }
    text = json.dumps(report, indent=1)
    print(text)
    if args.output:
        from nn2mip.fileio import atomic_path

        with atomic_path(args.output, force=True) as tmp:
            tmp.write_text(text)


if __name__ == "__main__":
    main()
