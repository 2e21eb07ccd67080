"""Object sorting (reference §4, Fig. 5): one GNN trained on 2 objects, MIP-MPC vs MPPI on 2-8 objects.

Stages (each cached under ``--work``; a rerun resumes, finished episodes are not rerun):

1. random pushes with 2 objects; a gated InteractionGNN trained on them and sparsified in
   rounds (``nn2mip.experiments.sorting.run.SortingRun``; with ``--pruning`` also L1 channel
   pruning from the same full model);
2. prediction error of every spectrum model vs its ReLUs on N = 2, 3, 4, 6, 8 objects
   (the numbers of objects the environment's variations have) -> ``prediction[_scale].json/png``;
3. closed loop on the paper's six variations (colours x objects per colour = 2x1, 3x1, 2x2,
   3x2, 2x3, 2x4), the same model for all: MIP-MPC vs MPPI at the same per-step wall clock,
   on the same seeds, both restricted to the same action trust region
   (:class:`~nn2mip.control.sorting_region.SortingRegion`: every push goes at one of the
   objects, as in the data), cost the sum over objects of the L1 distance to the colour's
   goal -> ``control[_scale].json/png``. Per variation the paired comparison of the final
   distances on the same starts (:func:`paired_comparison`: MIP closer in k of n, mean and
   s.e.m. of the difference, sign test) and, per push, the model check (:func:`model_check`:
   the cost the model predicted for the push the planner chose vs the simulator's).

    python examples/sorting_control.py --quick     # a smoke run (< 1 min)
    python examples/sorting_control.py             # default sizes (see --help; about an hour on 2 cores)

Success: every object's centre inside its colour's goal disc (``SortingEnv.metrics``).

Planner settings, and why (measured on this machine, 2 shared cores):

* the model is the spectrum's smallest (8 ReLUs): the sparsifier turned every edge-MLP unit
  into an identity or zero, so the binaries grow with N (pusher + node instances), not N^2;
* horizon 1, 1.5 s per step for every planner; the MIP's CBC runs with ``cuts=0``: with the
  default cut level, 36-136 binaries (N = 4-8) gave no incumbent or a poor one within ~1 s
  (the MIP then returned its small-MPPI warm start), while without cuts N = 4 solved to
  proven optimality in 0.6-0.8 s;
* horizon 2 at 1.5 s (``results/sorting/relu8_h2_20episodes``) is worse for both planners: for N >= 3 CBC
  beat its small-MPPI warm start on 21, 17, 1, 0, 0 % of steps (N = 3, 4, 6, 6, 8), so the
  "MIP" was mostly that warm start, with less time than the full MPPI;
* the action trust region (:class:`~nn2mip.control.sorting_region.SortingRegion`) for both:
  without it the optimisers choose pushes the model mispredicts (the gap between the model's
  and the simulator's cost grows, and MPPI's pushes often miss every object);
* the MIP planner runs in a worker process (``--solver-process``, the default; as in
  ``nn2mip control``): CBC crashed now and then in long runs (SIGSEGV in RINS, SIGABRT in
  malloc, once a hang at 0 % CPU), and one crash killed a whole run; now it costs one step
  (the error is logged, the shifted plan applied, a fresh worker built, which takes seconds).
  ``--no-solver-process`` plans in-process; both solve the same MIPs, so the results file
  resumes under either;
* MPPI: 256 samples per round, noise 0.2 of the box, as many rounds as fit in the step (the
  best of noise 0.05/0.1/0.2/0.3 x 256/1000 samples on the model cost at 4 states, N = 4, 8).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from nn2mip.experiments.sorting.episodes import compact_episode, summarize
from nn2mip.experiments.sorting.planners import (
    Recording,
    make_planners,
    model_check,
    position_bounds,
    region_of,
)
from nn2mip.experiments.sorting.plots import plot_control, plot_prediction
from nn2mip.experiments.sorting.run import VARIATIONS, SortingConfig, SortingRun
from nn2mip.experiments.stats import paired_comparison

TAG = "sorting"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny data, model and episodes (a smoke run)")
    p.add_argument("--transitions", type=int, help="training transitions, 2 objects (default 60,000; quick 2,000)")
    p.add_argument("--width", type=int, help="hidden units per GNN layer (default 64 = 512 ReLUs; quick 16)")
    p.add_argument("--schedule", help="ReLU budgets of the rounds (default 64,32,16,8; quick 16,8)")
    p.add_argument("--epochs", type=int, help="epochs of the full model (default 30; quick 4)")
    p.add_argument("--epochs-search", type=int, help="gate-search epochs (default 10; quick 2)")
    p.add_argument("--epochs-per-round", type=int, help="epochs per round (default 10; quick 2)")
    p.add_argument("--model-relus", type=int, help="the spectrum model used in closed loop: the one made for "
                                                   "this budget (default the smallest budget)")
    p.add_argument("--variations", help="closed-loop variations, e.g. 2x1,3x2 (default all six)")
    p.add_argument("--episodes", type=int, help="episodes per variation and planner (default 10; quick 1); a rerun "
                                                "with more adds episodes to the results")
    p.add_argument("--steps-per-object", type=float, help="pushes per episode per object (default 2; quick 1)")
    p.add_argument("--horizon", type=int, help="MPC horizon (default 1; quick 1)")
    p.add_argument("--time-limit", type=float, help="seconds per step, every planner (default 1.5; quick 0.3)")
    p.add_argument("--planners", default="mip,mppi", help="planners compared (default mip,mppi)")
    p.add_argument("--mppi-samples", type=int, default=256, help="MPPI samples per round (default 256)")
    p.add_argument("--mppi-noise", type=float, default=0.2,
                   help="MPPI noise, fraction of the box (default 0.2: the best of 0.05/0.1/0.2/0.3 x 256/1000 "
                        "samples on the model cost of 4 states with 4 and 8 objects)")
    p.add_argument("--mip-warm-start", default="mppi", choices=("mppi", "shift"),
                   help="MIP warm start: a small MPPI run plus the shifted plan (default), or the shifted plan")
    p.add_argument("--mip-cuts", type=int, default=0, help="CBC cut level for the MIP (-1 automatic; default 0: "
                                                           "no cuts, better incumbents in short time limits)")
    p.add_argument("--region-quantile", type=float, default=0.95, help="trust region quantile of the data's pushes")
    p.add_argument("--no-region", dest="region", action="store_false", help="no action trust region")
    p.add_argument("--solver-process", action=argparse.BooleanOptionalAction, default=True,
                   help="run the MIP planner in a worker process (default on, as in `nn2mip control`): a CBC "
                        "crash or hang costs one step (logged, the shifted plan is applied, a fresh worker starts), "
                        "not the run. Not a setting of the results: a rerun with either resumes the same file")
    p.add_argument("--pruning", action="store_true", help="also L1-prune the GNN and evaluate it")
    p.add_argument("--no-control", dest="control", action="store_false", help="stop after the prediction stage")
    p.add_argument("--no-prediction", dest="prediction", action="store_false",
                   help="skip the prediction stage (closed loop only, e.g. another control protocol in its own "
                        "--results folder beside the default one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", default="results/sorting", help="results folder (default results/sorting)")
    p.add_argument("--work", default="runs/experiments/sorting", help="cache of data and models")
    p.add_argument("--force", action="store_true", help="recompute cached stages and finished episodes")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    return p.parse_args(argv)


def config_of(args) -> SortingConfig:
    over = dict(transitions=args.transitions, width=args.width, epochs=args.epochs, epochs_search=args.epochs_search,
                epochs_per_round=args.epochs_per_round, seed=args.seed,
                schedule=None if args.schedule is None else tuple(int(s) for s in args.schedule.split(",")))
    if args.quick:
        return SortingConfig.quick(**over)
    return SortingConfig(**{k: v for k, v in over.items() if v is not None})


def control_settings(args) -> dict:
    q = args.quick
    var = VARIATIONS if not args.variations else [tuple(int(x) for x in v.split("x"))
                                                  for v in args.variations.split(",")]
    return {"variations": [list(v) for v in var], "episodes": args.episodes or (1 if q else 10),
            "steps_per_object": args.steps_per_object or (1.0 if q else 2.0),
            "horizon": args.horizon or 1, "time_limit": args.time_limit or (0.3 if q else 1.5),
            "planners": [p.strip() for p in args.planners.split(",") if p.strip()],
            "mppi": {"samples": args.mppi_samples, "noise": args.mppi_noise},
            "mip": {"warm_start": args.mip_warm_start, "cuts": args.mip_cuts},
            "region_quantile": args.region_quantile if args.region else None, "cost": "l1",
            "model_relus": args.model_relus, "seed": args.seed}


def scale_of(args) -> str:
    if args.quick:
        return "quick"
    sizes = ("transitions", "width", "schedule", "epochs", "epochs_search", "epochs_per_round")
    return "custom" if any(getattr(args, k) is not None for k in sizes) else "default"


def prediction_stage(run: SortingRun, res, with_pruning: bool) -> None:
    """Errors of every spectrum model (ours, and L1 pruning with ``with_pruning``) on N = 2..8."""
    methods = {"ours": run.spectrum}
    if with_pruning:
        methods["l1_prune"] = run.pruned
    for method, get in methods.items():
        spec = get()
        for i, relus in enumerate(spec.relu_counts):
            name = f"prediction/{method}/{'full' if i == 0 else f'relu{spec.budgets[i]}'}"
            if res.done(name) and res.get(name).get("source") == spec.meta["cache"]:
                continue
            e = run.errors(spec.models[i])
            res.put(name, {"method": method, "budget": spec.budgets[i], "relu_count": relus,
                           "val_loss": spec.val_errors[i], "source": spec.meta["cache"], "by_objects": e})
            print(f"[{TAG}] {name}: {relus} ReLUs, one-step error per object " +
                  ", ".join(f"N={n} {v['step1_mean']:.1f}" for n, v in e.items()), flush=True)
    if res.data.get("binaries", {}).get("source") != run.spectrum().meta["cache"]:
        from nn2mip.frontends.gnn import binaries_table, format_binaries_table

        spec = run.spectrum()
        lo, hi = position_bounds(run)
        rows = binaries_table([m.double() for m in spec.models], ns=(2, 3, 4, 6, 8), pos_bounds=(lo, hi))
        for m in spec.models:
            m.float()
        print(f"[{TAG}] MIP binaries of one step, every position and push point in the data's box:\n"
              + format_binaries_table(rows), flush=True)
        res.set("binaries", {"source": spec.meta["cache"], "pos_bounds": [lo, hi], "rows": rows,
                             "what": "binaries of one lowered step (no action trust region, every position and "
                                     "push point anywhere in the data's position box), ours' spectrum"})


def control_stage(run: SortingRun, res, cl: dict, progress: bool = True, solver_process: bool = False) -> None:
    """Episodes of every planner on every variation, interleaved; each saved as it finishes.

    ``solver_process``: the MIP planner runs in a worker process (:func:`make_planners`)."""
    from nn2mip.control.mpc import run_episode
    from nn2mip.envs.sorting import SortingEnv

    spec = run.spectrum()
    budget = cl["model_relus"] or spec.budgets[-1]
    if budget not in spec.budgets:
        raise SystemExit(f"--model-relus {budget}: the spectrum has budgets {spec.budgets}")
    model = spec.models[spec.budgets.index(budget)].float().eval()
    region = region_of(run, cl["region_quantile"])
    res.set("control_model", {"budget": budget, "relu_count": spec.relu_counts[spec.budgets.index(budget)],
                              "source": spec.meta["cache"], "region": None if region is None else region.describe()})
    for nc, npc in cl["variations"]:
        var = f"{nc}x{npc}"
        n = nc * npc
        steps = max(1, int(round(cl["steps_per_object"] * n)))
        todo = [(k, p) for k in range(cl["episodes"]) for p in cl["planners"]
                if not res.done(f"control/{var}/{p}/{k}")]
        if todo:
            env = Recording(SortingEnv(n_colors=nc, n_per_color=npc))
            t0 = time.perf_counter()
            planners = make_planners(model, n, run, cl, region, solver_process=solver_process)
            build = time.perf_counter() - t0
            try:
                for k, p in todo:  # episode k of every planner before k + 1: load hits them alike
                    restarts = getattr(planners[p], "restarts", None)
                    ep = run_episode(env, planners[p], steps=steps, seed=cl["seed"] + 1000 * n + k)
                    acts = [r["action"] for r in ep["steps"]]
                    for r, m in zip(ep["steps"], model_check(model, env.observations, acts, ep["goal"])):
                        r.update(m)
                    c = compact_episode(ep)
                    c["planner_build_seconds"] = build
                    if restarts is not None:  # an isolated planner: how often its worker died this episode
                        c["solver_process"] = {"worker_deaths": planners[p].restarts - restarts}
                    res.put(f"control/{var}/{p}/{k}", c)
                    print(f"[{TAG}] {var} {p} episode {k}: distance {c['initial']['distance']:.0f} -> "
                          f"{c['final']['distance']:.0f}, success {c['final']['success']}, "
                          f"{np.median([s.get('seconds', 0) for s in c['steps']]):.2f} s/step"
                          + (f", {c['errors']} planner errors" if c["errors"] else ""), flush=True)
            finally:
                for pl in planners.values():
                    if hasattr(pl, "close"):
                        pl.close()
        summ = {p: summarize([res.get(f"control/{var}/{p}/{k}") for k in range(cl["episodes"])])
                for p in cl["planners"]}
        paired = {}
        if {"mip", "mppi"} <= set(cl["planners"]):  # the same seeds: episode k starts alike for both
            d = [(res.get(f"control/{var}/mip/{k}")["final"]["distance"],
                  res.get(f"control/{var}/mppi/{k}")["final"]["distance"]) for k in range(cl["episodes"])]
            paired = paired_comparison([a for a, _ in d], [b for _, b in d])
        res.set("control_summary", {**res.data.get("control_summary", {}),
                                    var: {"n_objects": n, "steps": steps, **summ, **paired}})


def main(argv=None) -> int:
    from nn2mip.experiments.common import ResultsFile

    args = parse_args(argv)
    torch.set_num_threads(1)  # the machine is shared; the models are small
    cfg = config_of(args)
    scale = scale_of(args)
    suffix = "" if scale == "default" else f"_{scale}"
    run = SortingRun(cfg, Path(args.work) / scale, force=args.force, progress=args.progress)
    out = Path(args.results)
    if args.prediction:
        pred = ResultsFile(out / f"prediction{suffix}.json", {"scale": scale, "config": cfg.to_dict()},
                           force=args.force)
        pred.set("what", "mean per-object position error (workspace units, 500 = the workspace side) after 1 and "
                         f"{cfg.horizon} steps on held-out random-push episodes with N objects, of GNNs trained on "
                         "2 objects and sparsified (ours) or L1-pruned, vs the ReLUs of the shared weights")
        prediction_stage(run, pred, args.pruning)
        plot_prediction(pred.data, out / f"prediction{suffix}.png")
    if args.control:
        cl = control_settings(args)
        # the episodes and variations are not settings of the results: a rerun with more adds to them
        # (nor is --solver-process, which is not in cl: the same solves, in another process)
        same = {k: v for k, v in cl.items() if k not in ("episodes", "variations")}
        res = ResultsFile(out / f"control{suffix}.json", {"scale": scale, "config": cfg.to_dict(), "control": same},
                          force=args.force)
        res.set("episodes_summarized", cl["episodes"])
        res.set("what", "closed-loop sorting: final sum over objects of the distance to the colour's goal centre "
                        "and success (all objects inside their goal disc), MIP-MPC vs MPPI at the same per-step "
                        "time limit, same seeds, same action trust region, same model for all variations")
        res.set("machine_note", "2 CPU cores shared with other jobs (load varies); torch 1 thread")
        res.set("scale", f"{scale}: {cl['episodes']} episodes per variation and planner (seeds "
                         f"{cl['seed']}+1000 N+k), {cl['steps_per_object']:g} pushes per object, horizon "
                         f"{cl['horizon']}, {cl['time_limit']:g} s per step for every planner; model trained on "
                         f"{cfg.transitions} 2-object transitions, {cfg.epochs} epochs + {cfg.epochs_search} search + "
                         f"{cfg.epochs_per_round} per round (the paper: 150k, 100 per round)")
        res.set("mppi_tuning", "noise 0.05/0.1/0.2/0.3 x samples 256/1000 compared on the model cost of MPPI's "
                               "plans at 4 random states with 4 and with 8 objects (1.5 s each): noise 0.2 with "
                               "256 samples was best at both; the MIP's CBC cut level 0 vs default was chosen "
                               "the same way (2 states, 4 objects, 1 s)")
        res.set("model_check", "per push (steps l1_before/l1_model/l1_real; summaries model_gain_mean, "
                               "real_gain_mean, optimism_mean = mean of l1_real - l1_model): the planning cost "
                               "(L1 to the goal) before the push, after it as the model predicts from the true "
                               "state, and after it in the simulator; episodes run before the check have none")
        control_stage(run, res, cl, args.progress, solver_process=args.solver_process)
        plot_control(res.data, cl, out / f"control{suffix}.png")
        for var, s in res.data.get("control_summary", {}).items():
            print(f"[{TAG}] {var} (N={s['n_objects']}, {s['steps']} steps): " + "  ".join(
                f"{p}: distance {s[p]['final_distance_mean']:.0f} success {s[p]['success_rate']:.0%} "
                f"({s[p]['step_seconds_median']:.2f} s/step)" for p in cl["planners"])
                + (f"  paired: MIP closer in {s['mip_closer_episodes']}/{s['of']}, MIP - MPPI "
                   f"{s['difference_mean']:.0f} +- {s['difference_sem'] or 0:.0f}" if "difference_mean" in s else ""))
    return 0
