"""Open loop over the horizon on pushing with obstacles: MIP, BaB, MPPI, CEM and GD at equal time.

Each scene of ``push_t_obstacles`` (seeded resets: start, goal and a gate of two boxes between
them) is one planning problem: every planner plans once from the start toward the scene's goal
with the same per-plan budget, the same model, the same push region and the same obstacle
constraint (the T's body points ``margin`` outside the boxes, the pusher's path outside too, the
predicted T moving at most the data's 99 % quantile per push), built as in the closed loop
(:func:`nn2mip.experiments.obstacles.build_planner`): exact rows in the MIP (CBC), hard in BaB
(zero penetration, infeasible subdomains pruned), a depth penalty of ``--penalty-weight`` for
MPPI, CEM and GD. Every plan is then scored alike under the model:

* ``goal_cost``: the L1 distance of the predicted keypoints to the goal summed over the steps;
* ``penetration``: the plan's largest constraint excess (body or pusher point depth, a move beyond
  ``max_step``) under the model; ``clear``: at most 1e-3 (``ENTER_TOL``);
* ``cost``: ``goal_cost + weight x penalty`` (what the samplers minimise; equal to ``goal_cost``
  for a clear plan) — the cost the ratios compare;
* ``gap`` / ``best_bound``: the certified gap of BaB and the MIP (None for the samplers).

A plan that fails (the MIP with no plan in its limit and no feasible warm start) is an ``error``
row, left out of the ratios and the clear share (counted in ``errors``).

Per horizon the summary holds, per planner, the median cost ratio to MPPI (per problem), its
bootstrap interval of the mean, the share of clear plans and the median gap; and the two targets
at the largest horizon (BaB at least 10 % below MPPI; BaB no worse than the MIP where the MIP
proved its optimum).

The model is bench/formulations.py's 24-ReLU push-T MLP (hidden 12, 12, random push-T pushes:
obstacles change the scene, not the physics of free pushes).

    nice -n 10 python bench/obstacles_open_loop.py --horizons 2,5,10 --scenes 10 --budget 2 \\
        -o results/obstacles_open_loop/summary.json --plot results/obstacles_open_loop/ratios.png
    python bench/obstacles_open_loop.py --quick     # H in {2}, 2 scenes, 0.5 s: a smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/formulations.py: the same model recipe

PLANNERS = ("mip", "bab", "mppi", "cem", "gd")
ENTER_TOL = 1e-3  # as nn2mip.experiments.obstacles: a point deeper than this enters the obstacle
TUNED_MPPI = {"samples": 1000, "noise": 0.05, "temperature": 0.01}  # the pushing experiment's MPPI


def setting(ds, env, budget: float, horizon: int, margin: float = 30.0, quantile: float = 0.99):
    """``(cfg, region, constraint)``: the closed loop's config at ``horizon`` and ``budget``, the push
    region fitted to ``ds`` and the obstacle constraint (its obstacles follow the env's scene)."""
    from nn2mip.control.obstacles import ObstacleConstraint
    from nn2mip.control.region import PushRegion
    from nn2mip.experiments.obstacles import ObstaclesConfig

    cfg = ObstaclesConfig(horizon=horizon, time_limit=budget, margin=margin)
    cfg.planner_options = {**cfg.planner_options, "bab": {"warm_options": dict(TUNED_MPPI)}}
    C, c0 = env.center_map()
    region = PushRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, ds.action_dim), C, c0,
                            quantile=cfg.region_quantile, workspace=env.workspace, end=True)
    region.end_radius = np.full(2, float(cfg.region_end_radius))
    max_step = np.quantile(np.abs(np.diff(ds.obs, axis=1)).reshape(-1, ds.obs_dim), quantile, axis=0)
    constraint = ObstacleConstraint(env.obstacles, env.body_point_maps(*cfg.body_points), margin=cfg.margin,
                                    max_step=max_step, action_points=env.pusher_point_maps(cfg.pusher_points),
                                    action_margin=cfg.pusher_margin)
    return cfg, region, constraint


