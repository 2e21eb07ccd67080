"""MPC MIPs from task-trained models: solver x formulation x bounds, over the horizon.

Every cell solves the same fixed problems (a dataset state to reach another dataset state, L1
cost, the model unrolled over H from the first state); per problem and configuration it
records the root bound (the LP relaxation of the model as the solver receives it: big-M's, or
after a formulation's root cuts), the final status, gap and proven bound, and the time to a
proven optimum under ``--cap``. Per cell: % proven optimal within 1 s and within 10 s, median
time to optimality, median root gap ``|optimum - root| / |optimum|`` (the optimum: the best
proven objective of any configuration on that problem). Every configuration on one problem
must agree on the optimum where two prove one: ``disagreements`` counts the exceptions.

Models (trained here in seconds, as bench/formulations.py does): ``push24`` (push_t,
DynamicsMLP hidden 12,12), ``push15`` (hidden 8,7), ``cartpole16`` (CartPole-v1, hidden 8,8,
discrete actions), ``sort3`` (the sorting GNN with 8 ReLUs, lowered for N = 3 objects, trained
in about a minute by the sorting experiments' chain, ``bench/sorting_task.py``: start scenes are
seeded resets, the goal every object at its colour's goal centre, and every push is held to the
sorting action region, one selector binary per object and step). Bounds: ``symbolic`` (the
default per-step pipeline) and ``lp`` (the default plus LP-based tightening, ``LpBounds``, on
every step's graph).

    python bench/solve.py -o runs/solve.json --plot results/solve/solve.png     # the full grid: hours
    python bench/solve.py --models push24 --horizons 1,2,5 --problems 5 --cap 10 -o runs/solve_small.json
    python bench/solve.py --models sort3 --horizons 1,2,3,5,8 --problems 20 --cap 10 --solvers cbc
    python bench/solve.py --quick                                               # a one-minute smoke run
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

MODELS = {"push24": ("push_t", (12, 12)), "push15": ("push_t", (8, 7)), "cartpole16": ("cartpole", (8, 8))}
SORTING_MODELS = {"sort3": 3}  # name -> objects the sorting GNN is lowered for


def train(task: str, hidden, transitions: int, seconds: float, seed: int = 0):
    """A DynamicsMLP fitted to random ``task`` data for about ``seconds``; with its dataset."""
    from nn2mip.envs.collect import collect
    from nn2mip.train import train_dynamics

    ds = collect(task, transitions=transitions, seed=seed, progress=False)
    t0 = time.perf_counter()
    train_dynamics(ds, hidden=hidden, epochs=1, rollout=2, progress=False, seed=seed)
    epochs = max(1, int(seconds / max(time.perf_counter() - t0, 1e-3)))
    model, _ = train_dynamics(ds, hidden=hidden, epochs=epochs, rollout=2, progress=False, seed=seed)
    return model.double().eval(), ds


def problems(ds, count: int, seed: int):
    """``count`` (start, goal) pairs of dataset states, and the state/action boxes (10 % margin)."""
    rng = np.random.default_rng(seed)
    obs = ds.obs.reshape(-1, ds.obs.shape[-1])
    acts = ds.actions.reshape(-1, ds.actions.shape[-1])
    picks = rng.choice(obs.shape[0], size=(count, 2), replace=False)
    lo, hi = obs.min(0), obs.max(0)
    m = 0.1 * (hi - lo)
    return [(obs[i], obs[j]) for i, j in picks], (lo - m, hi + m), (acts.min(0), acts.max(0))


def step_passes_for(bounds: str):
    from nn2mip.passes import LpBounds, step_passes

    if bounds == "symbolic":
        return None
    if bounds == "lp":
        return [*step_passes(), LpBounds()]
    raise SystemExit(f"unknown bounds setting {bounds!r}; choose symbolic or lp")


def build(model, problem, H, boxes, formulation, bounds, action_values, lower_options=None, region=None):
    """The problem's MIP; ``lower_options`` go to ``nn2mip.compile`` (the GNN's ``n_objects``),
    ``region`` (a sorting action region) adds its rows (``sorting_task.add_region``)."""
    import nn2mip

    y0, goal = problem
    sb, ab = boxes
    c0 = time.perf_counter()
    prog = nn2mip.compile(model, horizon=H, state_dim=y0.size, action_dim=ab[0].size, state_bounds=sb,
                          action_bounds=ab, action_values=action_values, initial=y0, formulation=formulation,
                          step_passes=step_passes_for(bounds), **(lower_options or {}))
    prog.minimize_distance(goal, norm="l1")
    if region is not None:
        from sorting_task import add_region

        add_region(prog, region, y0)
    return prog, time.perf_counter() - c0


def root_bound(prog, time_limit: float) -> float | None:
    """The LP relaxation the solver starts from: after the formulation's root cuts, if any."""
    if prog.formulation.keeps_rows:
        rep = prog.strengthen(time_limit)
        if rep is not None and rep.root_bound is not None:
            return float(rep.root_bound)
    with _quiet_stdout():  # CBC's copy logs its LP to file descriptor 1
        m = prog.model.copy()
        m.verbose = 0
        m.optimize(relax=True)
    return float(m.objective_value) if m.objective_value is not None else None


