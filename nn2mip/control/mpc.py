"""The closed MPC loop: plan, apply the first action(s), observe, re-plan.

:func:`run_episode` runs one episode and returns its log (a JSON-able dict);
:func:`run_episodes` runs several, writing the whole JSON log atomically after every
episode so a crash never loses finished episodes. A planner that raises mid-episode
(solver failure, infeasible MIP, a bug) is logged on that step and the loop goes on
with the previous plan shifted to the current step (``fallback: "shift"``), or a random
action when there is none yet (``fallback: "random"``); each distinct error is also shown
on the console once per episode (a warning of logger ``nn2mip``). A hard solver crash (SIGSEGV)
kills the process unless the planner solves in a child process (``isolate=True``).

History padding: before ``h`` states have been observed the window is filled with
copies of the first observation and ``pad_action`` (default: the middle of the action
box, or the first discrete value), as the planners need a full window.
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque

import numpy as np

from nn2mip.control.base import shift_plan
from nn2mip.fileio import atomic_path, check_writable, to_jsonable

GOAL_STREAM = 7919  # goals of seed s come from default_rng([s, GOAL_STREAM])

logger = logging.getLogger("nn2mip")


_jsonable = to_jsonable


def _pad_action(env, planner, pad_action):
    if pad_action is not None:
        return np.broadcast_to(np.asarray(pad_action, float), (planner.action_dim,)).copy()
    if planner.action_values is not None:
        return np.full(planner.action_dim, planner.action_values[0])
    return (planner.action_low + planner.action_high) / 2


def run_episode(env, planner, goal=None, steps: int = 20, replan_every: int = 1, seed: int | None = None,
                log=None, pad_action=None, frames: list | None = None, observations: list | None = None) -> dict:
    """Run one closed-loop episode of at most ``steps`` steps; return its log.

    Args:
        env: an nn2mip task env (gymnasium API plus ``metrics(obs, goal)``, ``sample_goal``).
        planner: any nn2mip planner (``plan(history, goal)``).
        goal: the goal state; None samples one with ``env.sample_goal(default_rng([seed, GOAL_STREAM]))``.
        replan_every: re-plan every k steps, applying the plan's actions in between.
        log: optional callable given each step's record as it happens.
        frames: a list to append ``env.render()`` images to (for a GIF), or None.
        observations: a list to append every observation to (the first, then one per step),
            or None; closed-loop data aggregation (:mod:`nn2mip.control.aggregate`) reads it.

    The log: ``seed, goal, steps`` (per step: t, action, replanned, seconds, status,
    objective, model_objective, gap, binaries, relu_binaries, plan_source, fallback, error,
    distance), ``final_obs``, ``metrics``
    (``env.metrics`` of the final observation; ``initial_metrics`` of the first),
    ``fallbacks``, ``errors``, ``seconds``.
    """
    if replan_every < 1:
        raise ValueError(f"replan_every must be >= 1; got {replan_every}")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    if goal is None:
        # a stream of its own: tasks that seed reset and sample_goal alike would make goal == start
        goal = env.sample_goal(np.random.default_rng([0 if seed is None else seed, GOAL_STREAM]))
    goal = np.asarray(goal, float)
    if hasattr(env, "set_goal"):
        env.set_goal(goal)
    planner.reset()
    h = planner.history
    pad = _pad_action(env, planner, pad_action)
    s_hist = deque([np.asarray(obs, float)] * h, maxlen=h)
    a_hist = deque([pad] * max(h - 1, 0), maxlen=max(h - 1, 1))
    t_start = time.perf_counter()
    initial_metrics = env.metrics(np.asarray(obs, float), goal)
    records, plan, plan_age = [], None, 0
    reported = set()  # planner errors already shown on the console this episode
    if frames is not None:
        frames.append(env.render())
    if observations is not None:
        observations.append(np.asarray(obs, float))
    for t in range(steps):
        rec = {"t": t, "replanned": False, "fallback": None, "error": None}
        if plan is None or plan_age >= replan_every or plan_age >= len(plan):
            t0 = time.perf_counter()
            planner.last_stats = {}  # so a failed call cannot report the previous step's stats
            try:
                new = planner.plan((np.array(s_hist), np.array(a_hist) if h > 1 else np.zeros((0, planner.action_dim))),
                                   goal)
                plan, plan_age = new, 0
                rec["replanned"] = True
            except Exception as exc:  # logged, and the loop goes on with the old plan
                rec["error"] = f"{type(exc).__name__}: {exc}"
                if plan is not None:
                    plan, plan_age = shift_plan(plan, plan_age), 0
                    rec["fallback"] = "shift"
                else:
                    plan, plan_age = np.asarray(env.sample_action(rng), float).reshape(1, -1), 0
                    rec["fallback"] = "random"
                if rec["error"] not in reported:  # a fallback is never silent; each distinct error once
                    reported.add(rec["error"])
                    what = "a random action" if rec["fallback"] == "random" else "the previous plan, shifted"
                    logger.warning("planner %r failed at step %d of episode seed %s (%s); the episode goes on with "
                                "%s (every fallback is in the log)", planner.name, t, seed, rec["error"], what)
            rec["seconds"] = time.perf_counter() - t0
            st = dict(planner.last_stats or {})
            for k in ("status", "objective", "model_objective", "gap", "best_bound", "binaries", "relu_binaries",
                      "solve_seconds", "iterations", "warm_start", "warm_objective", "plan_source",
                      "region_scale", "rho"):
                if k in st:
                    rec[k] = st[k]
        action = np.asarray(plan[plan_age], float)
        plan_age += 1
        obs, _reward, terminated, truncated, _info = env.step(action)
        obs = np.asarray(obs, float)
        if observations is not None:
            observations.append(obs)
        rec["action"] = action
        try:
            m = env.metrics(obs, goal)
            d = m.get("distance", next((v for v in m.values() if isinstance(v, (float, np.floating))), None))
            rec["distance"] = d
        except Exception as exc:
            rec["distance"] = None
            rec["error"] = (rec["error"] or "") + f" metrics: {type(exc).__name__}: {exc}"
        s_hist.append(obs)
        if h > 1:
            a_hist.append(action)
        records.append(rec)
        if log is not None:
            log(rec)
        if frames is not None:
            frames.append(env.render())
        if terminated or truncated:
            break
    return _jsonable({
        "seed": seed, "goal": goal, "planner": planner.name, "steps": records, "final_obs": obs,
        "initial_metrics": initial_metrics, "metrics": env.metrics(obs, goal), "fallbacks": sum(r["fallback"] is not None for r in records),
        "errors": sum(r["error"] is not None for r in records), "seconds": time.perf_counter() - t_start,
    })


def summarize(episodes: list[dict]) -> dict:
    """Aggregate episode logs: mean/median of each numeric final metric, success rate,
    median and 90th-percentile re-plan seconds, fraction of solves proven optimal,
    fallback and error counts."""
    out = {"episodes": len(episodes)}
    if not episodes:
        return out
    init = [e["initial_metrics"].get("distance") for e in episodes if e.get("initial_metrics")]
    if init and all(v is not None for v in init):
        out["initial_distance_mean"] = float(np.mean(init))
    keys = {k for e in episodes for k, v in e["metrics"].items() if isinstance(v, (int, float, bool))}
    for k in sorted(keys):
        vals = np.array([float(e["metrics"][k]) for e in episodes if e["metrics"].get(k) is not None])
        if len(vals):
            out[f"{k}_mean"] = float(vals.mean())
            out[f"{k}_median"] = float(np.median(vals))
    secs = [r["seconds"] for e in episodes for r in e["steps"] if r.get("replanned") and r.get("seconds") is not None]
    if secs:
        out["step_seconds_median"] = float(np.median(secs))
        out["step_seconds_p90"] = float(np.percentile(secs, 90))
    status = [r.get("status") for e in episodes for r in e["steps"] if r.get("replanned")]
    if any(r.get("gap") is not None or r.get("status") == "optimal" for e in episodes for r in e["steps"]):
        out["optimal_fraction"] = float(np.mean([s == "optimal" for s in status]))
    gaps = [r["gap"] for e in episodes for r in e["steps"] if r.get("gap") is not None]
    if gaps:
        out["gap_median"] = float(np.median(gaps))
    src = [r.get("plan_source") for e in episodes for r in e["steps"] if r.get("plan_source")]
    if src:  # MIP steps whose plan was the warm start (the solver had nothing better in time)
        out["warm_start_plan_fraction"] = float(np.mean([x == "warm_start" for x in src]))
    out["fallbacks"] = int(sum(e["fallbacks"] for e in episodes))
    out["errors"] = int(sum(e["errors"] for e in episodes))
    return out


def format_summary(summary: dict, title: str = "") -> str:
    """A two-column text table of a :func:`summarize` dict."""
    width = max(len(k) for k in summary)
    lines = [title] if title else []
    for k, v in summary.items():
        lines.append(f"  {k:<{width}}  {v:.4g}" if isinstance(v, float) else f"  {k:<{width}}  {v}")
    return "\n".join(lines)


def write_log(path, payload: dict, force: bool = True) -> None:
    """Write ``payload`` as JSON atomically (a reader never sees a half-written file)."""
    with atomic_path(path, force=force) as tmp:
        tmp.write_text(json.dumps(_jsonable(payload), indent=1))


def run_episodes(env, planner, episodes: int = 20, steps: int = 20, seed: int = 0, goals=None,
                 replan_every: int = 1, out=None, force: bool = False, meta: dict | None = None,
                 progress: bool = True, frames: list | None = None, **episode_kw) -> dict:
    """Run ``episodes`` closed-loop episodes (seeds ``seed, seed+1, ...``).

    ``goals``: one goal per episode, or None to sample them per seed. ``out``: a JSON
    path, written atomically after every episode (``force`` to overwrite an existing file
    at the start). ``frames``: a list that receives the first episode's rendered images.
    Returns ``{"meta", "episodes", "summary"}``.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if out is not None:
        check_writable(out, force)
    payload = {"meta": dict(meta or {}), "episodes": [], "summary": {}}
    it = range(episodes)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"{planner.name} episodes", leave=False)
    for k in it:
        goal = None if goals is None else goals[k]
        ep = run_episode(env, planner, goal=goal, steps=steps, replan_every=replan_every, seed=seed + k,
                         frames=frames if k == 0 else None, **episode_kw)
        payload["episodes"].append(ep)
        payload["summary"] = summarize(payload["episodes"])
        if out is not None:
            write_log(out, payload, force=True)
    return payload