def score(model, constraint, weight: float, hist, goal, plan) -> dict:
    """One plan under the model: goal cost, penetration, the penalised cost (module doc)."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.rollout import predict

    pred = predict(model, hist[0], hist[1], plan)
    goal_cost = Cost("l1").numpy(pred, goal, plan)
    t = torch.as_tensor(pred[None])
    pen = float(constraint.penalty(t, torch.as_tensor(np.asarray(plan, float)[None]))[0]) / max(constraint.weight, 1e-300)
    depth = float(np.max(constraint.violation(pred, plan)))
    return {"goal_cost": goal_cost, "penetration": depth, "clear": depth <= ENTER_TOL,
            "cost": goal_cost + weight * pen}


def plan_forked(planner, hist, goal, timeout: float = 120.0):
    """``(plan, last_stats)`` of ``planner.plan(hist, goal)`` run in a forked child: CBC has aborted
    in-process here (``double free or corruption``, SIGABRT) on these MIPs, which would end the
    sweep; a dead child is a :class:`RuntimeError` naming its exit code (fork: the built planner is
    shared, a few milliseconds)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child():
        try:
            send.send(("ok", planner.plan(hist, goal), dict(planner.last_stats or {})))
        except Exception as exc:  # the parent records it as the row's error
            send.send(("error", f"{type(exc).__name__}: {exc}", None))

    proc = ctx.Process(target=child, daemon=True)
    proc.start()
    send.close()  # the child's end only: its death reads as end of file here
    got = None
    try:
        if recv.poll(timeout):
            got = recv.recv()
    except EOFError:
        pass
    proc.join(5.0)
    if got is None:
        if proc.is_alive():
            proc.kill()
        raise RuntimeError(f"the planner's process died (exit code {proc.exitcode}): a solver crash")
    if got[0] == "error":
        raise RuntimeError(got[1])
    return got[1], got[2]


def plan_all(model, meta, ds, env, scenes, horizon: int, budget: float, weight: float, planners=PLANNERS,
             seed: int = 0, margin: float = 30.0) -> list[dict]:
    """Every planner once on every scene: a row per plan (module doc)."""
    from nn2mip.control.factory import planner_setup
    from nn2mip.experiments.obstacles import build_planner

    env.reset(seed=scenes[0])
    setup = planner_setup(meta, env)
    cfg, region, constraint = setting(ds, env, budget, horizon, margin=margin)
    cfg.seed = seed
    rows = []
    for name in planners:
        w = cfg.planner_weights.get(name, weight)
        p = build_planner(cfg, name, model, setup, region, constraint, env, w)
        for s in scenes:
            obs, _ = env.reset(seed=s)
            goal = env.sample_goal(None)
            p.reset()  # the scene's obstacles (ScenePlanner), no warm start
            constraint.set_polygons(env.obstacles)
            hist = (np.asarray(obs, float)[None], np.zeros((0, env.action_dim)))
            t0 = time.perf_counter()
            row = {"planner": name, "scene": int(s), "horizon": horizon}
            try:
                plan, st = plan_forked(p, hist, goal) if name == "mip" else (p.plan(hist, goal), p.last_stats)
                row.update(score(model, constraint, weight, hist, goal, plan))
            except Exception as exc:  # recorded: one failed plan does not end the sweep
                row["error"] = f"{type(exc).__name__}: {exc}"[:300]
                st = {}
            st = st or {}
            row.update(seconds=round(time.perf_counter() - t0, 3), status=st.get("status"), gap=st.get("gap"),
                       best_bound=st.get("best_bound"))
            rows.append(row)
    return rows


def summarize(rows: list[dict], reference: str = "mppi", boot: int = 2000, seed: int = 0) -> dict:
    """Per planner: the per-scene ratio of its ``cost`` to ``reference``'s (median, mean and a bootstrap
    interval of the mean), the share of clear plans, the median gap and seconds, errors."""
    rng = np.random.default_rng(seed)
    ref = {r["scene"]: r.get("cost") for r in rows if r["planner"] == reference}
    out = {}
    for name in dict.fromkeys(r["planner"] for r in rows):
        own = [r for r in rows if r["planner"] == name]
        ok = [r for r in own if r.get("cost") is not None]
        rs = np.array([r["cost"] / ref[r["scene"]] for r in ok if ref.get(r["scene"]) not in (None, 0.0)], float)
        gaps = [r["gap"] for r in own if r.get("gap") is not None]
        entry = {"plans": len(own), "errors": len(own) - len(ok),
                 "clear_share": float(np.mean([r["clear"] for r in ok])) if ok else None,
                 "cost_median": float(np.median([r["cost"] for r in ok])) if ok else None,
                 "goal_cost_median": float(np.median([r["goal_cost"] for r in ok])) if ok else None,
                 "seconds_median": float(np.median([r["seconds"] for r in own])),
                 "gap_median": float(np.median(gaps)) if gaps else None,
                 "optimal_share": float(np.mean([r.get("status") == "optimal" for r in own]))}
        if rs.size:
            means = rs[rng.integers(0, rs.size, (boot, rs.size))].mean(1)
            entry.update({"ratio_to_" + reference + "_median": float(np.median(rs)),
                          "ratio_to_" + reference + "_mean": float(rs.mean()),
                          "ratio_mean_interval_95": [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))]})
        out[name] = entry
    return out


