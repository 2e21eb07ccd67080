"""Open-loop planning across a spectrum of sparsified models (paper §4.2, Fig. 4b).

For each model of a spectrum directory, plan from the same initial states toward the same
goals with the MIP and with MPPI / CEM / gradient descent (same horizon, same per-plan time
budget) and compare the trajectory-optimisation cost *under the model*. Writes a JSON of
all rows and a PNG (cost vs number of ReLUs).

    python examples/open_loop.py runs/push/spectrum -o results/open_loop_push [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from nn2mip.control.costs import Cost
from nn2mip.experiments.plots import plot_vs_relus
from nn2mip.experiments.spectra import add_spectrum_arguments, make_env, open_loop, spectrum_run, table
from nn2mip.fileio import atomic_path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_spectrum_arguments(ap)
    ap.add_argument("--goals", type=int, default=10)
    ap.add_argument("--time-limit", type=float, default=2.0)
    ap.add_argument("--quick", action="store_true", help="3 goals, horizon 3, 0.1 s, at most 4 models")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    entries, task, out_json, out_png = spectrum_run(args, quick_models=4)
    if args.quick:
        args.goals, args.horizon, args.time_limit = 3, 3, 0.1
    if task is None:
        print("the spectrum's metadata names no task; pass --task", file=sys.stderr)
        return 2
    env = make_env(task)
    res = open_loop(entries, env, args.planners.split(","), horizon=args.horizon, goals=args.goals,
                    time_limit=args.time_limit, cost=Cost(args.norm), solver=args.solver, seed=args.seed)
    res.update(task=task, spectrum=str(args.spectrum))
    with atomic_path(out_json, force=args.force) as tmp:
        tmp.write_text(json.dumps(res, indent=1))
    plot_vs_relus(res["rows"], "objective", out_png, f"{args.norm} cost under the model",
                  f"open loop, {task}, H={args.horizon}, {args.time_limit:g} s", force=args.force)
    print(table(res["rows"], "objective"))
    print(f"wrote {out_json}, {out_png}")
    return 0