def run_comparison(env, planners: dict, episodes: int = 20, steps: int = 20, seed: int = 0, goals=None,
                   replan_every: int = 1, out=None, force: bool = False, meta: dict | None = None,
                   progress: bool = True, reference: str | None = None) -> dict:
    """Several planners on the same seeds and goals, episodes interleaved (episode k of every
    planner before episode k+1) so machine load hits them alike; the JSON log is written
    atomically after every episode. ``reference``: the planner the others are compared to
    (default: the first); ``comparison[name]`` holds the ratio of mean final distances
    ``name / reference`` and the median per-step seconds of each.
    Returns ``{"meta", "planners": {name: {"episodes", "summary"}}, "comparison"}``.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if out is not None:
        check_writable(out, force)
    names = list(planners)
    reference = reference or names[0]
    payload = {"meta": dict(meta or {}), "planners": {n: {"episodes": [], "summary": {}} for n in names},
               "comparison": {}}
    it = range(episodes)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="episodes", leave=False)
    for k in it:
        goal = None if goals is None else goals[k]
        for n in names:
            ep = run_episode(env, planners[n], goal=goal, steps=steps, replan_every=replan_every, seed=seed + k)
            slot = payload["planners"][n]
            slot["episodes"].append(ep)
            slot["summary"] = summarize(slot["episodes"])
        payload["comparison"] = compare(payload["planners"], reference)
        if out is not None:
            write_log(out, payload, force=True)
    return payload


def compare(results: dict, reference: str, key: str = "distance_mean") -> dict:
    """Per planner: its mean final distance, the ratio to ``reference``'s, its median step seconds."""
    ref = results[reference]["summary"].get(key)
    out = {}
    for n, r in results.items():
        v = r["summary"].get(key)
        out[n] = {key: v, "ratio_to_" + reference: (v / ref if v is not None and ref else None),
                  "step_seconds_median": r["summary"].get("step_seconds_median"),
                  "optimal_fraction": r["summary"].get("optimal_fraction")}
    return out
