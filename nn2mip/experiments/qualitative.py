"""Qualitative closed-loop episodes (paper Fig. 5): one MIP-MPC episode per task, shown as frames.

Per task, one episode of the MIP planner on a sparsified model, rendered by the task's own
renderer (the goal drawn in: pushing and rope in green, sorting's goal discs in the colours'
tints), and a figure of the start, intermediate and final frames beside the distance to the
goal after every push:

* ``push_t``: the ``--push-relus`` model of ``RUN/spectrum`` (``examples/push_experiment.py``'s
  spectrum, default ``runs/push_exp``), that script's planner (MIP with its MPPI warm start) and
  push region (fitted to ``RUN/push_t.npz``), the start and goal of its closed-loop goal 0;
* ``rope``: the ``--rope-model`` of ``examples/rope_control.py``'s spectrum (cached under
  ``--work``/rope/quick, made there if missing), MIP with the rope push region;
* ``sorting``: the smallest model of ``examples/sorting_control.py``'s GNN spectrum (cached under
  ``--sorting-work``/default) on ``--sorting-objects`` (default 2 colours x 4 = 8 objects),
  that script's MIP (CBC without cuts, warm start) and action region, its episode-0 seed.

    python examples/qualitative.py --quick       # tiny models trained now, 2 pushes (a smoke run)
    python examples/qualitative.py               # the cached models, 10 pushes at 1 s (sorting 1.5 s)

Writes ``results/qualitative/<task>[_quick].png`` (frames + distance), ``.gif`` (every frame) and
``.json`` (settings, machine, per-step distance / seconds / solver status). A task whose JSON
exists is skipped (a rerun resumes); ``--force`` redoes it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from nn2mip.experiments.common import machine, say, write_json

TAG = "qualitative"
TASKS = ("push_t", "rope", "sorting")
# tiny stand-ins for the cached models (trained in seconds): the smoke run's chain
TINY_CHAIN = ["--quick", "--transitions", "400", "--hidden", "16,16", "--schedule", "8", "--epochs", "2",
              "--epochs-search", "1", "--epochs-per-round", "1"]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--quick", action="store_true",
                   help="tiny models trained now (400 transitions), 2 pushes of 0.3 s (a smoke run)")
    p.add_argument("--steps", type=int, help="pushes per episode (default 10; quick 2)")
    p.add_argument("--time-limit", type=float,
                   help="seconds per MIP re-plan (default 1.0, sorting 1.5 as in sorting_control.py; quick 0.3)")
    p.add_argument("--horizon", type=int, help="MPC horizon (default: push_t and rope 2, sorting 1)")
    p.add_argument("--panels", type=int, default=4, help="frames shown: start, intermediate ones, final")
    p.add_argument("--push-run", default="runs/push_exp", help="push_experiment.py's run folder (spectrum/, push_t.npz)")
    p.add_argument("--push-relus", type=int, default=24, help="ReLUs of the pushing model (its closed loop's model)")
    p.add_argument("--rope-model", type=int, default=4, help="rope spectrum index (default 4: 15 ReLUs)")
    p.add_argument("--sorting-objects", default="2x4", help="colours x objects per colour (default 2x4; quick 2x1)")
    p.add_argument("--sorting-work", default="runs/experiments/sorting", help="sorting_control.py's --work")
    p.add_argument("--work", default="runs/experiments", help="cached chains (rope; quick: every task)")
    p.add_argument("--solver-process", action="store_true", help="MIP solves in a child process (survives a CBC crash)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", default="results/qualitative")
    p.add_argument("--force", action="store_true", help="redo tasks whose results exist")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    args = p.parse_args(argv)
    args.steps = args.steps or (2 if args.quick else 10)
    if args.quick and args.sorting_objects == "2x4":
        args.sorting_objects = "2x1"
    return args


# ---------------------------------------------------------------------------------- per task
def _gym_chain(task, args, extra):
    """A ``TaskRun`` of ``examples/gym_closed_loop.py``'s chain with its options ``extra``, and that module."""
    from nn2mip.experiments.gym import closed_loop as gcl
    from nn2mip.experiments.tasks import TaskRun
    gargs = gcl.parse_args(["--tasks", task] + extra)
    stage = gargs.stage_dir or ("closed_loop_quick" if gargs.quick else "closed_loop_custom")
    run = TaskRun(gcl.config(task, gargs), Path(args.work) / task / stage, progress=args.progress, tag=TAG)
    return run, gcl


