"""The paper's planning experiments as functions (examples/open_loop.py, closed_loop.py).

* :func:`open_loop` (Fig. 4b): for each model of a spectrum, the trajectory-optimisation
  cost *under the model* reached by each planner from the same initial states and goals,
  at the same horizon and per-plan time budget.
* :func:`closed_loop` (Fig. 5): final task error of MPC episodes in the simulator per
  model and planner at equal per-step time.

Both take ``entries`` from :func:`load_spectrum` (``[(relu_count, model, meta), ...]``)
and return JSON-able dicts of rows; the examples add the command line and the plots.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from nn2mip.control.costs import Cost
from nn2mip.control.factory import make_planner, planner_setup
from nn2mip.control.mpc import GOAL_STREAM
from nn2mip.control.rollout import evaluate
from nn2mip.errors import ModelFileError

TOY_TASKS = ("toy-pwa", "toy-point")


def load_spectrum(directory) -> list[tuple[int, object, dict]]:
    """``[(relu_count, model, meta)]`` of a spectrum directory (``nn2mip.sparsify.Spectrum.save``),
    each model with its own checkpoint metadata merged over the spectrum's."""
    from nn2mip.checkpoint import load_checkpoint

    d = Path(directory)
    index_path = d / "spectrum.json"
    if not index_path.exists():
        raise ModelFileError(f"{d} holds no spectrum (spectrum.json is missing); make one with `nn2mip sparsify`")
    index = json.loads(index_path.read_text())
    out = []
    for name, n in zip(index["files"], index["relu_counts"]):
        model, meta = load_checkpoint(d / name)
        out.append((int(n), model, {**index.get("meta", {}), **meta}))
    return out


def add_spectrum_arguments(ap) -> None:
    """The arguments ``examples/open_loop.py`` and ``examples/closed_loop.py`` share."""
    ap.add_argument("spectrum", help="spectrum directory (nn2mip sparsify -o DIR)")
    ap.add_argument("-o", "--output", required=True, help="output prefix: PREFIX.json and PREFIX.png")
    ap.add_argument("--task", help="task name (default: the spectrum's metadata)")
    ap.add_argument("--planners", default="mip,mppi,cem,gd")
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--norm", choices=("l1", "linf", "l2sq"), default="l1")
    ap.add_argument("--max-relus", type=int, default=None, help="skip models with more ReLUs (MIP too slow)")
    ap.add_argument("--solver", default="cbc")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--force", action="store_true")


def spectrum_run(args, quick_models: int):
    """Check the outputs are writable and load the spectrum for a script built on
    :func:`add_spectrum_arguments`: ``(entries, task, out_json, out_png)``; ``--quick`` keeps
    the ``quick_models`` sparsest models. ``task`` is None when neither ``--task`` nor the
    spectrum's metadata names one."""
    from nn2mip.fileio import check_writable

    out_json, out_png = f"{args.output}.json", f"{args.output}.png"
    check_writable(out_json, args.force)
    check_writable(out_png, args.force)
    entries = load_spectrum(args.spectrum)
    if args.max_relus is not None:
        entries = [e for e in entries if e[0] <= args.max_relus]
    if args.quick:
        entries = entries[-quick_models:]  # the sparsest models: the ones a MIP can solve quickly
    return entries, args.task or entries[0][2].get("task"), out_json, out_png


def make_env(task: str):
    """The simulator of ``task`` (nn2mip.envs.make, or a toy system of nn2mip.control.toy)."""
    if task in TOY_TASKS:
        from nn2mip.control import toy
        return toy.pwa_env() if task == "toy-pwa" else toy.point_mass_env()
    from nn2mip.envs import make
    return make(task)


def problems(env, count: int, history: int, seed: int = 0):
    """``count`` planning problems ``(history window, goal)`` from seeded resets and goals."""
    out = []
    for k in range(count):
        obs, _ = env.reset(seed=seed + k)
        goal = env.sample_goal(np.random.default_rng([seed + k, GOAL_STREAM]))  # as run_episode's goals
        s = np.repeat(np.asarray(obs, float)[None], history, axis=0)
        mid = (np.asarray(env.action_low, float) + np.asarray(env.action_high, float)) / 2
        if getattr(env, "discrete_actions", None) is not None:
            mid = np.full(env.action_dim, float(env.discrete_actions[0]))
        a = np.repeat(mid[None], history - 1, axis=0) if history > 1 else np.zeros((0, env.action_dim))
        out.append(((s, a), np.asarray(goal, float)))
    return out