class _quiet_stdout:
    def __enter__(self):
        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)

    def __exit__(self, *exc):
        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)


def solve_one(prog, solver: str, cap: float, threads: int | None = None) -> dict:
    c0, t0 = time.process_time(), time.perf_counter()
    sol = prog.solve(solver=solver, time_limit=cap, threads=threads)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    fin = lambda v: float(v) if v is not None and np.isfinite(v) else None  # noqa: E731
    return {"status": sol.status, "objective": fin(sol.objective), "bound": fin(sol.best_bound),
            "gap": fin(sol.gap), "bound_source": getattr(sol, "bound_source", None),
            "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "binaries": prog.stats["binaries"]}


def cell_summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "optimal"]
    gaps = [r["root_gap"] for r in rows if r.get("root_gap") is not None]
    times = sorted(r["wall_s"] for r in ok)
    n = max(len(rows), 1)
    return {"problems": len(rows), "proven_within_1s": sum(r["wall_s"] <= 1 for r in ok) / n,
            "proven_within_10s": sum(r["wall_s"] <= 10 for r in ok) / n, "proven": len(ok) / n,
            "median_time_to_optimal_s": float(np.median(times)) if len(ok) == len(rows) and rows else None,
            "median_root_gap": float(np.median(gaps)) if gaps else None,
            "median_final_gap": float(np.median([r["gap"] for r in rows if r["gap"] is not None]))
            if any(r["gap"] is not None for r in rows) else None,
            "median_binaries": float(np.median([r["binaries"] for r in rows])) if rows else None}


