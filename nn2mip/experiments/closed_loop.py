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

import torch

from nn2mip.control.costs import Cost
from nn2mip.experiments.plots import plot_vs_relus
from nn2mip.experiments.spectra import add_spectrum_arguments, closed_loop, make_env, spectrum_run, table
from nn2mip.fileio import atomic_path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_spectrum_arguments(ap)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--time-limit", type=float, default=1.0, help="seconds per re-plan, every planner")
    ap.add_argument("--solver-process", action="store_true", help="MIP solves in a child process")
    ap.add_argument("--quick", action="store_true", help="2 episodes x 3 steps, horizon 3, 0.1 s, <= 3 models")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    entries, task, out_json, out_png = spectrum_run(args, quick_models=3)
    if args.quick:
        args.episodes, args.steps, args.horizon, args.time_limit = 2, 3, 3, 0.1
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
