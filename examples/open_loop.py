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
from pathlib import Path

import torch

from nn2mip.control.costs import Cost
from nn2mip.control.experiments import load_spectrum, make_env, open_loop, plot_vs_relus, table
from nn2mip.fileio import atomic_path, check_writable


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spectrum", help="spectrum directory (nn2mip sparsify -o DIR)")
    ap.add_argument("-o", "--output", required=True, help="output prefix: PREFIX.json and PREFIX.png")
    ap.add_argument("--task", help="task name (default: the spectrum's metadata)")
    ap.add_argument("--planners", default="mip,mppi,cem,gd")
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--goals", type=int, default=10)
    ap.add_argument("--time-limit", type=float, default=2.0)
    ap.add_argument("--norm", choices=("l1", "linf", "l2sq"), default="l1")
    ap.add_argument("--max-relus", type=int, default=None, help="skip models with more ReLUs (MIP too slow)")
    ap.add_argument("--solver", default="cbc")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="3 goals, horizon 3, 0.1 s, at most 4 models")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out_json, out_png = f"{args.output}.json", f"{args.output}.png"
    check_writable(out_json, args.force)
    check_writable(out_png, args.force)
    entries = load_spectrum(args.spectrum)
    if args.max_relus is not None:
        entries = [e for e in entries if e[0] <= args.max_relus]
    if args.quick:
        args.goals, args.horizon, args.time_limit = 3, 3, 0.1
        entries = entries[-4:]  # the sparsest models: the ones a MIP can solve quickly
    task = args.task or entries[0][2].get("task")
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


if __name__ == "__main__":
    from nn2mip.errors import Nn2mipError

    try:
        sys.exit(main())
    except (Nn2mipError, FileExistsError, FileNotFoundError) as exc:
        print(f"{Path(__file__).name}: error: {exc}", file=sys.stderr)
        sys.exit(2)