def run(args) -> dict:
    from nn2mip.formulations import FORMULATIONS

    forms = list(FORMULATIONS) if args.formulations == "all" else args.formulations.split(",")
    result = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]},
              "settings": {k: v for k, v in vars(args).items() if k not in ("output", "plot")}, "models": {},
              "cells": [], "problems": []}
    for name in args.models.split(","):
        lower, region, values = None, None, None
        if name in SORTING_MODELS:
            from sorting_task import sorting_task

            st = sorting_task(SORTING_MODELS[name], args.problems, quick=args.quick)
            model, probs, sb, ab = st.model, st.problems, st.state_bounds, st.action_bounds
            lower, region = {"n_objects": st.n_objects}, st.region
            result["models"][name] = {"task": "sorting", "relus": st.relus, "n_objects": st.n_objects, **st.info}
        elif name in MODELS:
            task, hidden = MODELS[name]
            model, ds = train(task, hidden, args.transitions, args.train_seconds)
            probs, sb, ab = problems(ds, args.problems, 0)
            if task == "cartpole":
                values, ab = [0.0, 1.0], (np.zeros(1), np.ones(1))
            result["models"][name] = {"task": task, "hidden": list(hidden), "relus": int(sum(hidden))}
        else:
            raise SystemExit(f"unknown model {name!r}; choose from {', '.join([*MODELS, *SORTING_MODELS])}")
        for H in [int(h) for h in args.horizons.split(",")]:
            cells: dict = {}
            for k, problem in enumerate(probs):
                recs = []
                for f in forms:
                    for b in args.bounds.split(","):
                        for s in args.solvers.split(","):
                            try:
                                prog, compile_s = build(model, problem, H, (sb, ab), f, b, values, lower, region)
                                root = root_bound(prog, min(args.cap, 5.0))
                                rec = {**solve_one(prog, s, args.cap, args.threads), "root": root, "compile_s": round(compile_s, 3)}
                            except Exception as exc:  # a refusal (e.g. a formulation a solver lacks) is a row
                                rec = {"status": "error", "objective": None, "bound": None, "gap": None,
                                       "wall_s": None, "binaries": None, "root": None,
                                       "error": f"{type(exc).__name__}: {exc}"}
                            recs.append(({"formulation": f, "bounds": b, "solver": s}, rec))
                proven = [r["objective"] for _, r in recs if r["status"] == "optimal" and r["objective"] is not None]
                opt = min(proven) if proven else None
                dis = sum(abs(p - opt) > 1e-5 * max(1.0, abs(opt)) for p in proven) if proven else 0
                result["problems"].append({"model": name, "horizon": H, "problem": k, "optimum": opt,
                                           "disagreements": int(dis)})
                for key, r in recs:
                    r["root_gap"] = (abs(opt - r["root"]) / max(abs(opt), 1e-9)
                                     if opt is not None and r.get("root") is not None else None)
                    cells.setdefault(tuple(key.values()), []).append(r)
            for (f, b, s), rows in cells.items():
                rows_ok = [r for r in rows if r["status"] != "error"]
                cell = {"model": name, "horizon": H, "formulation": f, "bounds": b, "solver": s,
                        "errors": [r["error"] for r in rows if r["status"] == "error"][:2],
                        **cell_summary(rows_ok), "rows": rows}
                result["cells"].append(cell)
                print(f"{name} H={H} {f:>9} {b:>8} {s:>5}: proven {cell['proven']:.0%} "
                      f"(1 s {cell['proven_within_1s']:.0%}, 10 s {cell['proven_within_10s']:.0%}), "
                      f"root gap {cell['median_root_gap']}, median t* {cell['median_time_to_optimal_s']}",
                      file=sys.stderr, flush=True)
    return result


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    models = list(result["models"])
    fig, axes = plt.subplots(1, len(models), figsize=(5 * len(models), 3.8), squeeze=False)
    for ax, name in zip(axes[0], models):
        configs = sorted({(c["formulation"], c["bounds"], c["solver"]) for c in result["cells"] if c["model"] == name})
        for conf in configs:
            cs = sorted((c for c in result["cells"] if c["model"] == name
                         and (c["formulation"], c["bounds"], c["solver"]) == conf), key=lambda c: c["horizon"])
            if cs and "proven_within_10s" in cs[0]:
                ax.plot([c["horizon"] for c in cs], [100 * c["proven_within_10s"] for c in cs], "o-",
                        label="/".join(conf))
        ax.set_xlabel("horizon H")
        ax.set_ylabel("% proven optimal within 10 s")
        ax.set_title(f"{name} ({result['models'][name]['relus']} ReLUs)")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=6)
    save_figure(fig, path)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", help="of push24, push15, cartpole16, sort3 (default: the first three; --quick: push24)")
    ap.add_argument("--horizons", default="1,2,3,5,8")
    ap.add_argument("--problems", type=int, default=20)
    ap.add_argument("--solvers", default="cbc,highs")
    ap.add_argument("--formulations", default="all", help="'all' (every registered formulation) or a list")
    ap.add_argument("--bounds", default="symbolic,lp")
    ap.add_argument("--cap", type=float, default=60.0, help="seconds per solve")
    ap.add_argument("--threads", type=int, default=1, help="solver threads (default 1: the machine is shared)")
    ap.add_argument("--transitions", type=int, default=3000)
    ap.add_argument("--train-seconds", type=float, default=20.0)
    ap.add_argument("--quick", action="store_true", help="H in {1, 2}, 2 problems, CBC, 5 s cap, a small model "
                                                         "(push24 unless --models names others)")
    ap.add_argument("-o", "--output")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    if args.quick:
        args.models = args.models or "push24"
        args.horizons, args.problems, args.solvers, args.cap = "1,2", 2, "cbc", 5.0
        args.train_seconds, args.transitions = 3.0, 1000
    args.models = args.models or "push24,push15,cartpole16"
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    result = run(args)
    result["seconds"] = round(time.perf_counter() - t0, 1)
    if args.output:
        from nn2mip.fileio import atomic_path

        with atomic_path(Path(args.output), force=True) as tmp:
            Path(tmp).write_text(json.dumps(result, indent=1))
    if args.plot:
        plot(result, Path(args.plot))
    print(json.dumps({"settings": result["settings"], "seconds": result["seconds"],
                      "disagreements": sum(p["disagreements"] for p in result["problems"]),
                      "cells": [{k: v for k, v in c.items() if k != "rows"} for c in result["cells"]]}, indent=1))
    return result


if __name__ == "__main__":
    main()
