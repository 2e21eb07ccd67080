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
import time
from pathlib import Path

import numpy as np
import torch

from nn2mip.experiments.common import ResultsFile, int_list, save_figure, say
from nn2mip.experiments.tasks import TaskRun, task_config

TAG = "gym"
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
TRUE_MPPI = dict(samples=64, iterations=2)  # MPPI on the true simulator (reference_case)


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
        env = _task_env(task)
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


def _summary(task, episodes: list[dict], extra: dict | None = None) -> dict:
    """Returns per episode, their mean and median, and the MPC loop's own summary."""
    from nn2mip.control.mpc import summarize
    from nn2mip.experiments.gym.weights import episode_return

    rets = [episode_return(task, e) for e in episodes]
    s = summarize(episodes)
    keep = ("initial_distance_mean", "distance_mean", "success_mean", "step_seconds_median", "step_seconds_p90", "optimal_fraction",
            "gap_median", "warm_start_plan_fraction", "fallbacks", "errors")
    errs = sorted({r["error"] for e in episodes for r in e["steps"] if r.get("error")})
    return {"returns": rets, "return_mean": float(np.mean(rets)), "return_median": float(np.median(rets)),
            "return_std": float(np.std(rets)), **{k: s[k] for k in keep if k in s},
            "error_messages": errs[:3], **(extra or {})}


def push_region(task, data, quantile):
    """The action trust region of a push task (``nn2mip.control.region.PushRegion.fit``) from its data."""
    from nn2mip.control.region import PushRegion
    from nn2mip.envs import make

    env = make(task)
    C, c0 = env.center_map()
    return PushRegion.fit(data.obs[:, :-1].reshape(-1, data.obs_dim), data.actions.reshape(-1, data.action_dim),
                          C, c0, quantile=quantile, workspace=env.workspace, end=True)


def _task_env(task):
    from nn2mip.envs import make

    return make(task)


def cost_weights(task, env) -> np.ndarray:
    """The planners' per-dimension cost weights: the task's ``planning_weights`` (Reacher), else
    ``GYM_COST_WEIGHTS`` (CartPole), else ones (rope: the plain keypoint distance)."""
    from nn2mip.experiments.gym.weights import GYM_COST_WEIGHTS

    if getattr(env, "planning_weights", None) is not None:
        return np.asarray(env.planning_weights, float)
    return np.asarray(GYM_COST_WEIGHTS.get(task, np.ones(env.obs_dim)), float)


def hold_constant_outputs(model, dims):
    """A copy of a residual :class:`~nn2mip.models.mlp.DynamicsMLP` whose outputs ``dims`` equal
    their inputs exactly (``y_{t+1}[d] = y_t[d]``: output scale and offset 0 there).

    For entries the task says never change (Reacher's target). Training fits the output scale to
    the data's deltas and replaces a zero spread by 1 (``set_normalization``'s ``min_std``), so the
    network's small errors there become raw-unit drift: 0.07 per step on a target in +-0.2, which
    corrupts the fingertip-minus-target prediction a planner minimises. The copy compiles like any
    model (the MIP's rows for ``dims`` are then the skip edge alone).
    """
    import copy

    if not dims:
        return model
    if not getattr(model, "residual", False):
        raise ValueError("hold_constant_outputs needs a residual model (y_{t+1} = y_t + delta); this one is not")
    out = copy.deepcopy(model).eval()
    idx = torch.as_tensor(list(dims), dtype=torch.long)
    with torch.no_grad():
        out.out_std[idx] = 0.0
        out.out_mean[idx] = 0.0
    return out


class RandomActions:
    """Uniform random actions from the task's ``sample_action`` (a reference, not a planner)."""

    name = "random"

    def __init__(self, env, seed=0):
        self.env, self.seed = env, int(seed)
        self.history, self.action_dim, self.action_values = 1, env.action_dim, None
        self.action_low, self.action_high = env.action_low, env.action_high
        self.last_stats = {}
        self.reset()

    def reset(self):
        self.rng = np.random.default_rng([self.seed, 1])

    def plan(self, history, goal):
        return np.asarray(self.env.sample_action(self.rng), float).reshape(1, -1)


