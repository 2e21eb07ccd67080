"""Formulations x bounds per step on CBC: bigm, ideal and partition, each without and with LP
bound tightening per step (``compile(..., bound_budget=B)``), on the formulations bench's problems
(``bench/formulations.py``: a 24-ReLU push-T-like dynamics MLP at H = 2 and 5 from dataset states,
L1 distance to another dataset state; 4->32->32->1 random ReLU nets maximised over [-1, 1]^4).

Per problem and configuration, in the same run, each on a freshly compiled program: the build time
(the LPs' included), binaries, the bound report (big-M range and binaries before / after the LPs),
the root LP bound (the relaxation of the model as built; for ideal after its cut rounds), the root
gap ``|optimum - root| / |optimum|``, the solve's status, final gap and wall / CPU seconds. The
solves' time limits are CBC CPU seconds (``cbc:timeMode cpu``; the ideal cut loop's LPs count
against it in wall seconds), so a loaded machine slows the run without changing what is proven.
The optimum is the best proven objective over all configurations; every proven one must agree.

    python bench/bounds_per_step.py -o /tmp/bounds.json          # the sizes used for the report
    python bench/bounds_per_step.py --quick                      # ~1 min
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import mip
import numpy as np
import torch

import nn2mip
from nn2mip.solvers.cbc import _quiet_stdout

sys.path.insert(0, str(Path(__file__).resolve().parent))
from formulations import push_model, push_problems, random_net  # noqa: E402

FORMULATIONS = ("bigm", "ideal", "partition")


def configs(budget):
    return [(f, b) for f in FORMULATIONS for b in (None, budget)]


def label(f, b):
    return f if b is None else f"{f}+lp"


def root_lp(prog):
    with _quiet_stdout():
        st = prog.model.optimize(relax=True)
    return float(prog.model.objective_value) if st == mip.OptimizationStatus.OPTIMAL else None


def run_one(build, f, b, time_limit):
    t0 = time.perf_counter()
    prog, sense = build(f, b)
    compile_s = time.perf_counter() - t0
    root = None if f == "ideal" else root_lp(prog)
    c0, t1 = time.process_time(), time.perf_counter()
    # the limit counts CBC's CPU seconds (timeMode cpu): on a shared machine wall time measures the load
    sol = prog.solve(time_limit=time_limit, solver_options={"cbc:timeMode": "cpu"})
    wall, cpu = time.perf_counter() - t1, time.process_time() - c0
    if f == "ideal" and prog.cut_report is not None and prog.cut_report.bounds:
        root = prog.cut_report.root_bound
    rep = prog.bound_report
    row = {"status": sol.status, "objective": _num(sol.objective), "bound": _num(sol.best_bound),
           "gap": _num(sol.gap), "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "compile_s": round(compile_s, 3),
           "binaries": prog.stats["binaries"], "rows": prog.stats["rows"], "root_bound": _num(root)}
    if rep is not None:
        row["lp_bounds"] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in rep.as_dict().items()
                            if k != "steps"}
    return row, sense


def case(build, budget, time_limit):
    rows, sense = {}, None
    for f, b in configs(budget):
        rows[label(f, b)], sense = run_one(build, f, b, time_limit)
    proven = [r["objective"] for r in rows.values() if r["status"] == "optimal" and r["objective"] is not None]
    found = [r["objective"] for r in rows.values() if r["objective"] is not None]
    pick = max if sense > 0 else min
    opt = pick(proven) if proven else (pick(found) if found else None)
    for r in rows.values():
        r["root_gap"] = (None if opt is None or r["root_bound"] is None
                         else abs(opt - r["root_bound"]) / max(abs(opt), 1e-9))
    out = {"optimum": opt, "optimum_proven": bool(proven), "configs": rows}
    if proven:
        out["optima_agree"] = bool(max(proven) - min(proven) <= 1e-6 * max(1.0, abs(opt)))
    return out


def summary(cases, group, within):
    sel = [c for c in cases if c["group"] == group]
    out = {"problems": len(sel)}
    base_gap = None
    for key in sel[0]["configs"] if sel else ():
        rows = [c["configs"][key] for c in sel]
        # CPU seconds: CBC runs single-threaded in this process, and on a shared machine its wall
        # time measures the load more than the solver (the solves' limit is CPU time too)
        ok = [r["status"] == "optimal" and r["cpu_s"] <= within + 0.5 for r in rows]
        ok_wall = [r["status"] == "optimal" and r["wall_s"] <= within for r in rows]
        opt_t = [r["cpu_s"] for r in rows if r["status"] == "optimal"]
        s = {f"proven_within_{within:g}s_cpu": round(sum(ok) / len(sel), 3),
             f"proven_within_{within:g}s_wall": round(sum(ok_wall) / len(sel), 3),
             "proven_in_limit": sum(r["status"] == "optimal" for r in rows),
             "median_root_gap": _median([r["root_gap"] for r in rows]),
             "median_final_gap": _median([r["gap"] for r in rows]),
             "median_cpu_s_to_optimal": _median(opt_t) if len(opt_t) == len(rows) else None,
             "median_cpu_s": _median([r["cpu_s"] for r in rows]),
             "median_wall_s": _median([r["wall_s"] for r in rows]),
             "median_compile_s": _median([r["compile_s"] for r in rows]),
             "median_binaries": _median([r["binaries"] for r in rows])}
        lp = [r["lp_bounds"] for r in rows if "lp_bounds" in r]
        if lp:
            s["lp_bounds"] = {
                "median_bigm_range_shrink": _median([1 - x["bigm_range_after"] / x["bigm_range_before"]
                                                     for x in lp if x["bigm_range_before"] > 0]),
                "median_binaries_removed": _median([x["binaries_before"] - x["binaries_after"] for x in lp]),
                "median_lp_seconds": _median([x["seconds"] for x in lp])}
        if key == "bigm":
            base_gap = s["median_root_gap"]
        s["root_gap_bigm_over_this"] = (None if base_gap is None or not s["median_root_gap"]
                                        else round(base_gap / s["median_root_gap"], 3))
        out[key] = s
    return out


def _median(v):
    v = [x for x in v if x is not None]
    return float(np.median(v)) if v else None


def _num(v):
    return float(v) if v is not None and np.isfinite(v) else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="two push problems at H = 2, no random nets")
    ap.add_argument("--budget", type=float, default=1.0, help="bound_budget seconds per build (default 1)")
    ap.add_argument("--push-h2", type=int, default=8)
    ap.add_argument("--push-h5", type=int, default=8)
    ap.add_argument("--random-seeds", type=int, default=3)
    ap.add_argument("--random-configs", default="bigm,bigm+lp,partition+lp",
                    help="configurations for the random nets (all six cost ~6 min a seed)")
    ap.add_argument("--push-limit", type=float, default=10.0, help="CPU seconds per push solve (default 10)")
    ap.add_argument("--random-limit", type=float, default=60.0, help="CPU seconds per random-net solve (default 60)")
    ap.add_argument("--train-seconds", type=float, default=8.0)
    ap.add_argument("-o", "--output")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    n2, n5 = (2, 0) if args.quick else (args.push_h2, args.push_h5)
    B = args.budget
    model, ds, epochs = push_model(800 if args.quick else 2000, 2.0 if args.quick else args.train_seconds)
    problems, sb, ab = push_problems(ds, n2 + n5, seed=1)
    cases = []

    def push_build(prob, H):
        def build(f, b):
            y0, goal = prob
            prog = nn2mip.compile(model, horizon=H, state_dim=y0.size, action_dim=ab[0].size, state_bounds=sb,
                                  action_bounds=ab, initial=y0, formulation=f, bound_budget=b)
            prog.minimize_distance(goal, norm="l1")
            return prog, -1
        return build

    for k, prob in enumerate(problems):
        H = 2 if k < n2 else 5
        res = case(push_build(prob, H), B, args.push_limit)
        cases.append({"group": f"push_relu24_h{H}", "problem": k, "horizon": H, **res})
        print(json.dumps({"group": cases[-1]["group"], "problem": k,
                          **{c: (r["status"], r["cpu_s"], r["wall_s"], r["root_gap"])
                             for c, r in res["configs"].items()}}),
              flush=True)
    wanted = [c for c in args.random_configs.split(",") if c]
    for seed in range(0 if args.quick else args.random_seeds):
        def build(f, b, s=seed):
            prog = nn2mip.compile(random_net(s), input_bounds=(-1, 1), formulation=f, bound_budget=b)
            prog.model.objective = mip.maximize(prog.outputs[0] + 0)
            return prog, +1
        rows, sense = {}, +1
        for f, b in configs(B):
            if label(f, b) in wanted:
                rows[label(f, b)], sense = run_one(build, f, b, args.random_limit)
        proven = [r["objective"] for r in rows.values() if r["status"] == "optimal"]
        opt = max(proven) if proven else None
        for r in rows.values():
            r["root_gap"] = None if opt is None or r["root_bound"] is None else abs(opt - r["root_bound"]) / abs(opt)
        cases.append({"group": "random_4x32x32x1", "seed": seed, "optimum": opt, "optimum_proven": bool(proven),
                      "optima_agree": bool(proven) and max(proven) - min(proven) <= 1e-6 * max(1, abs(opt)),
                      "configs": rows})
        print(json.dumps({"group": "random", "seed": seed, **{c: (r["status"], r["cpu_s"], r["wall_s"]) for c, r in rows.items()}}),
              flush=True)
    groups = sorted({c["group"] for c in cases})
    report = {
        "bench": "bounds_per_step", "solver": "cbc", "bound_budget_s": B, "push_limit_s": args.push_limit,
        "random_limit_s": args.random_limit, "seconds": round(time.perf_counter() - t0, 1),
        "machine": {"python": platform.python_version(), "mip": mip.__version__, "cpus": os.cpu_count(),
                    "load": os.getloadavg()[0]},
        "push_model": {"hidden": [12, 12], "train_epochs": epochs, "transitions": ds.transitions},
        "summary": {g: summary(cases, g, args.push_limit if g.startswith("push") else args.random_limit)
                    for g in groups},
        "all_optima_agree": all(c.get("optima_agree", True) for c in cases),
        "cases": cases,
    }
    text = json.dumps(report, indent=1)
    print(json.dumps(report["summary"], indent=1))
    if args.output:
        from nn2mip.fileio import atomic_path

        with atomic_path(args.output, force=True) as tmp:
            tmp.write_text(text)


if __name__ == "__main__":
    main()
