"""Closed-loop MPC across a spectrum of sparsified models (paper §4.3, Fig. 5).

For each model of a spectrum directory and each planner (MIP, MPPI, CEM, GD at the same
per-step time budget), run MPC episodes in the simulator and record the final task error
(e.g. mean keypoint distance for pushing). Writes PREFIX.json (summaries and all episode
logs, saved after every model/planner pair) and PREFIX.png (final error vs ReLUs: the
sweet spot where a sparse-enough model meets an exact optimiser).

    python examples/closed_loop.py runs/push/spectrum -o results/closed_loop_push [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from nn2mip.control.costs import Cost
from nn2mip.control.experiments import closed_loop, load_spectrum, make_env, plot_vs_relus, table
from nn2mip.fileio import atomic_path, check_writable


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spectrum", help="spectrum directory (nn2mip sparsify -o DIR)")
    ap.add_argument("-o", "--output", required=True, help="output prefix: PREFIX.json and PREFIX.png")
    ap.add_argument("--task", help="task name (default: the spectrum's metadata)")
    ap.add_argument("--planners", default="mip,mppi,cem,gd")
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--time-limit", type=float, default=1.0, help="seconds per re-plan, every planner")
    ap.add_argument("--norm", choices=("l1", "linf", "l2sq"), default="l1")
    ap.add_argument("--max-relus", type=int, default=None, help="skip models with more ReLUs")
    ap.add_argument("--solver", default="cbc")
    ap.add_argument("--solver-process", action="store_true", help="MIP solves in a child process")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="2 episodes x 3 steps, horizon 3, 0.1 s, <= 3 models")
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
        args.episodes, args.steps, args.horizon, args.time_limit = 2, 3, 3, 0.1
        entries = entries[-3:]
    task = args.task or entries[0][2].get("task")
    if task is None:
        print("the spectrum's metadata names no task; pass --task", file=sys.stderr)
        return 2
    env = make_env(task)
    first = [True]

    def save(result):  # after every (model, planner): a crash keeps what was measured
        with atomic_path(out_json, force=args.force or not first[0]) as tmp:
            tmp.write_text(json.dumps({**result, "task": task, "spectrum": str(args.spectrum)}, indent=1))
        first[0] = False

    res = closed_loop(entries, env, args.planners.split(","), horizon=args.horizon, episodes=args.episodes,
                      steps=args.steps, time_limit=args.time_limit, cost=Cost(args.norm), solver=args.solver,
                      seed=args.seed, isolate=args.solver_process, on_result=save)
    plot_vs_relus(res["rows"], "distance_mean", out_png, "final distance to goal (mean)",
                  f"closed loop, {task}, H={args.horizon}, {args.time_limit:g} s/step", force=args.force)
    print("final distance (mean over episodes)")
    print(table(res["rows"], "distance_mean"))
    print("median seconds per re-plan")
    print(table(res["rows"], "step_seconds_median"))
    print(f"wrote {out_json}, {out_png}")
    return 0


if __name__ == "__main__":
    from nn2mip.errors import Nn2mipError

    try:
        sys.exit(main())
    except (Nn2mipError, FileExistsError, FileNotFoundError) as exc:
        print(f"{Path(__file__).name}: error: {exc}", file=sys.stderr)
        sys.exit(2)