def reference_case(task, name, st):
    """A case without a learned model: ``random`` torques, or MPPI on the true simulator
    (``mppi_true``, :class:`~nn2mip.envs.gym_tasks.SimulatorModel`) at the planners' horizon.

    The simulator costs about 0.6 ms per sampled step here (Python per row), so ``mppi_true``
    samples ``TRUE_MPPI`` (64 sequences x 2 rounds, about 0.8 s per step at H=10) instead of the
    time budget: a ceiling of what a perfect model reaches, not a same-time competitor."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.mpc import run_episodes
    from nn2mip.control.sampling import MPPI
    from nn2mip.envs.gym_tasks import SimulatorModel
    from nn2mip.experiments.gym.weights import WeightedTask

    raw = _task_env(task)
    w = cost_weights(task, raw)
    env = WeightedTask(raw, w)
    if name == "random":
        p = RandomActions(raw, st["seed"])
    else:
        p = MPPI(SimulatorModel(raw, w), state_dim=raw.obs_dim, action_dim=raw.action_dim, history=1,
                 action_low=raw.action_low, action_high=raw.action_high, horizon=st["horizon"], cost=Cost("l1"),
                 seed=st["seed"], **TRUE_MPPI)
    t0 = time.perf_counter()
    res = run_episodes(env, p, episodes=st["episodes"], steps=st["steps"], seed=st["seed"], progress=False)
    return _summary(task, res["episodes"], {"planner": name, "seconds": time.perf_counter() - t0})


def mpc_case(task, relus, model, meta, planner, st, region=None, isolate=False):
    """MPC episodes of one (model, planner) in weighted coordinates; returns the case entry."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.control.mpc import run_episodes
    from nn2mip.experiments.gym.weights import WeightedTask, weighted_dynamics, weighted_meta

    raw = _task_env(task)
    w = cost_weights(task, raw)
    model = hold_constant_outputs(model, getattr(raw, "constant_dims", ()))
    env = WeightedTask(raw, w)
    setup = planner_setup(weighted_meta(meta, w), env, margin=st["margin"])
    kw = dict(horizon=st["horizon"], time_limit=st["time_limit"], cost=Cost("l1"), seed=st["seed"],
              action_region=region)
    if isolate and planner == "mip":
        # one long-lived worker (as `nn2mip control`), not a process per solve
        # (Program.solve(isolate=True): ~1 s of spawning per step, 4x a 0.25 s step)
        from nn2mip.control.isolated import IsolatedPlanner
        p = IsolatedPlanner(make_planner, planner, weighted_dynamics(model, w), setup,
                            timeout=max(60.0, 10 * st["time_limit"]), **kw)
    else:
        p = make_planner(planner, weighted_dynamics(model, w), setup, **kw)
    t0 = time.perf_counter()
    try:
        res = run_episodes(env, p, episodes=st["episodes"], steps=st["steps"], seed=st["seed"], progress=False)
    finally:
        if hasattr(p, "close"):
            p.close()
    return _summary(task, res["episodes"], {"relus": relus, "planner": planner, "seconds": time.perf_counter() - t0,
                                            "solver_process": bool(isolate and planner == "mip")})


def rl_policy(task, algo, budget, args):
    """The saved policy of examples/rl_baselines.py at this budget (seed 0), or one trained now."""
    from nn2mip.baselines.rl import load_policy, policy_filename, train_rl

    path = Path(args.policies) / policy_filename(task, algo, 0, budget)
    if path.exists():
        return load_policy(path), str(path)
    say(TAG, f"{task}: training {algo} for {budget} steps -> {path}")
    return train_rl(task, algo, budget=budget, seed=0, progress=args.progress, out_dir=args.policies), str(path)


def rl_case(task, algo, st, args):
    from nn2mip.baselines.rl import evaluate_policy

    policy, path = rl_policy(task, algo, st["rl_budget"], args)
    res = evaluate_policy(task, policy, episodes=st["episodes"], steps=st["steps"], seed=st["seed"], progress=False)
    info = policy.nn2mip_info
    return _summary(task, res["episodes"], {"planner": algo, "interactions": info.get("interactions"),
                                            "train_seconds": info.get("train_seconds"), "policy": path})


def mb_ppo_case(relus, model, st, real):
    from nn2mip.baselines.model_based_ppo import train_model_based_ppo
    from nn2mip.baselines.rl import evaluate_policy

    policy = train_model_based_ppo(model, model_steps=st["mb_ppo_steps"], seed=st["seed"], progress=False,
                                   real_interactions=real)
    res = evaluate_policy("cartpole", policy, episodes=st["episodes"], steps=st["steps"], seed=st["seed"],
                          progress=False, name="mb_ppo")
    return _summary("cartpole", res["episodes"], {"relus": relus, "planner": "mb_ppo",
                                                  "model_steps": policy.nn2mip_info["model_steps"],
                                                  "real_interactions": real,
                                                  "train_seconds": policy.nn2mip_info["train_seconds"]})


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


def plot(data: dict, task: str, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = data["cases"]
    fig, ax = plt.subplots(figsize=(5.6, 3.6))
    colors = {"mip": "tab:red", "mppi": "tab:blue", "mb_ppo": "tab:purple", "ppo": "tab:green", "sac": "tab:orange",
              "random": "tab:gray", "mppi_true": "black"}
    style = {"mip": ("o", 10), "mppi": ("s", 6), "mb_ppo": ("^", 4)}  # sizes: equal values stay visible
    for planner in ("mip", "mppi", "mb_ppo"):
        pts = sorted((c["relus"], c["return_mean"], c["return_std"]) for c in cases.values()
                     if c.get("planner") == planner)
        if pts:
            xs, ys, es = zip(*pts)
            marker, size = style[planner]
            ax.errorbar(xs, ys, yerr=es, marker=marker, ms=size, ls="-", capsize=3, color=colors[planner],
                        label=planner)
    for algo in ("ppo", "sac"):
        if algo in cases:
            ax.axhline(cases[algo]["return_mean"], ls="--", color=colors[algo],
                       label=f"{algo} ({cases[algo].get('interactions')} steps)")
    for ref, label in (("random", "random torques"), ("mppi_true", "MPPI, true simulator")):
        if ref in cases:
            ax.axhline(cases[ref]["return_mean"], ls=":", color=colors[ref], label=label)
    ax.set_xscale("symlog", linthresh=1)
    ticks = sorted({c["relus"] for c in cases.values() if "relus" in c})
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(t) for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("ReLUs in the dynamics model")
    ax.set_ylabel("episode return" + {"cartpole": " (steps balanced)", "reacher": " (-sum distance)"}.get(
        task, " (-final distance)"))
    s = data["settings"]
    ax.set_title(f"{task}: {s['transitions']} interactions; {s['episodes']} episodes x {s['steps']} steps, "
                 f"H={s['horizon']}, {s['time_limit']:g} s/step", fontsize=8)
    ax.legend(fontsize=7)
    save_figure(fig, path)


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
