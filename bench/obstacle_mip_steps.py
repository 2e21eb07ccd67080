"""Per-step MIP solves on pushing with obstacles: formulation x horizon at the closed loop's time limit.

The planner of ``examples/push_obstacles.py`` (the obstacle experiment's model, cost, push region,
obstacle rows and MPPI warm start, :func:`nn2mip.experiments.obstacles.build_planner`) plans once
from the start state of each of ``--scenes`` scenes of ``--scene`` with every configuration
``H:formulation`` of ``--configs``, ``--time-limit`` seconds a step. Per configuration: how often
CBC had an incumbent at the limit (its own or the warm start it was given), how often its plan
was taken over the warm start, proved optimal, the
median gap at the limit, and the summed cost under the model of the returned plans (a plan that
could not be made counts as missing). The baseline is the first configuration of each horizon
(costs over different horizons do not compare); the others of that horizon are reported as
ratios of its cost on the scenes both planned. One JSON line per configuration.

    python bench/obstacle_mip_steps.py --model-dir runs/push_obstacles/model --scene wall \\
        --configs 2:bigm,2:sos1,2:ideal,3:bigm --scenes 8 --time-limit 1.0 --margin 40
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch


def planner_for(cfg, model, meta, env, data_path):
    """The MIP of the obstacle experiment on ``env``'s scene (the constraint follows the env)."""
    from nn2mip.control.factory import planner_setup
    from nn2mip.control.obstacles import ObstacleConstraint
    from nn2mip.data import load_dataset
    from nn2mip.experiments.obstacles import build_planner, push_region

    setup = planner_setup(meta, env)
    region = push_region(cfg, env, data_path)
    ds = load_dataset(data_path)
    max_step = np.quantile(np.abs(np.diff(ds.obs, axis=1)).reshape(-1, ds.obs_dim), cfg.max_step_quantile, axis=0)
    con = ObstacleConstraint(env.obstacles, env.body_point_maps(*cfg.body_points), margin=cfg.margin,
                             max_step=max_step, action_points=env.pusher_point_maps(cfg.pusher_points),
                             action_margin=cfg.pusher_margin)
    return build_planner(cfg, "mip", model, setup, region, con, env, cfg.planner_weights["mip"])


def main(argv=None) -> int:
    from nn2mip.experiments.obstacles import ObstaclesConfig, load_model, scene_env

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model-dir", default="runs/push_obstacles/model", help="the obstacle experiment's model folder")
    ap.add_argument("--scene", default="wall")
    ap.add_argument("--configs", default="2:bigm,2:sos1,2:ideal,3:bigm", help="H:formulation, comma-separated")
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--time-limit", type=float, default=1.0)
    ap.add_argument("--margin", type=float, default=40.0)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    configs = [(int(c.split(":")[0]), c.split(":")[1]) for c in a.configs.split(",")]
    bases = {}  # horizon -> the first configuration's costs
    for H, form in configs:
        cfg = ObstaclesConfig(scene=a.scene, horizon=H, time_limit=a.time_limit, margin=a.margin)
        cfg.planner_options["mip"] = {**cfg.planner_options["mip"], "formulation": form}
        model, meta, relus = load_model(os.path.join(a.model_dir, "spectrum"), cfg.relus)
        env = scene_env(cfg)
        env.reset(seed=0)
        planner = planner_for(cfg, model, meta, env, os.path.join(a.model_dir, "push_t.npz"))
        rows = []
        for seed in range(a.scenes):
            obs, _ = env.reset(seed=seed)
            planner.reset()  # reads the scene's obstacles
            t0 = time.perf_counter()
            try:
                planner.plan((obs[None].astype(float), np.zeros((0, 4))), env.goal)
                err = None
            except Exception as exc:  # no incumbent and no feasible warm start: recorded, not hidden
                err = type(exc).__name__
            st = planner.inner.last_stats or {}
            rows.append({"seed": seed, "status": st.get("status"), "source": st.get("plan_source"),
                         "cost": None if err else st.get("model_objective"), "warm": st.get("warm_objective"),
                         "gap": st.get("gap"), "binaries": st.get("constraint_binaries"), "error": err,
                         "seconds": time.perf_counter() - t0})
        costs = {r["seed"]: r["cost"] for r in rows}
        base = bases.setdefault(H, costs)
        both = [s for s in costs if costs[s] is not None and base.get(s) is not None]
        gaps = [r["gap"] for r in rows if r["gap"] is not None]
        print(json.dumps({
            "bench": "obstacle_mip_steps", "scene": a.scene, "horizon": H, "formulation": form,
            "time_limit": a.time_limit, "margin": a.margin, "relus": relus, "scenes": a.scenes,
            "incumbent": sum(r["status"] in ("optimal", "feasible") for r in rows),
            "solver_plan_taken": sum(r["source"] == "solver" for r in rows),
            "optimal": sum(r["status"] == "optimal" for r in rows),
            "no_plan": sum(r["cost"] is None for r in rows),
            "gap_median": float(np.median(gaps)) if gaps else None,
            "obstacle_binaries_median": float(np.median([r["binaries"] for r in rows if r["binaries"] is not None])),
            "cost_ratio_to_first_of_horizon": (float(sum(costs[s] for s in both) / sum(base[s] for s in both)) if both else None),
            "compared_on": len(both), "seconds_median": float(np.median([r["seconds"] for r in rows])),
            "rows": rows, "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                      "load": os.getloadavg()[0]}}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
