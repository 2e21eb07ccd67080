"""Stage 4 of a pushing run (Fig. 4b): the L1 cost under each model that each planner reaches from
the closed loop's first states toward its goals.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.data import region_from_data
from nn2mip.experiments.push.planners import build_planners, close_planners, load_models
from nn2mip.experiments.push.records import jsonable, machine, say, write_result


def stage_openloop(cfg: Config, run: Path, out: Path, ds, force: bool) -> dict:
    """Fig. 4b: the trajectory-optimisation cost under each model reached by each planner from
    the same states toward the same goals (the closed loop's first step), at the same
    horizon, budget and region; the MIP's own gap and status alongside."""
    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make

    path = out / "open_loop.json"
    if path.exists() and not force:
        say(f"4/4 open loop: {path} exists (pass --force to redo it)")
        return json.loads(path.read_text())
    env = make("push_t")
    region = region_from_data(ds, env, cfg.region_quantile, cfg.region_end_radius, cfg.region_max_push)
    entries = load_models(cfg, run)
    say(f"4/4 open loop: {', '.join(cfg.planners)} on {list(cfg.models)} ReLUs, {cfg.openloop_goals} problems, "
        f"horizon {cfg.horizon}, {cfg.time_limit:g} s a plan")
    res = {"config": jsonable(asdict(cfg)), "machine": machine(), "horizon": cfg.horizon,
           "time_limit": cfg.time_limit, "goals": cfg.openloop_goals, "norm": "l1", "rows": []}
    for n in cfg.models:
        model, meta = entries[n]
        setup = planner_setup(meta, env)
        planners = build_planners(cfg, cfg.planners, model, setup, region)
        if cfg.openloop_long_limit and n in cfg.full_models and "mip" in cfg.planners:
            long_cfg = Config(**{**asdict(cfg), "time_limit": cfg.openloop_long_limit})
            planners[f"mip_{cfg.openloop_long_limit:g}s"] = build_planners(long_cfg, ("mip",), model, setup, region)["mip"]
        try:
            openloop_rows(cfg, env, model, setup, planners, n, res["rows"])
        finally:
            close_planners(planners)
        say(f"    {n} ReLUs: " + ", ".join(
            f"{p} {np.mean([r['objective'] for r in res['rows'] if r['relus'] == n and r['planner'] == p and r['objective'] is not None]):.1f}"
            for p in planners))
        write_result(path, res)
    return res


def openloop_rows(cfg: Config, env, model, setup, planners: dict, n: int, rows: list) -> None:
    """Every planner once on each open-loop problem (the closed loop's first states and goals)."""
    from nn2mip.control.rollout import evaluate
    from nn2mip.experiments.spectra import problems

    for k, (hist, goal) in enumerate(problems(env, cfg.openloop_goals, setup["history"], 1000 + cfg.seed)):
        for name, p in planners.items():
            p.reset()
            t0 = time.perf_counter()
            try:
                plan = p.plan(hist, goal)
                obj, err = float(evaluate(model, *hist, plan[None], p.cost, goal)[0]), None
            except Exception as exc:  # recorded; one failed solve does not end the sweep
                obj, err = None, f"{type(exc).__name__}: {exc}"
            st = p.last_stats or {}
            rows.append({"relus": n, "planner": name, "problem": k, "objective": obj,
                         "seconds": time.perf_counter() - t0, "status": st.get("status"),
                         "gap": st.get("gap"), "best_bound": st.get("best_bound"),
                         "binaries": st.get("binaries"), "plan_source": st.get("plan_source"), "error": err})