def targets(rows: list[dict], horizon: int, reference: str = "mppi") -> dict:
    """At ``horizon``: BaB's cost at least 10 % below ``reference``'s (median per-scene ratio <= 0.9), and
    no worse than the MIP's on every scene where the MIP proved its optimum (within 1e-6 relative)."""
    at = [r for r in rows if r["horizon"] == horizon]
    summ = summarize(at, reference)
    bab, mip = summ.get("bab"), {r["scene"]: r for r in at if r["planner"] == "mip"}
    if not bab or "ratio_to_" + reference + "_median" not in bab:
        return {"evaluated": False}
    ratio = bab["ratio_to_" + reference + "_median"]
    proved = [r["scene"] for r in mip.values() if r.get("status") == "optimal" and r.get("cost") is not None]
    bab_rows = {r["scene"]: r for r in at if r["planner"] == "bab"}
    worse = [s for s in proved if bab_rows.get(s, {}).get("cost") is None
             or bab_rows[s]["cost"] > mip[s]["cost"] * (1 + 1e-6) + 1e-9]
    bab_vs_mip = [bab_rows[s]["cost"] / mip[s]["cost"] for s in mip if bab_rows.get(s, {}).get("cost") is not None
                  and mip[s].get("cost")]
    return {"evaluated": True, "horizon": horizon, "bab_ratio_to_" + reference + "_median": ratio,
            "ten_percent_below": bool(ratio <= 0.9), "mip_proved_scenes": proved, "bab_worse_than_proved_mip": worse,
            "bab_to_mip_ratio_median": float(np.median(bab_vs_mip)) if bab_vs_mip else None,
            "met": bool(ratio <= 0.9 and not worse)}


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    fig, (ax, bx, cx) = plt.subplots(1, 3, figsize=(14, 4))
    hs = [c["horizon"] for c in result["cases"]]
    for k, name in enumerate(result["planners"]):
        med, lo, hi, clear = [], [], [], []
        for c in result["cases"]:
            e = c["summary"].get(name, {})
            med.append(e.get("ratio_to_mppi_mean", np.nan))
            iv = e.get("ratio_mean_interval_95", [np.nan, np.nan])
            lo.append(med[-1] - iv[0])
            hi.append(iv[1] - med[-1])
            clear.append(e.get("clear_share") if e.get("clear_share") is not None else np.nan)
        ax.errorbar(np.array(hs) + 0.08 * (k - 2), med, yerr=[lo, hi], marker="o", capsize=3, label=name, color=f"C{k}")
        bx.plot(hs, clear, marker="o", label=name, color=f"C{k}")
        gaps = [c["summary"].get(name, {}).get("gap_median") for c in result["cases"]]
        if any(g is not None for g in gaps):
            cx.plot(hs, [np.nan if g is None else g for g in gaps], marker="o", label=name, color=f"C{k}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(0.9, color="0.5", lw=0.8, ls=":")
    ax.set_xlabel("horizon H")
    ax.set_ylabel("cost / MPPI's (mean, 95 % interval)")
    fig.suptitle(f"push_t_obstacles open loop, {result['model']['relus']} ReLUs, {result['budget']:g} s per plan", y=1.02)
    ax.legend(fontsize=8)
    bx.set_xlabel("horizon H")
    bx.set_ylabel("share of plans clear (under the model)")
    bx.set_ylim(-0.05, 1.05)
    bx.legend(fontsize=8)
    cx.set_xlabel("horizon H")
    cx.set_ylabel("certified relative gap (median)")
    cx.legend(fontsize=8)
    save_figure(fig, path)


def resummarize(output: Path, rows_path: Path, plot_path=None) -> dict:
    """The summaries and targets of ``output`` recomputed from the rows at ``rows_path`` (after a change
    to :func:`summarize` or :func:`targets`; the plans are not redone)."""
    from nn2mip.experiments.demo.common import write_json

    result, rows = json.loads(output.read_text()), json.loads(rows_path.read_text())
    for c in result["cases"]:
        c["summary"] = summarize([r for r in rows if r["horizon"] == c["horizon"]])
    result["targets"] = targets(rows, result["cases"][-1]["horizon"])
    result["targets_by_horizon"] = {str(c["horizon"]): targets(rows, c["horizon"]) for c in result["cases"]}
    write_json(output, result)
    if plot_path:
        plot(result, plot_path)
    return result


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizons", default="2,5,10")
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--budget", type=float, default=2.0, help="seconds per plan, every planner")
    ap.add_argument("--planners", default=",".join(PLANNERS))
    ap.add_argument("--penalty-weight", type=float, default=100.0, help="the samplers' penalty per unit of depth")
    ap.add_argument("--transitions", type=int, default=3000)
    ap.add_argument("--train-seconds", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scene", default="gate",
                    help="push_t_obstacles' scene preset: gate (default), narrow_gate, offset_gate, wall")
    ap.add_argument("--margin", type=float, default=30.0, help="how far the T's body points stay outside the obstacles")
    ap.add_argument("--clearance", type=float, default=None,
                    help="how far start and goal keep from the obstacles (default: the env's; above --margin, "
                         "no start lies inside the margin already)")
    ap.add_argument("--quick", action="store_true", help="H=2, 2 scenes, 0.5 s, 3 s of training")
    ap.add_argument("-o", "--output", help="write the JSON here (atomically; after every horizon)")
    ap.add_argument("--rows", help="also write every plan's row here (JSON)")
    ap.add_argument("--plot", help="write the ratio-against-horizon figure here (PNG)")
    ap.add_argument("--resummarize", action="store_true",
                    help="no planning: recompute the summaries, targets and figure of --output from --rows")
    args = ap.parse_args(argv)
    if args.resummarize:
        return resummarize(Path(args.output), Path(args.rows), args.plot and Path(args.plot))
    if args.quick:
        args.horizons, args.scenes, args.budget, args.train_seconds = "2", 2, 0.5, 3.0
    torch.set_num_threads(1)
    from formulations import push_model

    from nn2mip.envs import make
    from nn2mip.experiments.demo.common import write_json
    from nn2mip.train import checkpoint_meta

    t0 = time.perf_counter()
    model, ds, epochs = push_model(args.transitions, args.train_seconds, args.seed)
    meta = checkpoint_meta(model, ds, None)
    env = make("push_t_obstacles", n_obstacles=2, scene=args.scene,
               **({} if args.clearance is None else {"clearance": args.clearance}))
    planners = tuple(p for p in args.planners.split(",") if p)
    scenes = list(range(args.seed, args.seed + args.scenes))
    result = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0],
                          "note": "2 CPU cores shared with other jobs; one thread per planner"},
              "model": {"relus": 24, "hidden": [12, 12], "epochs": epochs, "transitions": args.transitions},
              "budget": args.budget, "penalty_weight": args.penalty_weight, "scene": args.scene,
              "margin": args.margin, "clearance": env.clearance, "scenes": scenes, "planners": planners,
              "cases": [], "targets": {}}
    all_rows = []
    for h in (int(x) for x in args.horizons.split(",")):
        rows = plan_all(model, meta, ds, env, scenes, h, args.budget, args.penalty_weight, planners, args.seed,
                        margin=args.margin)
        all_rows += rows
        case = {"horizon": h, "summary": summarize(rows)}
        result["cases"].append(case)
        result["targets"] = targets(all_rows, h)  # at the largest horizon so far
        result["targets_by_horizon"] = {str(c["horizon"]): targets(all_rows, c["horizon"]) for c in result["cases"]}
        result["seconds"] = round(time.perf_counter() - t0, 1)
        print(f"H={h}: " + ", ".join(f"{n} {e.get('ratio_to_mppi_median', float('nan')):.3f} clear "
                                     f"{e['clear_share'] if e['clear_share'] is not None else float('nan'):.2f}"
                                     for n, e in case["summary"].items()), file=sys.stderr, flush=True)
        if args.output:
            write_json(Path(args.output), result)
        if args.rows:
            write_json(Path(args.rows), all_rows)
        if args.plot:
            plot(result, Path(args.plot))
    print(json.dumps(result, indent=1, default=str))
    return result


if __name__ == "__main__":
    main()
