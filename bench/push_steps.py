"""MIP step time and optimality on pushing: solver options, warm starts, gap and horizon.

The pushing step-time target: the median MIP step under 1 s with CBC at <= 24 ReLUs, and the
fraction of steps solved to optimality. This replays the closed-loop states the MIP planner
visited in ``examples/push_experiment.py`` (``RUN/episodes_relu{N}_h2.json``: each episode's
recorded pushes re-run in the simulator from its reset seed, which reproduces them exactly)
and re-plans every state with each candidate configuration, in the same run, interleaved
state by state so machine load hits them alike. The planner is built exactly as the
experiment builds it: ``make_planner("mip", ...)`` with the push region (end radius 25), the
MPPI warm start (1000 samples, 0.2 s of the step) and the L1 cost.

Per step it records wall seconds (set_initial + warm start + solve), this process's CPU
seconds over the step (CBC runs single-threaded in-process: a load-independent measure on a
shared machine), CBC's status, gap, objective and bound, and the binaries. "optimal" is CBC's
status: the gap closed to the candidate's relative ``gap`` (1e-4 unless stated).

Candidates (``--candidates``; the first is the reference of the ratios):

* ``baseline``: today's defaults (CBC defaults, gap 1e-4, MPPI warm start)
* ``cuts0`` / ``cuts2``: CBC cut level off / aggressive; ``nopre``: preprocessing off
* ``noheur``: cuts off and CBC's root heuristics off (``cbc:heur off``): the MPPI warm start
  is the incumbent, CBC only branches; ``noheur_nowarm``: the same without a warm start
* ``noheur_gap1e-2``: as ``noheur`` with relative gap 1e-2
* ``noheur_tl0.8``: as ``noheur`` with a 0.8 s limit
* ``region_bounds``: the push region's action box at every step (from the propagated state
  bounds), not only at step 0, for tighter big-M (``noheur`` options)
* ``noheur_lp``: as ``noheur`` with LP bound tightening (``LpBounds``, triangle relaxation)
  after the symbolic bounds of every step
* ``linf``: as ``noheur`` with the L-infinity cost (another objective: its optimum differs)

    python bench/push_steps.py -o results/push/steps_bench.json          # ~12 min on 2 shared cores
    python bench/push_steps.py --quick -o /tmp/steps_quick.json          # ~1 min
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

NOHEUR = {"cuts": 0, "cbc:heur": "off"}
CANDIDATES = {
    "baseline": {},
    "cuts0": {"solver_options": {"cuts": 0}},
    "cuts2": {"solver_options": {"cuts": 2}},
    "nopre": {"solver_options": {"preprocess": 0}},
    "noheur": {"solver_options": NOHEUR},
    "noheur_nowarm": {"solver_options": NOHEUR, "warm_start": None},
    "noheur_gap1e-2": {"solver_options": NOHEUR, "gap": 1e-2},
    "noheur_tl0.8": {"solver_options": NOHEUR, "time_limit": 0.8},
    "region_bounds": {"solver_options": NOHEUR, "region_bounds": True},
    "linf": {"solver_options": NOHEUR, "norm": "linf"},
    "noheur_lp": {"solver_options": NOHEUR, "lp_bounds": True},
}
# (relus, horizon) -> candidates run there (H=2 never proved optimality in 20 s, so few there)
PLAN = {
    (24, 1): ["baseline", "cuts0", "cuts2", "nopre", "noheur", "noheur_nowarm", "noheur_gap1e-2",
              "noheur_tl0.8", "linf", "noheur_lp"],
    (24, 2): ["baseline", "noheur", "noheur_gap1e-2", "region_bounds", "noheur_lp"],
    (18, 1): ["baseline", "cuts0", "noheur", "noheur_gap1e-2", "noheur_tl0.8"],
    (18, 2): ["baseline", "noheur", "region_bounds"],
    (15, 1): ["baseline", "cuts0", "noheur", "noheur_gap1e-2", "noheur_tl0.8"],
    (15, 2): ["baseline", "noheur", "region_bounds"],
    (15, 3): ["baseline", "noheur"],
}


def region_box(region, lo, hi):
    """The push region's action box for a state known only to lie in ``[lo, hi]``: the
    centre ``C y + c0`` over the box, widened by the start radius (start) and the reach of
    the end (end). Sound: the region rows in the MIP imply it."""
    C = region.C
    cp, cm = np.maximum(C, 0), np.minimum(C, 0)
    clo, chi = cp @ lo + cm @ hi + region.c0, cp @ hi + cm @ lo + region.c0
    alo, ahi = region.action_low.copy(), region.action_high.copy()
    reach = region.radius + (region.max_push if region.max_push is not None else np.inf)
    if region.end_radius is not None:
        reach = np.minimum(reach, region.end_radius)
    s, e = region.start, region.end
    alo[s], ahi[s] = np.maximum(alo[s], clo - region.radius), np.minimum(ahi[s], chi + region.radius)
    alo[e], ahi[e] = np.maximum(alo[e], clo - reach), np.minimum(ahi[e], chi + reach)
    return alo, np.maximum(ahi, alo)


def region_bounds_planner(planner, region):
    """Wrap ``planner.program.set_initial`` so every step t >= 1 gets the region's box from
    the state bounds of the previous build (H - 1 extra builds per step)."""
    prog = planner.program
    plain = prog.set_initial

    def set_initial(states, actions=None, retighten=True):
        plain(states, actions, retighten=retighten)
        for t in range(1, prog.H):
            lo, hi = prog.state_bounds_per_step
            prog.action_bounds_at[t] = region_box(region, lo[t], hi[t])
            plain(states, actions, retighten=retighten)

    prog.set_initial = set_initial
    return planner


def cpu_timed(planner):
    """Record this process's CPU seconds of the planner's ``set_initial`` (the rebuild) and
    ``solve`` calls in ``planner.cpu`` (CBC runs in-process, single-threaded): with the
    warm-start budget they estimate the step on an unloaded core (see ``estimate``)."""
    prog = planner.program
    planner.cpu = {"build": 0.0, "solve": 0.0}
    for name, key in (("set_initial", "build"), ("solve", "solve")):
        inner = getattr(prog, name)

        def timed(*a, _inner=inner, _key=key, **kw):
            c0 = time.process_time()
            try:
                return _inner(*a, **kw)
            finally:
                planner.cpu[_key] += time.process_time() - c0

        setattr(prog, name, timed)
    return planner


def replay_states(env, episode) -> tuple[list, float]:
    """The states the recorded episode visited (before each push), and the largest deviation
    of the replayed final observation from the recorded one (0: an exact replay)."""
    obs, _ = env.reset(seed=episode["seed"])
    env.set_goal(np.asarray(episode["goal"], float)) if hasattr(env, "set_goal") else None
    states = []
    for r in episode["steps"]:
        states.append(np.asarray(obs, float))
        obs, *_ = env.step(np.asarray(r["action"], float))
    return states, float(np.max(np.abs(np.asarray(obs, float) - np.asarray(episode["final_obs"], float))))


def build(name, model, setup, region, horizon, time_limit, warm_time):
    from nn2mip.control import Cost
    from nn2mip.control.factory import make_planner

    spec = dict(CANDIDATES[name])
    norm = spec.pop("norm", "l1")
    rb = spec.pop("region_bounds", False)
    tl = spec.pop("time_limit", time_limit)
    kw = {"warm_start": "mppi", **spec}
    if kw.pop("lp_bounds", False):
        from nn2mip.passes import IntervalBounds, LpBounds, StableRelu, SymbolicBounds

        kw["compile_options"] = {"step_passes": [IntervalBounds(reset=True), SymbolicBounds(), LpBounds(),
                                                 StableRelu()]}
    if kw["warm_start"] == "mppi":
        kw["warm_planner"] = make_planner("mppi", model, setup, horizon=horizon, time_limit=warm_time, seed=0,
                                          action_region=region, cost=Cost(norm), noise=0.05, temperature=0.01,
                                          samples=1000)
    p = make_planner("mip", model, setup, horizon=horizon, time_limit=tl, seed=0, action_region=region,
                     cost=Cost(norm), **kw)
    return cpu_timed(region_bounds_planner(p, region) if rb else p)


def estimate(rows, budget: float, warm_time: float) -> dict:
    """The step on an unloaded core, from a run with a long wall limit: the warm-start budget
    plus the CPU seconds of the rebuild and of CBC (at least the step's whole CPU time). A step
    counts as optimal within ``budget`` when CBC proved it and the estimate fits; the others
    would stop at the budget."""
    est = np.array([max(r["cpu_seconds"], warm_time + r["cpu_build"] + r["cpu_solve"]) for r in rows])
    ok = np.array([r["status"] == "optimal" for r in rows]) & (est <= budget)
    return {"budget": budget, "optimal_within_budget_fraction": float(np.mean(ok)),
            "step_seconds_median_estimate": float(np.median(np.where(ok, est, budget))),
            "optimal_cpu_seconds_median": float(np.median(est[[r["status"] == "optimal" for r in rows]]))
            if any(r["status"] == "optimal" for r in rows) else None}


def summarize(rows, budget=None, warm_time=0.2) -> dict:
    sec = np.array([r["seconds"] for r in rows])
    cpu = np.array([r["cpu_seconds"] for r in rows])
    gaps = np.array([r["gap"] for r in rows if r["gap"] is not None])
    return {"steps": len(rows), "step_seconds_median": float(np.median(sec)),
            "step_seconds_p90": float(np.quantile(sec, 0.9)), "cpu_seconds_median": float(np.median(cpu)),
            "under_1s_fraction": float(np.mean(sec < 1.0)),
            "optimal_fraction": float(np.mean([r["status"] == "optimal" for r in rows])),
            "gap_median": float(np.median(gaps)) if gaps.size else None,
            "objective_mean": float(np.mean([r["model_objective"] for r in rows])),
            "regret_mean": float(np.mean([r["regret"] for r in rows])),
            "best_fraction": float(np.mean([r["regret"] <= 1e-6 * (1 + r["best_known"]) for r in rows])),
            "binaries_median": float(np.median([r["binaries"] for r in rows])),
            "cpu_solve_seconds_median": float(np.median([r["cpu_solve"] for r in rows])),
            "cpu_build_seconds_median": float(np.median([r["cpu_build"] for r in rows])),
            "warm_start_plan_fraction": float(np.mean([r["plan_source"] == "warm_start" for r in rows])),
            **({"unloaded_estimate": estimate(rows, budget, warm_time)} if budget else {})}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default=str(ROOT / "runs/push_exp"), help="push_experiment run directory")
    ap.add_argument("--goals", type=int, default=4, help="recorded episodes (goals) per model")
    ap.add_argument("--states", type=int, default=5, help="recorded states per episode (the first ones)")
    ap.add_argument("--time-limit", type=float, default=1.0)
    ap.add_argument("--warm-time", type=float, default=0.2, help="seconds of the step for the MPPI warm start")
    ap.add_argument("--long-limit", type=float, default=None,
                    help="run every candidate with this wall limit instead and estimate the --time-limit step on "
                         "an unloaded core from CPU seconds (for a loaded machine; see estimate())")
    ap.add_argument("--models", default=None, help="ReLU counts, e.g. 24,15 (default: 24,18,15)")
    ap.add_argument("--horizons", default=None, help="e.g. 1,2 (default: those of PLAN)")
    ap.add_argument("--candidates", default=None, help="comma list; default: PLAN per (model, horizon)")
    ap.add_argument("--quick", action="store_true", help="24 ReLUs, H=1, 2 goals x 2 states, 3 candidates")
    ap.add_argument("-o", "--output", required=True, help="JSON path (a PNG of it is written beside it)")
    ap.add_argument("--replot", action="store_true", help="only redraw the PNG of an existing --output JSON")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from nn2mip.control.factory import planner_setup
    from nn2mip.data import load_dataset
    from nn2mip.envs import make
    from nn2mip.experiments.common import machine
    from nn2mip.experiments.push.config import Config
    from nn2mip.experiments.push.data import region_from_data
    from nn2mip.experiments.spectra import load_spectrum
    from nn2mip.fileio import atomic_path, check_writable

    out = Path(args.output)
    if args.replot:
        plot(json.loads(out.read_text()), out.with_suffix(".png"), force=True)
        return {}
    check_writable(out, args.force)
    plan = dict(PLAN)
    budget = None
    if args.long_limit:
        budget, args.time_limit = args.time_limit, args.long_limit
    if args.quick:
        plan = {(24, 1): ["baseline", "noheur", "noheur_gap1e-2"]}
        args.goals, args.states = 2, 2
    if args.models:
        keep = {int(x) for x in args.models.split(",")}
        plan = {k: v for k, v in plan.items() if k[0] in keep}
    if args.horizons:
        keep = {int(x) for x in args.horizons.split(",")}
        plan = {k: v for k, v in plan.items() if k[1] in keep}
    if args.candidates:
        names = args.candidates.split(",")
        bad = [n for n in names if n not in CANDIDATES]
        if bad:
            raise SystemExit(f"unknown candidates {bad}; choose among {', '.join(CANDIDATES)}")
        plan = {k: names for k in plan}
    run = Path(args.run)
    cfg = Config()
    ds = load_dataset(run / "push_t.npz")
    env = make("push_t")
    region = region_from_data(ds, env, cfg.region_quantile, cfg.region_end_radius)
    spectrum = {n: (m, meta) for n, m, meta in load_spectrum(run / "spectrum")}
    t_start = time.perf_counter()
    mach = {**machine(), "cpus": os.cpu_count(), "load_average_at_start": list(os.getloadavg()),
            "note": "2 CPU cores shared with other engineers' jobs; candidates interleaved state by state"}
    result = {"case": "push_steps", "machine": mach,
              "scale": {"goals": args.goals, "states_per_goal": args.states, "time_limit": args.time_limit,
                        "warm_time": args.warm_time, "region": region.describe(), "run": str(run),
                        "long_limit_budget": budget,
                        "states_from": "episodes_relu{N}_h2.json (MIP planner), replayed in the simulator"},
              "optimal_means": "CBC status optimal: relative gap <= the candidate's gap (1e-4 unless named gap1e-2)",
              "candidates": {k: {kk: (vv if not isinstance(vv, dict) else dict(vv)) for kk, vv in v.items()}
                             for k, v in CANDIDATES.items()},
              "cases": []}
    print(json.dumps({"case": "machine", **mach}), flush=True)
    for (n, horizon), names in plan.items():
        model, meta = spectrum[n]
        setup = planner_setup(meta, env)
        log = json.loads((run / f"episodes_relu{n}_h2.json").read_text())
        episodes = log["planners"]["mip"]["episodes"][:args.goals]
        planners = {c: build(c, model, setup, region, horizon, args.time_limit, args.warm_time) for c in names}
        rows = {c: [] for c in names}
        replay_dev = 0.0
        for ep in episodes:
            states, dev = replay_states(env, ep)
            replay_dev = max(replay_dev, dev)
            goal = np.asarray(ep["goal"], float)
            for p in planners.values():
                p.reset()
            for k, s in enumerate(states[:args.states]):
                step = {}
                for c, p in planners.items():  # interleaved: load hits every candidate alike
                    t0, c0 = time.perf_counter(), time.process_time()
                    p.cpu.update(build=0.0, solve=0.0)
                    try:
                        p.plan((s[None], np.zeros((0, 4))), goal)
                        err = None
                    except Exception as exc:  # recorded; one failed step does not end the bench
                        err = f"{type(exc).__name__}: {exc}"
                    st = p.last_stats or {}
                    step[c] = {"goal_seed": ep["seed"], "t": k, "seconds": time.perf_counter() - t0,
                               "cpu_seconds": time.process_time() - c0, "status": st.get("status"),
                               "gap": st.get("gap"), "objective": st.get("objective"),
                               "best_bound": st.get("best_bound"), "model_objective": st.get("model_objective"),
                               "solve_seconds": st.get("solve_seconds"), "binaries": st.get("binaries"),
                               "plan_source": st.get("plan_source"), "error": err,
                               "cpu_build": p.cpu["build"], "cpu_solve": p.cpu["solve"]}
                # regret against the best plan any same-objective candidate found for this state
                l1 = [c for c in names if CANDIDATES[c].get("norm", "l1") == "l1"
                      and step[c]["model_objective"] is not None]
                best = min((step[c]["model_objective"] for c in l1), default=np.nan)
                for c in names:
                    r = step[c]
                    ref = best if c in l1 else r["model_objective"]
                    r["best_known"] = ref
                    r["regret"] = (r["model_objective"] - ref) if r["model_objective"] is not None else np.nan
                    rows[c].append(r)
        case = {"relus": n, "horizon": horizon, "replay_max_deviation": replay_dev,
                "summary": {c: summarize([r for r in rows[c] if r["error"] is None], budget, args.warm_time)
                            for c in names},
                "errors": {c: sum(r["error"] is not None for r in rows[c]) for c in names},
                "steps": {c: [[r[k] for k in ("goal_seed", "t", "seconds", "cpu_seconds", "status", "gap",
                                              "model_objective", "best_bound", "binaries", "plan_source", "cpu_build", "cpu_solve", "error")]
                              for r in rows[c]] for c in names}}
        ref = case["summary"][names[0]]
        case["ratios_vs_" + names[0]] = {
            c: {"step_seconds_median": s["step_seconds_median"] / ref["step_seconds_median"],
                "cpu_seconds_median": s["cpu_seconds_median"] / ref["cpu_seconds_median"],
                "objective_mean": s["objective_mean"] / ref["objective_mean"]}
            for c, s in case["summary"].items()}
        result["cases"].append(case)
        print(json.dumps({"case": "steps", "relus": n, "horizon": horizon, "summary": case["summary"],
                          "ratios": case["ratios_vs_" + names[0]]}), flush=True)
        for p in planners.values():
            if hasattr(p, "close"):
                p.close()
    result["step_keys"] = ["goal_seed", "t", "seconds", "cpu_seconds", "status", "gap", "model_objective",
                           "best_bound", "binaries", "plan_source", "cpu_build", "cpu_solve", "error"]
    result["machine"]["load_average_at_end"] = list(os.getloadavg())
    result["seconds"] = time.perf_counter() - t_start
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, force=args.force) as tmp:
        tmp.write_text(json.dumps(_jsonable(result), indent=1))
    plot(result, out.with_suffix(".png"), force=args.force)
    return result


def plot(result: dict, path: Path, force: bool = False) -> None:
    """Per (ReLUs, horizon): each candidate's optimal fraction (bars) and median step seconds
    (dots; the unloaded estimate instead when the run has one), the 1 s target as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.fileio import atomic_path

    cases = result["cases"]
    fig, axes = plt.subplots(1, len(cases), figsize=(3.2 * len(cases), 3.6), squeeze=False)
    for ax, case in zip(axes[0], cases):
        names = list(case["summary"])
        summ = [case["summary"][c] for c in names]
        est = [s.get("unloaded_estimate") for s in summ]
        opt = [e["optimal_within_budget_fraction"] if e else s["optimal_fraction"] for s, e in zip(summ, est)]
        sec = [e["step_seconds_median_estimate"] if e else s["step_seconds_median"] for s, e in zip(summ, est)]
        x = np.arange(len(names))
        ax.bar(x, opt, color="tab:blue", alpha=0.6, label="optimal fraction")
        ax2 = ax.twinx()
        ax2.plot(x, sec, "o", color="tab:red", label="median step [s]")
        ax2.axhline(1.0, color="tab:red", lw=0.8, ls="--")
        ax.set_ylim(0, 1.05)
        ax2.set_ylim(0, max(1.2, max(sec) * 1.1))
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
        ax.set_title(f"{case['relus']} ReLUs, H={case['horizon']}", fontsize=9)
        if ax is axes[0][0]:
            ax.set_ylabel("fraction optimal (CBC)")
        if ax is axes[0][-1]:
            ax2.set_ylabel("median step seconds" + (" (unloaded estimate)" if est[0] else " (wall, loaded)"))
    fig.tight_layout()
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else round(float(x), 5)
    if isinstance(x, np.integer):
        return int(x)
    return x


if __name__ == "__main__":
    main()
