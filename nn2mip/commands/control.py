"""``nn2mip control TASK --model M.pt --planner mip ...``: closed-loop MPC episodes.

torch, the tasks and the planners are imported inside :func:`run`, so that
``nn2mip control --help`` starts in well under a second.
"""

from __future__ import annotations

import argparse

import numpy as np

from nn2mip.commands.arguments import non_negative_number, positive_count, positive_number

# nn2mip.control.factory.PLANNER_NAMES, repeated here because importing it loads torch and every
# planner (tests/commands/test_help.py checks that the two agree)
PLANNER_NAMES = ("mip", "mppi", "cem", "gd", "random", "bab")

DESCRIPTION = """\
Run closed-loop model-predictive control in a task's simulator: --episodes episodes of --steps
steps, re-planning every --replan-every steps with the chosen planner(s) on the --model dynamics
model under a per-step time limit. The JSON log (per-step statistics, final metrics, summary) is
written atomically after every episode, and a summary table is printed at the end.

TASK toy-pwa and toy-point are small exact systems that need no --model.

exit status: 0 done, 2 bad input (one line on stderr), 130 interrupted (Ctrl-C); the log keeps
every episode finished before an interruption."""


def add_parser(subparsers):
    p = subparsers.add_parser("control", help="run closed-loop MPC episodes with a planner",
                              description=DESCRIPTION)
    p.add_argument("task", metavar="TASK", help="task name (push_t, sorting, rope, cartpole, reacher; toy-pwa, toy-point)")
    p.add_argument("--model", action="append", help="dynamics checkpoint (.pt) trained on TASK; repeat it to plan "
                   "on the mean of several (nn2mip.models.ensemble.MeanEnsemble: every planner alike, the MIP with "
                   "every member's binaries; state bounds cover all their data)")
    p.add_argument("--planner", default="mip", help=f"one of {', '.join(PLANNER_NAMES)}, or a comma list "
                   "(e.g. mip,mppi): the planners run side by side on the same seeds and goals, episodes "
                   "interleaved, and the first is the reference of the printed ratios")
    p.add_argument("--episodes", type=positive_count, default=20, help="episodes (for each planner)")
    p.add_argument("--steps", type=positive_count, default=None, help="steps per episode (default: the task's episode length)")
    p.add_argument("--horizon", type=positive_count, default=5, help="planning horizon H in steps")
    p.add_argument("--time-limit", type=positive_number, default=1.0, help="seconds per re-plan (MIP time limit, "
                   "sampler time budget)")
    p.add_argument("--replan-every", type=positive_count, default=1,
                   help="steps of each plan executed before planning again")
    p.add_argument("--norm", choices=("l1", "linf", "l2sq"), default="l1", help="distance to the goal in the cost")
    p.add_argument("--terminal-weight", type=non_negative_number, default=0.0,
                   help="extra weight of the last predicted state's distance to the goal")
    p.add_argument("--solver", default="cbc", help="MIP solver: cbc, highs, gurobi")
    p.add_argument("--gap", type=non_negative_number, default=1e-4, help="MIP: relative gap at which the solver stops")
    p.add_argument("--solver-option", action="append", default=[], metavar="KEY=VALUE",
                   help="MIP solver option, repeatable: CBC's python-mip attributes (cuts=0, preprocess=0, "
                   "emphasis=optimality, max_nodes=..., seed=...) or raw CBC parameters (cbc:heur=off); HiGHS "
                   "option names; Gurobi parameter names (MIPFocus=2). Unknown names fail before any episode")
    p.add_argument("--solver-process", action=argparse.BooleanOptionalAction, default=None,
                   help="run the planner in a worker process: a solver crash (CBC has died here with SIGSEGV/"
                   "SIGABRT in a heuristic, once hanging after the abort) is logged, the episode goes on with the "
                   "shifted plan and the worker restarts; a hung solve is killed after max(60 s, 10 x "
                   "--time-limit). Default: on for the MIP planner, off for the samplers")
    p.add_argument("--formulation", default="bigm", metavar="NAME",
                   help="MIP: ReLU formulation, 'bigm' (default), 'ideal' (big-M plus root cuts), 'partition' "
                        "(big-M plus partition-based rows), 'sos1' (SOS1 complementarity, CBC/Gurobi) or "
                        "'gurobi-max' (--solver gurobi); nn2mip.formulations")
    p.add_argument("--bound-budget", type=float, default=None, metavar="S",
                   help="MIP: seconds of LP bound tightening per re-tightening (default: none)")
    p.add_argument("--bound-scope", choices=("horizon", "step"), default="horizon",
                   help="MIP with --bound-budget: tighten over one LP of the whole unroll ('horizon', default) "
                        "or each step's window box ('step')")
    p.add_argument("--bound-method", choices=("lp", "milp"), default="lp",
                   help="MIP with --bound-budget: 'lp' (default), or 'milp': then MIPs (highspy) over the program so "
                        "far for the units left unstable, under the same budget")
    p.add_argument("--trust-region", action="store_true", help="keep MIP-predicted states in the data's box")
    p.add_argument("--warm-start", choices=("mppi", "shift", "none"), default="mppi",
                   help="MIP warm start: the cheaper of a quick MPPI plan and the shifted previous plan "
                   "(default), the shifted plan only, or none")
    p.add_argument("--no-retighten", action="store_true", help="MIP: only fix the initial state each step "
                   "instead of rebuilding with bounds propagated from it (faster steps, weaker big-M)")
    p.add_argument("--seed", type=int, default=0,
                   help="episode e starts from seed + e (initial state, goal, samplers)")
    p.add_argument("--plot", help="write a PNG of the first episode here")
    p.add_argument("--gif", help="write a GIF of the first episode here (tasks that render)")
    p.add_argument("-o", "--output", required=True, help="JSON log path")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def load_task(task: str, model_path):
    """``(env, model, meta)`` for a task name and a checkpoint path, or a list of paths: two or
    more give their :class:`~nn2mip.models.ensemble.MeanEnsemble` (meta: the first's, its data
    ranges widened to cover every member's)."""
    from nn2mip.errors import Nn2mipError

    paths = [model_path] if isinstance(model_path, str) else list(model_path or [])
    if task in ("toy-pwa", "toy-point"):
        if paths:
            raise Nn2mipError(f"task {task!r} is an exact toy system with its own dynamics; drop --model")
        from nn2mip.control import toy

        env = toy.pwa_env() if task == "toy-pwa" else toy.point_mass_env()
        meta = {"obs_dim": env.obs_dim, "action_dim": env.action_dim, "history": 1,
                "data_ranges": {"obs_min": env.state_low.tolist(), "obs_max": env.state_high.tolist()}}
        return env, env.dynamics, meta
    if not paths:
        raise Nn2mipError(f"task {task!r} needs --model (a checkpoint trained on it)")
    if len(paths) > 1:
        return _load_ensemble(task, paths)
    (model_path,) = paths
    import torch

    from nn2mip.checkpoint import load_model
    from nn2mip.envs import make

    model, meta = load_model(model_path)
    env = make(task)
    if isinstance(model, torch.export.ExportedProgram):
        model = _exported_dynamics(model, model_path, env)
    if meta.get("obs_dim") not in (None, env.obs_dim) or meta.get("action_dim") not in (None, env.action_dim):
        raise Nn2mipError(f"{model_path} was trained on obs_dim={meta.get('obs_dim')}, action_dim="
                          f"{meta.get('action_dim')} but task {task!r} has {env.obs_dim}, {env.action_dim}")
    return env, model, meta