# sorting at 1 s: CBC found no incumbent on any of 10 steps with 8 objects (the plans were all
# the warm start's); sorting_control.py's 1.5 s gave the solver's plan on 77 % of its steps
TIME_LIMITS = {"push_t": 1.0, "rope": 1.0, "sorting": 1.5}


def time_limit(task, args) -> float:
    """The per-step seconds of ``task``: ``--time-limit``, else 0.3 (quick) or ``TIME_LIMITS``."""
    return args.time_limit or (0.3 if args.quick else TIME_LIMITS[task])


def push_t_case(args):
    """Pushing: push_experiment.py's model, planner and region (tiny chain with --quick)."""
    from nn2mip.control.factory import planner_setup
    from nn2mip.data import load_dataset
    from nn2mip.envs import make
    from nn2mip.experiments.push.config import Config
    from nn2mip.experiments.push.data import region_from_data
    from nn2mip.experiments.push.planners import build_planners
    from nn2mip.experiments.spectra import load_spectrum
    cfg = Config()
    cfg.horizon = args.horizon or cfg.horizon
    cfg.time_limit = time_limit("push_t", args)
    mip_opts = cfg.planner_options["mip"]
    mip_opts["warm_time"] = min(mip_opts.get("warm_time", 0.2), 0.2 * cfg.time_limit)  # the MIP keeps most of it
    env = make("push_t")
    if args.quick:
        run, _ = _gym_chain("push_t", args, TINY_CHAIN)
        ds, spec = run.data(), run.spectrum()
        relus, model = int(spec.relu_counts[-1]), spec.models[-1]
        meta, source = run.meta_of(model), str(run.root)
    else:
        ds = load_dataset(Path(args.push_run) / "push_t.npz")
        entries = {n: (m, meta) for n, m, meta in load_spectrum(Path(args.push_run) / "spectrum")}
        if args.push_relus not in entries:
            raise SystemExit(f"qualitative.py: no {args.push_relus}-ReLU model in {args.push_run}/spectrum "
                             f"(it has {sorted(entries)}); pass --push-relus")
        relus, (model, meta) = args.push_relus, entries[args.push_relus]
        source = str(Path(args.push_run) / "spectrum")
    region = region_from_data(ds, env, cfg.region_quantile, cfg.region_end_radius,
                                 getattr(cfg, "region_max_push", None))
    planner = build_planners(cfg, ("mip",), model, planner_setup(meta, env), region)["mip"]
    if args.solver_process:
        planner.isolate = True
    info = {"model": source, "relus": relus, "horizon": cfg.horizon, "region": region.describe(),
            "planner_options": mip_opts, "note": "green: the goal pose of the T; grey line: the last push"}
    return env, planner, 1000 + args.seed, info  # seed 1000 + k: push_experiment.py's goal k


