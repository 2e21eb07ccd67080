"""Closed loop on CartPole-v1 and Reacher vs ReLUs, beside PPO / SAC (paper Appendix A, B; Fig. 5).

Per task: collect ``--transitions`` random interactions, train the full ReLU model on the
3-step rollout loss and sparsify it to ``--schedule`` (the chain of ``nn2mip.experiments.TaskRun``,
cached under ``--work``), then for every model of the spectrum run MPC episodes with the MIP
planner (CartPole's push left/right as binary variables: ``action_values``) and with MPPI at the
same per-step time, from the same seeds. Beside them, at the same number of environment
interactions: PPO (both tasks) and SAC (Reacher; SAC needs a continuous action space, so it has
no CartPole result, as in the paper), trained by ``examples/rl_baselines.py`` (its saved policies
in ``--policies`` are reused; missing ones are trained here), and on CartPole model-based PPO:
PPO trained inside each learned model, evaluated in the real CartPole-v1 (Appendix B).

The score is the episode **return** (CartPole: steps balanced, at most ``--steps``; Reacher:
minus the summed fingertip-to-target distance over ``--steps`` steps, Reacher's ``reward_dist``).
The planners minimise a weighted L1 distance to the zero state in weighted coordinates, exactly
(the task's ``planning_weights`` where it has them, Reacher; else
``nn2mip.experiments.gym.weights.GYM_COST_WEIGHTS``). On Reacher the learned models hold the target
fixed (:func:`hold_constant_outputs`: it never moves, but a model trained with unit output scale on
a zero-variance delta drifts it by about 0.07 per step), and reference cases run beside the planners:
``random`` (uniform random torques) and ``mppi_true`` (MPPI on the true simulator: the ceiling of
a perfect model, at a fixed sample count rather than the time limit).

    python examples/gym_closed_loop.py --quick                 # a smoke run, about a minute
    python examples/gym_closed_loop.py                         # the committed scale (see --help)

Writes ``results/closed_loop/<task>[_quick].json`` (settings, machine, every case, rewritten after
each) and ``.png`` (return vs ReLUs, RL as horizontal lines). A rerun skips finished cases;
results of other settings are refused unless ``--force``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from nn2mip.experiments.common import ResultsFile, int_list, say
from nn2mip.experiments.gym.cases import (
    TAG,
    cost_weights,
    mb_ppo_case,
    mpc_case,
    push_region,
    reference_case,
    rl_case,
    task_env,
)
from nn2mip.experiments.gym.plots import plot
from nn2mip.experiments.tasks import TaskRun, task_config

DEFAULTS = {  # per task: steps per episode, MPC horizon, MIP state-bound margin
    # CartPole-v1's own limit: at 200 steps every method balanced to the cap (results/closed_loop/cartpole.json)
    "cartpole": dict(steps=500, horizon=10, margin=0.5),
    # H=10 (0.2 s): MPPI on the true simulator reaches -1.6 at H=10 vs -5.6 at H=5 (ReacherTask.planning_weights)
    "reacher": dict(steps=50, horizon=10, margin=0.5),
    "rope": dict(steps=5, horizon=2, margin=0.1, region_quantile=0.95),  # examples/rope_control.py
}
FULL = dict(transitions=50_000, hidden="128,128", schedule="32,16,8", epochs=30, epochs_search=5,
            epochs_per_round=10, episodes=5, time_limit=0.3, mb_ppo_steps=50_000)
QUICK = dict(transitions=1_000, hidden="32,32", schedule="8,4", epochs=5, epochs_search=2, epochs_per_round=2,
             episodes=1, steps=15, horizon=3, time_limit=0.1, mb_ppo_steps=256)
RL_ALGOS = {"cartpole": ("ppo",), "reacher": ("ppo", "sac"), "rope": ("ppo", "sac")}
REFERENCES = {"reacher": ("random", "mppi_true")}  # cases without a learned model (see the module docstring)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="cartpole,reacher")
    p.add_argument("--quick", action="store_true", help="tiny models and data (1,000 transitions), 1 episode of 15 steps (a smoke run)")
    p.add_argument("--transitions", type=int,
                   help="environment interactions: the dynamics data and the RL budget (default 50,000)")
    p.add_argument("--hidden", help="hidden widths of the full model (default 128,128)")
    p.add_argument("--schedule", help="ReLU budgets of the spectrum (default 32,16,8)")
    p.add_argument("--epochs", type=int, help="epochs of the full model (default 30, early stopping)")
    p.add_argument("--epochs-search", type=int, help="gate-search epochs (default 5)")
    p.add_argument("--epochs-per-round", type=int, help="epochs per sparsification round (default 10)")
    p.add_argument("--planners", default="mip,mppi")
    p.add_argument("--mip-max-relus", type=int, default=64, help="no MIP on models with more ReLUs (full model)")
    p.add_argument("--episodes", type=int, help="episodes per method (default 5)")
    p.add_argument("--steps", type=int, help="steps per episode (default: cartpole 500, CartPole-v1's limit; reacher 50)")
    p.add_argument("--horizon", type=int, help="MPC horizon (default: cartpole 10, reacher 5)")
    p.add_argument("--time-limit", type=float, help="seconds per re-plan, MIP and MPPI alike (default 0.3)")
    p.add_argument("--margin", type=float,
                   help="MIP state bounds: data ranges widened by this fraction of their width (gym 0.5, rope 0.1)")
    p.add_argument("--region-quantile", type=float,
                   help="push trust region fitted to this quantile of the data's pushes, for every planner "
                        "(rope default 0.95; 0: none; the gym tasks have none)")
    p.add_argument("--solver-process", action="store_true",
                   help="MIP solves in a child process: survives a CBC crash (here CBC aborted on a malloc error and its "
                        "signal handler then hung the process), costs a process start per solve")
    p.add_argument("--models", help="indices of the spectrum models to run (default all; 0 is the full model)")
    p.add_argument("--rl-budget", type=int, help="RL environment steps (default: --transitions, the same budget)")
    p.add_argument("--stage-dir", help="folder under WORK/<task>/ of the cached data, models and spectrum "
                                       "(default closed_loop_quick / closed_loop_custom)")
    p.add_argument("--mb-ppo-steps", type=int,
                   help="simulated steps of model-based PPO per CartPole model (default 50,000; 0: none)")
    p.add_argument("--policies", default="results/rl/policies", help="saved RL policies (examples/rl_baselines.py)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", default="results/closed_loop")
    p.add_argument("--name", help="results file name without suffix (default: the task; e.g. cartpole_5k)")
    p.add_argument("--work", default="runs/experiments")
    p.add_argument("--force", action="store_true", help="recompute cached stages and finished cases")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    args = p.parse_args(argv)
    for k, v in (QUICK if args.quick else FULL).items():  # options given on the command line win
        if getattr(args, k) is None:
            setattr(args, k, v)
    return args


def config(task, args):
    return task_config(task, True, transitions=args.transitions, hidden=int_list(args.hidden),
                       schedule=int_list(args.schedule), epochs=args.epochs, epochs_search=args.epochs_search,
                       epochs_per_round=args.epochs_per_round, test_episodes=20 if args.quick else 100,
                       seed=args.seed)


def settings_of(task, args) -> dict:
    d = DEFAULTS[task]
    extra = {}
    if task == "reacher":  # how the planners see Reacher (CartPole's settings stay as they were)
        env = task_env(task)
        extra = {"cost_weights": cost_weights(task, env).tolist(), "held_constant_dims": list(env.constant_dims)}
    return {**extra, "task": task, "quick": args.quick, "transitions": args.transitions, "hidden": list(int_list(args.hidden)),
            "schedule": list(int_list(args.schedule)), "epochs": args.epochs, "epochs_search": args.epochs_search,
            "epochs_per_round": args.epochs_per_round, "planners": args.planners.split(","),
            "mip_max_relus": args.mip_max_relus, "episodes": args.episodes, "steps": args.steps or d["steps"],
            "horizon": args.horizon or d["horizon"], "time_limit": args.time_limit,
            "margin": d["margin"] if args.margin is None else args.margin,
            "region_quantile": (d.get("region_quantile") if args.region_quantile is None else args.region_quantile)
            or None,
            "rl_budget": args.rl_budget or args.transitions,
            "mb_ppo_steps": args.mb_ppo_steps if task == "cartpole" else 0, "seed": args.seed}


def run_task(task, args) -> dict:
    st = settings_of(task, args)
    scale = "quick" if args.quick else "custom"
    suffix = "_quick" if args.quick else ""
    cfg = config(task, args)
    run = TaskRun(cfg, Path(args.work) / task / (args.stage_dir or f"closed_loop_{scale}"), force=args.force,
                  progress=args.progress, tag=TAG)
    stem = f"{args.name or task}{suffix}"
    res = ResultsFile(Path(args.results) / f"{stem}.json", st, force=args.force)
    res.set("what", _what(task))
    res.set("machine_note", "2 shared CPU cores (4-5 engineers' jobs at once), torch 1 thread, CBC")
    spec = run.spectrum()
    entries = [(int(n), m, run.meta_of(m)) for n, m in zip(spec.relu_counts, spec.models)]
    res.set("spectrum", [{"budget": b, "relus": n, "val_rollout_loss": e}
                         for b, n, e in zip(spec.budgets, spec.relu_counts, spec.val_errors)])
    if run.seconds:
        res.set("seconds_model", {**res.data.get("seconds_model", {}), **run.seconds})
    region = push_region(task, run.data(), st["region_quantile"]) if st["region_quantile"] else None
    if region is not None:
        res.set("region", region.describe())
    for name in REFERENCES.get(task, ()):
        if not res.done(name):
            res.put(name, reference_case(task, name, st))
            say(TAG, f"{task} {name}: return {res.get(name)['return_mean']:.4g}")
    for i, (relus, model, meta) in enumerate(entries):
        if args.models is not None and i not in int_list(args.models):  # a subset of the cases, not a setting
            continue
        for planner in st["planners"]:
            name = f"{planner}-{i}-relu{relus}"
            if planner == "mip" and relus > st["mip_max_relus"]:
                continue
            if res.done(name):
                continue
            # --solver-process is robustness, not a setting: the solves are the same
            res.put(name, mpc_case(task, relus, model, meta, planner, st, region, args.solver_process))
            say(TAG, f"{task} {name}: return {res.get(name)['return_mean']:.4g} "
                     f"({res.get(name).get('step_seconds_median', float('nan')):.3f} s/step)")
        if st["mb_ppo_steps"] and not res.done(f"mb_ppo-{i}-relu{relus}"):
            name = f"mb_ppo-{i}-relu{relus}"
            res.put(name, mb_ppo_case(relus, model, st, cfg.transitions))
            say(TAG, f"{task} {name}: return {res.get(name)['return_mean']:.4g}")
    for algo in RL_ALGOS[task]:  # last: a policy trained elsewhere meanwhile is picked up, not retrained
        if not res.done(algo):
            res.put(algo, rl_case(task, algo, st, args))
            say(TAG, f"{task} {algo}: return {res.get(algo)['return_mean']:.4g}")
    plot(res.data, task, Path(args.results) / f"{stem}.png")
    return res.data


def _what(task) -> str:
    ret = {"cartpole": "steps balanced (CartPole-v1 reward +1 per step), capped at `steps`",
           "reacher": "minus the sum over `steps` steps of the fingertip-to-target distance (Reacher's reward_dist)",
           }.get(task, "minus the final mean keypoint distance to the goal after `steps` pushes")
    return (f"episode return: {ret}; MIP and MPPI re-plan every step with `time_limit` seconds each on every "
            "spectrum model (MIP only up to `mip_max_relus` ReLUs); the dynamics data and every RL method use "
            "`transitions` environment interactions, RL `rl_budget` (model-based PPO: plus `mb_ppo_steps` steps "
            "in the model)" + ("; references: `random` torques and `mppi_true` (MPPI on the true simulator, same horizon, "
                     "64 samples x 2 rounds per step); the learned models hold `held_constant_dims` (the target) fixed" if task in REFERENCES else ""))


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    for task in [t.strip() for t in args.tasks.split(",") if t.strip()]:
        if task not in DEFAULTS:
            print(f"gym_closed_loop.py: unknown task {task!r}; choose from {', '.join(DEFAULTS)}", file=sys.stderr)
            return 2
        data = run_task(task, args)
        print(f"{task}: return per method (mean over {data['settings']['episodes']} episodes)")
        for name, c in sorted(data["cases"].items(), key=lambda kv: (kv[1].get("planner", ""), -kv[1].get("relus", 0))):
            print(f"  {name:<22} {c['return_mean']:>10.4g}  (median {c['return_median']:.4g})")
    return 0