def _exported_dynamics(program, path, env):
    """A torch.export program as a planner's model (callable, batched, picklable for the worker),
    refused up front when it cannot be a flat-window dynamics model of ``env``."""
    from nn2mip.checkpoint import ExportedModel
    from nn2mip.errors import Nn2mipError

    try:
        model = ExportedModel(program)
    except Nn2mipError as exc:
        raise Nn2mipError(f"{path}: {exc}") from None
    want = env.obs_dim + env.action_dim
    if model.in_dim is not None and model.in_dim != want:
        raise Nn2mipError(f"{path} takes {model.in_dim} inputs, but a dynamics model of this task takes obs_dim "
                          f"{env.obs_dim} + action_dim {env.action_dim} = {want} (a .pt2 file records no history, "
                          "so history 1 is assumed); save longer histories with nn2mip.checkpoint.save_checkpoint")
    return model.eval()


def _load_ensemble(task: str, paths):
    from nn2mip.models.ensemble import MeanEnsemble

    loaded = [load_task(task, p) for p in paths]
    env, meta = loaded[0][0], dict(loaded[0][2])
    ranges = [m.get("data_ranges") or {} for _, _, m in loaded]
    if all(ranges):
        union = {}
        for key in ranges[0]:
            vals = [np.asarray(r[key], float) for r in ranges if key in r]
            pick = np.minimum if key.endswith("min") else np.maximum if key.endswith("max") else None
            union[key] = ranges[0][key] if pick is None else pick.reduce(vals).tolist()
        meta["data_ranges"] = union
    meta["ensemble"] = [str(p) for p in paths]
    return env, MeanEnsemble([model for _, model, _ in loaded]).eval(), meta