def rope_case(args):
    """Rope: rope_control.py's spectrum and push region, MIP on one model."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.envs import make
    from nn2mip.experiments.gym import rope as rc
    run, gcl = _gym_chain("rope", args, TINY_CHAIN if args.quick else rc.ROPE)
    spec = run.spectrum()
    i = min(args.rope_model, len(spec.models) - 1) if args.quick else args.rope_model
    if not 0 <= i < len(spec.models):
        raise SystemExit(f"qualitative.py: --rope-model {i}: the rope spectrum has models 0..{len(spec.models) - 1} "
                         f"with ReLUs {list(spec.relu_counts)}")
    model = spec.models[i]
    d = gcl.DEFAULTS["rope"]
    region = gcl.push_region("rope", run.data(), d["region_quantile"])
    env = make("rope")
    horizon = args.horizon or d["horizon"]
    planner = make_planner("mip", model, planner_setup(run.meta_of(model), env, margin=d["margin"]), horizon=horizon,
                           time_limit=time_limit("rope", args), cost=Cost("l1"), seed=args.seed, action_region=region,
                           isolate=args.solver_process)
    info = {"model": str(run.root), "model_index": i, "relus": int(spec.relu_counts[i]), "horizon": horizon,
            "region": region.describe(), "note": "green: the goal keypoints; grey line: the last push"}
    return env, planner, args.seed, info


def sorting_case(args):
    """Sorting: sorting_control.py's GNN (the spectrum's smallest), MIP and region on N objects."""
    from nn2mip.envs.sorting import SortingEnv
    from nn2mip.experiments.sorting import control as sc
    from nn2mip.experiments.sorting.run import SortingRun
    nc, npc = (int(x) for x in args.sorting_objects.split("x"))
    n = nc * npc
    sargs = sc.parse_args((["--quick", "--transitions", "400", "--width", "8", "--schedule", "8"] if args.quick
                           else []) + ["--time-limit", str(time_limit("sorting", args)), "--horizon", str(args.horizon or 1),
                                       "--planners", "mip", "--seed", str(args.seed)])
    cfg = sc.config_of(sargs)
    root = Path(args.work if args.quick else args.sorting_work) / ("sorting" if args.quick else "") / sc.scale_of(sargs)
    run = SortingRun(cfg, root, progress=args.progress)
    cl = sc.control_settings(sargs)
    spec = run.spectrum()
    model = spec.models[-1].float().eval()
    region = sc.region_of(run, cl["region_quantile"])
    planner = sc.make_planners(model, n, run, cl, region)["mip"]
    if args.solver_process:
        planner.isolate = True
    info = {"model": str(run.root), "relus": int(spec.relu_counts[-1]), "budget": spec.budgets[-1],
            "horizon": cl["horizon"], "objects": [nc, npc], "mip": cl["mip"],
            "region": None if region is None else region.describe(),
            "note": "tinted discs: each colour's goal region; grey line: the last push"}
    env = SortingEnv(n_colors=nc, n_per_color=npc)
    return env, planner, args.seed + 1000 * n, info  # sorting_control.py's seed of episode 0


CASES = {"push_t": push_t_case, "rope": rope_case, "sorting": sorting_case}


# ---------------------------------------------------------------------------------- the episode
def run_task(task, args) -> dict | None:
    from nn2mip.control.mpc import run_episode
    from nn2mip.control.plot import plot_frames, save_gif

    out = Path(args.results)
    stem = f"{task}_quick" if args.quick else task
    js = out / f"{stem}.json"
    if js.exists() and not args.force:
        say(TAG, f"{task}: {js} exists, skipped (--force redoes it)")
        return None
    t0 = time.perf_counter()
    env, planner, seed, info = CASES[task](args)
    build = time.perf_counter() - t0
    frames: list = []
    limit = time_limit(task, args)
    say(TAG, f"{task}: one MIP episode, {args.steps} pushes at {limit:g} s, model {info['relus']} ReLUs")
    ep = run_episode(env, planner, steps=args.steps, seed=seed, frames=frames)
    dist = [ep["initial_metrics"]["distance"]] + [r.get("distance") for r in ep["steps"]]
    # whose plan was applied: CBC's incumbent, or the warm start when CBC had none better in time
    src = [r.get("plan_source") for r in ep["steps"] if r.get("replanned")]
    solver = sum(s_ == "solver" for s_ in src)
    title = (f"{task}: MIP-MPC on a {info['relus']}-ReLU model, horizon {info['horizon']}, {limit:g} s/push "
             f"(solver's plan on {solver}/{len(src)} pushes); distance {dist[0]:.3g} -> {dist[-1]:.3g}"
             + (", success" if ep["metrics"].get("success") else ""))
    shown = plot_frames(frames, out / f"{stem}.png", distances=dist, panels=args.panels, title=title,
                        note=info.pop("note"), force=True)
    save_gif(frames, out / f"{stem}.gif", fps=2, force=True)
    keep = ("t", "action", "seconds", "status", "gap", "plan_source", "binaries", "distance", "fallback", "error")
    result = {"task": task, "quick": args.quick, "machine": machine(),
              "machine_note": "2 shared CPU cores (4-5 engineers' jobs at once), torch 1 thread, CBC",
              "settings": {"steps": args.steps, "time_limit": limit, "seed": seed, "panels": args.panels,
                           "planner": "mip", **info},
              "shown_frames": shown, "initial": ep["initial_metrics"], "final": ep["metrics"],
              "distances": dist, "fallbacks": ep["fallbacks"], "errors": ep["errors"],
              "solver_plan_fraction": solver / len(src) if src else None,
              "step_seconds_median": float(np.median([r["seconds"] for r in ep["steps"] if "seconds" in r])),
              "build_seconds": build, "episode_seconds": ep["seconds"],
              "steps": [{k: r[k] for k in keep if r.get(k) is not None} for r in ep["steps"]]}
    write_json(js, result)
    say(TAG, f"{task}: distance {dist[0]:.3g} -> {dist[-1]:.3g} in {len(ep['steps'])} pushes "
             f"({result['step_seconds_median']:.2f} s/push, {ep['fallbacks']} fallbacks) -> {out / stem}.png/.gif/.json")
    return result


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    bad = [t for t in tasks if t not in CASES]
    if bad:
        raise SystemExit(f"qualitative.py: unknown task(s) {', '.join(bad)}; choose from {', '.join(TASKS)}")
    for task in tasks:
        run_task(task, args)
    return 0
