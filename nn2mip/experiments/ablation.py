"""Our sparsifier vs L1 channel pruning at the same ReLU counts (paper Appendix C).

Per task (pushing, rope and sorting): one full ReLU model, then both methods from it at the same
ReLU budgets (default 36, 24, 18, 15) with the same data, loss (the multi-step rollout
loss) and fine-tuning epochs per round:

* ours: the Gumbel-softmax ReLU / identity / zero sparsifier (``nn2mip.sparsify.sparsify``;
  it also spends ``epochs_search`` epochs learning the gates once, before the rounds);
* L1 pruning (Li et al. 2016): keep the units with the largest L1 norms of their incoming
  weights, every layer by the same ratio, remove the rest
  (``nn2mip.experiments.prune_l1_dynamics``).

The figure: prediction error on held-out test episodes vs remaining ReLUs (median over test
windows at step 1 and at the last step, in % of the data range). ``--closed-loop`` also
runs MIP-MPC episodes with every model at every budget (``nn2mip.control.mpc.run_comparison``).

    python examples/pruning_ablation.py --quick
    python examples/pruning_ablation.py --quick --closed-loop
    python examples/pruning_ablation.py                # the paper's sizes (hours)
    python examples/pruning_ablation.py --tasks push_t --spectrum runs/push_exp/spectrum \
        --data runs/push_exp/push_t.npz --name push_exp --closed-loop --protocol push_experiment

``--spectrum DIR --data FILE`` takes "ours" from an existing spectrum (its first model the
full all-ReLU one; ``examples/prediction_accuracy.py`` documents the mode) and L1-prunes
that same full model, fine-tuning with the spectrum's own epochs per round, loss weights,
learning rate, batch size and rollout length. ``--protocol push_experiment`` runs the
closed loop exactly as ``examples/push_experiment.py`` does (its ``Config``: the MIP with
its MPPI warm start, horizon 2, 1 s a step, the push region with end radius 25, 10 pushes
per goal, goal k seeded 1000 + seed + k, both methods interleaved goal by goal), 20 goals
by default, in passes of 10 goals over all budgets, so an interrupted run has the first 10
goals of every budget; each budget's episode log (``--work``) resumes goal by goal.

Sorting (``--tasks sorting``) runs the GNN chain of ``examples/sorting_control.py``
(``nn2mip.experiments.sorting.run.SortingRun``: 2-object data, a gated InteractionGNN, our
sparsifier and L1 channel pruning of all its hidden layers by the same ratio,
``nn2mip.sparsify.prune.prune_gnn_l1``), with its own sizes (``SortingConfig``; change them
with ``--sorting-sizes transitions=60000,epochs=30``; the MLP size options do not apply) and
its own results file ``pruning_sorting[_scale].json/png``: per-object position error on
held-out episodes with 2 (the training data's) and 2-8 objects, in % of the data's position range.

Outputs: ``results/pruning/pruning[_quick].json`` and ``.png``. The data, full model and
both spectra are cached under ``--work`` and shared with ``examples/prediction_accuracy.py``
at the same settings; finished cases are skipped on a rerun (``--force`` recomputes).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from nn2mip.experiments import prediction
from nn2mip.experiments.ablation_report import GNN_TASKS, format_table, plot, table
from nn2mip.experiments.common import ResultsFile, add_run_arguments, int_list, jsonable, say
from nn2mip.experiments.sorting.ablation import run_sorting
from nn2mip.experiments.tasks import TaskRun, add_chain_arguments, suffix_of, task_config

TASKS = ("push_t", "rope")
TAG = "pruning"
NOT_COVERED: dict = {}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny data and few epochs (minutes; a smoke run)")
    p.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated tasks: MLP tasks and/or sorting (default {','.join(TASKS)})")
    add_chain_arguments(p)
    p.add_argument("--epochs-per-round", type=int, help="epochs per round, both methods (paper 400/500; quick 4)")
    p.add_argument("--closed-loop", action="store_true", help="also run MIP-MPC episodes with every model")
    p.add_argument("--closed-loop-tasks", default="push_t",
                   help="tasks of the closed-loop comparison (default push_t, as in the paper)")
    p.add_argument("--episodes", type=int, help="closed-loop episodes per model (default 10; quick 2)")
    p.add_argument("--steps", type=int, help="closed-loop steps per episode (default 20; quick 5)")
    p.add_argument("--mpc-horizon", type=int, help="MPC horizon (default 5; quick 3)")
    p.add_argument("--time-limit", type=float, help="MIP seconds per step (default 10; quick 2)")
    p.add_argument("--solver", default="cbc", help="MIP solver (cbc or highs)")
    p.add_argument("--region-quantile", type=float, default=0.0,
                   help="pushing: restrict the planned pushes to the data's push trust region "
                        "(nn2mip.control.region.PushRegion, this quantile of the data, e.g. 0.95; default 0: "
                        "no region)")
    p.add_argument("--protocol", choices=("mpc", "push_experiment"), default="mpc",
                   help="closed loop: mpc (nn2mip.control.mpc.run_comparison with the settings above) or "
                        "push_experiment (examples/push_experiment.py's protocol and planners; push_t only)")
    p.add_argument("--spectrum", metavar="DIR",
                   help="'ours' from this existing spectrum (first model the full one); L1 prunes that full model. "
                        "Needs --data, one MLP task")
    p.add_argument("--data", help="the training data of --spectrum (nn2mip collect / push_experiment.py)")
    p.add_argument("--name", help="results file pruning_NAME.json/png (default: pruning[_scale])")
    p.add_argument("--sorting-sizes", help="sorting: SortingConfig overrides, e.g. transitions=60000,epochs=30,"
                                           "schedule=64/32/16/8 (default its defaults; quick its quick sizes)")
    add_run_arguments(p, "results/pruning")
    return p.parse_args(argv)


def closed_loop_settings(args) -> dict:
    q = args.quick
    return {"episodes": args.episodes or (2 if q else 10), "steps": args.steps or (5 if q else 20),
            "horizon": args.mpc_horizon or (3 if q else 5), "time_limit": args.time_limit or (2.0 if q else 10.0),
            "solver": args.solver, "tasks": [t.strip() for t in args.closed_loop_tasks.split(",") if t.strip()],
            "region_quantile": args.region_quantile}


def run_task(cfg, args, res: ResultsFile) -> None:
    """Prediction errors of both spectra (and closed loop with ``--closed-loop``) for one task."""
    run = prediction.make_run(cfg, args, TAG)
    for method, get in {"ours": run.spectrum, "l1_prune": run.pruned}.items():
        spec = get()
        source = spec.meta["cache"]
        for i, budget in enumerate(spec.budgets):
            name = f"{cfg.task}/{method}/{'full' if i == 0 else f'relu{budget}'}"
            if res.done(name) and res.get(name).get("source") == source:
                continue  # evaluated on this very spectrum already
            e = run.prediction(spec.models[i])
            res.put(name, {"task": cfg.task, "method": method, "budget": spec.budgets[i],
                           "relu_count": spec.relu_counts[i], "val_rollout_loss": spec.val_errors[i],
                           "one_step_pct": e["one_step_pct"], "horizon_step_pct": e["horizon_step_pct"],
                           "horizon": e["horizon"], "percentiles_pct": e["percentiles_pct"], "source": source})
            say(TAG, f"{name}: {spec.relu_counts[i]} ReLUs, val loss {spec.val_errors[i]:.4g}, median error "
                     f"step 1 {e['one_step_pct']:.2f}%, step {e['horizon']} {e['horizon_step_pct']:.2f}%")
        stale = [n for n, e in res.data["cases"].items()
                 if n.startswith(f"{cfg.task}/{method}/") and e.get("source") != source]
        for n in stale:  # results of an older spectrum that this one no longer has
            del res.data["cases"][n]
        if stale:
            res.save()
    if args.closed_loop and args.protocol == "push_experiment":
        closed_loop_push(cfg, args, run, res)
    elif args.closed_loop and cfg.task in closed_loop_settings(args)["tasks"]:
        closed_loop(cfg, args, run, res)
    if run.seconds:  # wall seconds of the stages computed (not loaded) in this run
        res.set("seconds", {**res.data.get("seconds", {}), cfg.task: run.seconds})


def closed_loop(cfg, args, run: TaskRun, res: ResultsFile) -> None:
    """MIP-MPC with each model at each budget, all on the same seeds and goals."""
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.control.mpc import run_comparison
    from nn2mip.envs import make

    cl = closed_loop_settings(args)
    env = make(cfg.task)
    region = push_region(run, env, cl["region_quantile"])
    for budget in cfg.schedule:
        name = f"{cfg.task}/closed_loop/relu{budget}"
        sources = {"ours": run.spectrum().meta["cache"], "l1_prune": run.pruned().meta["cache"]}
        if res.done(name) and res.get(name)["settings"] == jsonable(cl) and res.get(name).get("sources") == sources:
            continue  # finished with these settings and models (else: run again, replacing it)
        planners = {}
        for method, get in (("ours", run.spectrum), ("l1_prune", run.pruned)):
            spec = get()
            model = spec.models[spec.budgets.index(budget)]
            setup = planner_setup(run.meta_of(model))
            planners[method] = make_planner("mip", model, setup, horizon=cl["horizon"], time_limit=cl["time_limit"],
                                            solver=cl["solver"], seed=args.seed, action_region=region)
        say(TAG, f"{name}: MIP-MPC, {cl['episodes']} episode(s) x {cl['steps']} steps, horizon {cl['horizon']}, "
                 f"{cl['time_limit']:g} s per step, ours vs L1 pruning ...")
        cmp = run_comparison(env, planners, episodes=cl["episodes"], steps=cl["steps"], seed=args.seed,
                             progress=args.progress)
        res.put(name, {"task": cfg.task, "budget": budget, "settings": cl, "sources": sources,
                       "region": None if region is None else region.describe(),
                       "summary": {m: slot["summary"] for m, slot in cmp["planners"].items()},
                       "comparison": cmp["comparison"]})


PASS = 10  # goals per pass over all budgets (push_experiment protocol)


def closed_loop_push(cfg, args, run: TaskRun, res: ResultsFile) -> None:
    """MIP-MPC with ours and the L1 model at each budget, with examples/push_experiment.py's
    protocol (its Config, planners and push region) on the same goals, interleaved goal by goal.

    Passes of ``PASS`` goals over all budgets; each budget's episodes are logged under the run
    directory after every goal and resumed from there (``push_experiment.run_model``).
    """
    from dataclasses import asdict, replace

    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make

    if cfg.task != "push_t":
        raise SystemExit(f"--protocol push_experiment is the pushing protocol; {cfg.task} has none "
                         "(use --protocol mpc)")
    from nn2mip.experiments.push.compare import fingerprint, mip_step_stats, run_model
    from nn2mip.experiments.push.config import Config
    from nn2mip.experiments.push.data import region_from_data
    from nn2mip.experiments.push.planners import build_planners
    from nn2mip.experiments.stats import paired
    pcfg = Config(seed=args.seed)
    for key, val in (("episodes", args.episodes), ("steps", args.steps), ("horizon", args.mpc_horizon),
                     ("time_limit", args.time_limit)):
        if val is not None:
            pcfg = replace(pcfg, **{key: val})
    env = make(cfg.task)
    region = region_from_data(run.data(), env, pcfg.region_quantile, pcfg.region_end_radius)
    ours, l1 = run.spectrum(), run.pruned()
    sources = {"ours": ours.meta["cache"], "l1_prune": l1.meta["cache"]}
    methods = ("ours", "l1_prune")
    settings = {"protocol": "push_experiment", **{k: v for k, v in asdict(pcfg).items()
                                                   if k in ("steps", "horizon", "time_limit", "region_quantile",
                                                            "region_end_radius", "planner_options", "seed")}}
    say(TAG, f"closed loop ({settings['protocol']} protocol): MIP-MPC with ours and L1 at {list(cfg.schedule)} "
             f"ReLU budgets, {pcfg.episodes} goals x {pcfg.steps} pushes, H={pcfg.horizon}, {pcfg.time_limit:g} s a "
             f"step, region {region.describe()}")
    for target in sorted({*range(PASS, pcfg.episodes, PASS), pcfg.episodes}):
        for budget in cfg.schedule:
            name = f"{cfg.task}/closed_loop/relu{budget}"
            old = res.data["cases"].get(name)
            if old and old.get("settings") == jsonable(settings) and old.get("sources") == sources \
                    and old.get("goals", 0) >= target:
                continue
            models = {"ours": ours.models[ours.budgets.index(budget)], "l1_prune": l1.models[l1.budgets.index(budget)]}
            planners = {m: build_planners(pcfg, ("mip",), models[m], planner_setup(run.meta_of(models[m]), env),
                                        region)["mip"] for m in methods}
            counts = {m: int(n) for m, n in zip(methods, (ours.relu_counts[ours.budgets.index(budget)],
                                                          l1.relu_counts[l1.budgets.index(budget)]))}
            log_meta = {**fingerprint(pcfg, budget, methods, True), "sources": sources, "relu_counts": counts}
            say(TAG, f"{name}: goals up to {target} (ours {counts['ours']} ReLUs, L1 {counts['l1_prune']}) ...")
            t0 = time.perf_counter()
            cmp = run_model(replace(pcfg, episodes=target), env, planners, run.root / f"closed_loop_relu{budget}.json",
                               log_meta)
            final = {m: [e["metrics"]["distance"] for e in cmp["planners"][m]["episodes"]] for m in methods}
            res.put(name, {"task": cfg.task, "budget": budget, "relu_counts": counts, "settings": settings,
                           "sources": sources, "region": region.describe(), "goals": len(final["ours"]),
                           "summary": {m: cmp["planners"][m]["summary"] for m in methods},
                           "final_distances": final, "paired": paired(final, "ours", "l1_prune"),
                           "mip_steps": {m: mip_step_stats(cmp["planners"][m]["episodes"]) for m in methods},
                           "seconds_this_run": time.perf_counter() - t0})
            p = res.get(name)["paired"]
            say(TAG, f"{name}: {p['goals']} goals, final distance ours {np.mean(final['ours']):.1f}, L1 "
                     f"{np.mean(final['l1_prune']):.1f} (L1/ours {p['ratio_l1_prune_over_ours']:.2f}, 95% CI "
                     f"{p['ratio_ci95'][0]:.2f}-{p['ratio_ci95'][1]:.2f})")
    res.set("closed_loop_machine", {"load_average_at_end": list(os.getloadavg()), "cpus": os.cpu_count(),
                                    "note": "2 CPU cores shared with other engineers' jobs; both methods interleaved "
                                            "goal by goal, so load hits them alike"})


def push_region(run: TaskRun, env, quantile: float):
    """The push trust region of the training data (as examples/push_experiment.py fits it), or None.

    Without it the MIP may plan pushes the data never showed (e.g. from the workspace edge), on
    which the learned models are wrong: the pusher then misses the object in the simulator.
    """
    if not quantile or not hasattr(env, "center_map"):
        return None
    from nn2mip.control.region import PushRegion

    ds = run.data()
    C, c0 = env.center_map()
    return PushRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, ds.action_dim), C, c0,
                          quantile=quantile, workspace=env.workspace, end=True)


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)  # the machine is shared; the models are small
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    skipped = {t: NOT_COVERED[t] for t in tasks if t in NOT_COVERED}
    tasks = [t for t in tasks if t not in NOT_COVERED]
    if any(t in GNN_TASKS for t in tasks):
        sorting = run_sorting(args)
        skipped["sorting"] = (f"not in this file: the sorting GNN's rows (ours vs L1 channel pruning of the GNN) are in "
                              f"{sorting['path']}, made with the sorting chain's own sizes")
        tasks = [t for t in tasks if t not in GNN_TASKS]
        if not tasks:
            return 0
    if not tasks:
        for t, why in skipped.items():
            print(f"{t}: {why}")
        raise SystemExit("no task left to compare: name MLP tasks with --tasks (e.g. push_t,rope)")
    if args.spectrum:
        if len(tasks) != 1:
            raise SystemExit(f"--spectrum is one task's models; name that task alone with --tasks (got {tasks})")
        cfgs = [prediction.spectrum_config(tasks[0], args)]
    elif args.data:
        raise SystemExit("--data goes with --spectrum (the spectrum's training data)")
    else:
        cfgs = [task_config(t, args.quick, transitions=args.transitions, schedule=int_list(args.schedule),
                            hidden=int_list(args.hidden), horizon=args.horizon, epochs=args.epochs,
                            epochs_per_round=args.epochs_per_round, epochs_search=args.epochs_search,
                            seed=args.seed, workers=args.workers) for t in tasks]
    scale = prediction.run_scale(args)
    suffix = f"_{args.name}" if args.name else suffix_of(scale)
    settings = {"scale": scale, "tasks": {c.task: c.to_dict() for c in cfgs}}
    out = Path(args.results)
    res = ResultsFile(out / f"pruning{suffix}.json", settings, force=args.force)
    res.set("scale", prediction.note_of(scale))
    res.set("not_covered", {**NOT_COVERED, **skipped})
    res.set("what", "prediction error on held-out test episodes (RMSE over state dimensions, % of each dimension's "
                    "training-data range, median over windows) of our sparsifier vs L1 channel pruning at the same "
                    "ReLU budgets, same full model, data, loss and epochs per round; 'ours' also ran epochs_search "
                    "gate-learning epochs once before the rounds")
    for cfg in cfgs:
        run_task(cfg, args, res)
    res.set("table", table(res.data, cfgs))
    plot(res.data, tasks, out / f"pruning{suffix}.png")
    print(format_table(res.data["table"]))
    return 0