def run(args) -> int:
    import torch

    from nn2mip.control import Cost
    from nn2mip.control.factory import planner_setup
    from nn2mip.control.mpc import format_summary, run_comparison, run_episodes
    from nn2mip.errors import Nn2mipError
    from nn2mip.fileio import check_writable

    torch.set_num_threads(1)
    check_writable(args.output, args.force)  # fail before any work
    names = [n.strip() for n in args.planner.split(",") if n.strip()]
    from nn2mip.registry import planners as planner_registry

    bad = [n for n in names if n not in planner_registry]
    if bad or not names or len(set(names)) != len(names):
        raise Nn2mipError(f"--planner {args.planner!r}: give distinct names among {', '.join(planner_registry.names())}")
    env, model, meta = load_task(args.task, args.model)
    setup = planner_setup(meta, env)
    cost = Cost(args.norm, terminal_weight=args.terminal_weight)
    solver_options = parse_solver_options(args.solver_option)
    kw = dict(horizon=args.horizon, time_limit=args.time_limit, cost=cost, solver=args.solver, seed=args.seed,
              gap=args.gap, trust_region=args.trust_region, retighten=not args.no_retighten,
              warm_start=None if args.warm_start == "none" else args.warm_start)
    if "mip" in names and solver_options:  # a typo fails here, before any episode (and the worker starts)
        from nn2mip.solvers import check_solver_options
        check_solver_options(args.solver, solver_options)
    if "mip" in names:
        from nn2mip.formulations import get_formulation
        get_formulation(args.formulation)  # an unknown name fails before any episode
    mip_kw = {**kw, "solver_options": solver_options, "formulation": args.formulation}
    if args.bound_budget is not None:
        mip_kw["bound_budget"] = args.bound_budget
        mip_kw["compile_options"] = {**mip_kw.get("compile_options", {}), "bound_scope": args.bound_scope}
        if args.bound_method != "lp":
            mip_kw["compile_options"]["bound_method"] = args.bound_method
    planners = {n: _planner(n, model, setup, args, mip_kw if n == "mip" else kw)
                for n in names}
    steps = args.steps
    if steps is None:
        from nn2mip.envs import spec
        steps = 20 if args.task.startswith("toy-") else spec(args.task).episode_length
    model_paths = args.model or []  # one path is logged as a string, as before --model could repeat
    logged_model = model_paths[0] if len(model_paths) == 1 else (model_paths or None)
    run_meta = {"task": args.task, "model": logged_model, "planner": args.planner, "horizon": args.horizon,
                "time_limit": args.time_limit, "norm": args.norm, "solver": args.solver, "seed": args.seed,
                "steps": steps, "replan_every": args.replan_every, "trust_region": args.trust_region,
                "solver_process": {n: _isolated(n, args) for n in names}, "retighten": not args.no_retighten,
                "warm_start": args.warm_start, "solver_options": solver_options, "formulation": args.formulation}
    if args.gif:
        check_writable(args.gif, args.force)
    frames = [] if args.gif else None
    try:
        if len(names) == 1:
            res = run_episodes(env, planners[names[0]], episodes=args.episodes, steps=steps, seed=args.seed,
                               replan_every=args.replan_every, out=args.output, force=args.force, meta=run_meta,
                               frames=frames, progress=not args.no_progress)
            print(format_summary(res["summary"], title=f"{args.task} / {args.planner} -> {args.output}"))
            first = res["episodes"][0]
        else:
            if args.gif:
                raise Nn2mipError("--gif records one planner's episode; run it with a single --planner")
            res = run_comparison(env, planners, episodes=args.episodes, steps=steps, seed=args.seed,
                                 replan_every=args.replan_every, out=args.output, force=args.force, meta=run_meta,
                                 progress=not args.no_progress)
            for n in names:
                print(format_summary(res["planners"][n]["summary"], title=f"{args.task} / {n}"))
            print(f"comparison (reference {names[0]}) -> {args.output}")
            for n, c in res["comparison"].items():
                print(f"  {n:<7} " + "  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                for k, v in c.items()))
            first = res["planners"][names[0]]["episodes"][0]
    finally:
        for p in planners.values():
            if hasattr(p, "close"):
                p.close()
    if args.plot:
        from nn2mip.control.plot import plot_episode
        plot_episode(first, args.plot, force=args.force)
        print(f"plot: {args.plot}")
    if args.gif:
        from nn2mip.control.plot import save_gif
        save_gif(frames, args.gif, force=args.force)
        print(f"gif: {args.gif}")
    return 0


def parse_solver_options(items) -> dict:
    """``["cuts=0", "cbc:heur=off", "MIPFocus=2"]`` -> ``{"cuts": 0, "cbc:heur": "off", "MIPFocus": 2}``:
    values that read as integers or floats become numbers, ``true``/``false`` booleans, the rest
    stay strings (the backend converts them to each option's type)."""
    from nn2mip.errors import Nn2mipError

    out = {}
    for item in items or ():
        key, sep, val = str(item).partition("=")
        key, val = key.strip(), val.strip()
        if not sep or not key:
            raise Nn2mipError(f"--solver-option {item!r}: write KEY=VALUE, e.g. --solver-option cuts=0")
        out[key] = _value(val)
    return out


def _value(text: str):
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _isolated(name: str, args) -> bool:
    """Whether planner ``name`` runs in a worker process (``--[no-]solver-process``; default: the MIP only)."""
    return name == "mip" if args.solver_process is None else bool(args.solver_process)


def _planner(name, model, setup, args, kw):
    from nn2mip.control.factory import make_planner

    if _isolated(name, args):
        # the whole planner lives in one worker process, restarted after a crash
        from nn2mip.control.isolated import IsolatedPlanner
        return IsolatedPlanner(make_planner, name, model, setup, timeout=max(60.0, 10 * args.time_limit), **kw)
    return make_planner(name, model, setup, **kw)