def _progress(it, desc, on):
    if not on:
        return it
    from tqdm import tqdm
    return tqdm(it, desc=desc, leave=False)


def open_loop(entries, env, planners=("mip", "mppi", "cem", "gd"), *, horizon: int = 5, goals: int = 10,
              time_limit: float = 1.0, cost: Cost | None = None, solver: str = "cbc", seed: int = 0,
              progress: bool = True, action_region=None) -> dict:
    """Rows ``{relus, planner, problem, objective, seconds, status, gap, best_bound}``: each planner's plan
    scored by the same cost under the same model (the MIP's ``objective`` is its plan's
    torch-rollout cost, ``mip_objective`` the solver's; ``best_bound`` the certified lower bound of the
    MIP and of ``bab``, None for the samplers). ``action_region`` (e.g. a
    :class:`~nn2mip.control.region.PushRegion`) restricts every planner's actions alike."""
    cost = cost or Cost()
    rows = []
    for relus, model, meta in _progress(entries, "models", progress):
        setup = planner_setup(meta, env)
        probs = problems(env, goals, setup["history"], seed)
        for name in planners:
            p = make_planner(name, model, setup, horizon=horizon, time_limit=time_limit, cost=cost,
                             solver=solver, seed=seed, action_region=action_region)
            for k, (hist, goal) in enumerate(probs):
                p.reset()
                t0 = time.perf_counter()
                try:
                    plan = p.plan(hist, goal)
                    obj = float(evaluate(model, *hist, plan[None], cost, goal)[0])
                    err = None
                except Exception as exc:  # recorded; one failed solve does not end the sweep
                    obj, err = None, f"{type(exc).__name__}: {exc}"
                st = p.last_stats or {}
                rows.append({"relus": relus, "planner": name, "problem": k, "objective": obj,
                             "seconds": time.perf_counter() - t0, "status": st.get("status"),
                             "gap": st.get("gap"), "mip_objective": st.get("objective") if name == "mip" else None,
                             "error": err, "best_bound": st.get("best_bound")})
    return {"horizon": horizon, "time_limit": time_limit, "norm": cost.norm, "goals": goals, "rows": rows}


def closed_loop(entries, env, planners=("mip", "mppi", "cem", "gd"), *, horizon: int = 5, episodes: int = 20,
                steps: int = 10, time_limit: float = 1.0, cost: Cost | None = None, solver: str = "cbc",
                seed: int = 0, isolate: bool = False, on_result=None, progress: bool = True,
                action_region=None) -> dict:
    """Per (model, planner): MPC episodes from the same seeds and goals; rows hold the
    :func:`~nn2mip.control.mpc.summarize` dict plus ``relus`` and ``planner``.
    ``on_result(result_so_far)`` is called after every (model, planner) pair (for saving);
    ``action_region`` restricts every planner's actions alike (see :func:`open_loop`)."""
    from nn2mip.control.mpc import run_episodes

    cost = cost or Cost()
    result = {"horizon": horizon, "time_limit": time_limit, "episodes": episodes, "steps": steps,
              "norm": cost.norm, "rows": [], "logs": []}
    for relus, model, meta in _progress(entries, "models", progress):
        setup = planner_setup(meta, env)
        for name in planners:
            p = make_planner(name, model, setup, horizon=horizon, time_limit=time_limit, cost=cost,
                             solver=solver, seed=seed, isolate=isolate, action_region=action_region)
            res = run_episodes(env, p, episodes=episodes, steps=steps, seed=seed, progress=False)
            result["rows"].append({"relus": relus, "planner": name, **res["summary"]})
            result["logs"].append({"relus": relus, "planner": name, "episodes": res["episodes"]})
            if on_result is not None:
                on_result(result)
    return result


def table(rows, value: str, planners=None) -> str:
    """A text table: one line per ReLU count, one column per planner, mean of ``value``."""
    planners = planners or sorted({r["planner"] for r in rows})
    relus = sorted({r["relus"] for r in rows}, reverse=True)
    lines = [f"{'relus':>6} " + " ".join(f"{p:>12}" for p in planners)]
    for n in relus:
        cells = []
        for p in planners:
            vals = [r[value] for r in rows if r["relus"] == n and r["planner"] == p and r.get(value) is not None]
            cells.append(f"{np.mean(vals):>12.4g}" if vals else f"{'-':>12}")
        lines.append(f"{n:>6} " + " ".join(cells))
    return "\n".join(lines)
