"""Object sorting (reference §4, Fig. 5): one GNN trained on 2 objects, MIP-MPC vs MPPI on 2-8 objects.

Stages (each cached under ``--work``; a rerun resumes, finished episodes are not rerun):

1. random pushes with 2 objects; a gated InteractionGNN trained on them and sparsified in
   rounds (``nn2mip.control.sorting_run.SortingRun``; with ``--pruning`` also L1 channel
   pruning from the same full model);
2. prediction error of every spectrum model vs its ReLUs on N = 2, 3, 4, 6, 8 objects
   (the numbers of objects the environment's variations have) -> ``prediction[_scale].json/png``;
3. closed loop on the paper's six variations (colours x objects per colour = 2x1, 3x1, 2x2,
   3x2, 2x3, 2x4), the same model for all: MIP-MPC vs MPPI at the same per-step wall clock,
   on the same seeds, both restricted to the same action trust region
   (:class:`~nn2mip.control.sorting_region.SortingRegion`: every push goes at one of the
   objects, as in the data), cost the sum over objects of the L1 distance to the colour's
   goal -> ``control[_scale].json/png``. Per variation the paired comparison of the final
   distances on the same starts (:func:`paired_comparison`: MIP closer in k of n, mean and
   s.e.m. of the difference, sign test) and, per push, the model check (:func:`model_check`:
   the cost the model predicted for the push the planner chose vs the simulator's).

    python examples/sorting_control.py --quick     # a smoke run (< 1 min)
    python examples/sorting_control.py             # default sizes (see --help; about an hour on 2 cores)

Success: every object's centre inside its colour's goal disc (``SortingEnv.metrics``).

Planner settings, and why (measured on this machine, 2 shared cores):

* the model is the spectrum's smallest (8 ReLUs): the sparsifier turned every edge-MLP unit
  into an identity or zero, so the binaries grow with N (pusher + node instances), not N^2;
* horizon 1, 1.5 s per step for every planner; the MIP's CBC runs with ``cuts=0``: with the
  default cut level, 36-136 binaries (N = 4-8) gave no incumbent or a poor one within ~1 s
  (the MIP then returned its small-MPPI warm start), while without cuts N = 4 solved to
  proven optimality in 0.6-0.8 s;
* horizon 2 at 1.5 s (``results/sorting/relu8_h2_20episodes``) is worse for both planners: for N >= 3 CBC
  beat its small-MPPI warm start on 21, 17, 1, 0, 0 % of steps (N = 3, 4, 6, 6, 8), so the
  "MIP" was mostly that warm start, with less time than the full MPPI;
* the action trust region (:class:`~nn2mip.control.sorting_region.SortingRegion`) for both:
  without it the optimisers choose pushes the model mispredicts (the gap between the model's
  and the simulator's cost grows, and MPPI's pushes often miss every object);
* the MIP planner runs in a worker process (``--solver-process``, the default; as in
  ``nn2mip control``): CBC crashed now and then in long runs (SIGSEGV in RINS, SIGABRT in
  malloc, once a hang at 0 % CPU), and one crash killed a whole run; now it costs one step
  (the error is logged, the shifted plan applied, a fresh worker built, which takes seconds).
  ``--no-solver-process`` plans in-process; both solve the same MIPs, so the results file
  resumes under either;
* MPPI: 256 samples per round, noise 0.2 of the box, as many rounds as fit in the step (the
  best of noise 0.05/0.1/0.2/0.3 x 256/1000 samples on the model cost at 4 states, N = 4, 8).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from nn2mip.control.sorting_run import VARIATIONS, SortingConfig, SortingRun

TAG = "sorting"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny data, model and episodes (a smoke run)")
    p.add_argument("--transitions", type=int, help="training transitions, 2 objects (default 60,000; quick 2,000)")
    p.add_argument("--width", type=int, help="hidden units per GNN layer (default 64 = 512 ReLUs; quick 16)")
    p.add_argument("--schedule", help="ReLU budgets of the rounds (default 64,32,16,8; quick 16,8)")
    p.add_argument("--epochs", type=int, help="epochs of the full model (default 30; quick 4)")
    p.add_argument("--epochs-search", type=int, help="gate-search epochs (default 10; quick 2)")
    p.add_argument("--epochs-per-round", type=int, help="epochs per round (default 10; quick 2)")
    p.add_argument("--model-relus", type=int, help="the spectrum model used in closed loop: the one made for "
                                                   "this budget (default the smallest budget)")
    p.add_argument("--variations", help="closed-loop variations, e.g. 2x1,3x2 (default all six)")
    p.add_argument("--episodes", type=int, help="episodes per variation and planner (default 10; quick 1); a rerun "
                                                "with more adds episodes to the results")
    p.add_argument("--steps-per-object", type=float, help="pushes per episode per object (default 2; quick 1)")
    p.add_argument("--horizon", type=int, help="MPC horizon (default 1; quick 1)")
    p.add_argument("--time-limit", type=float, help="seconds per step, every planner (default 1.5; quick 0.3)")
    p.add_argument("--planners", default="mip,mppi", help="planners compared (default mip,mppi)")
    p.add_argument("--mppi-samples", type=int, default=256, help="MPPI samples per round (default 256)")
    p.add_argument("--mppi-noise", type=float, default=0.2,
                   help="MPPI noise, fraction of the box (default 0.2: the best of 0.05/0.1/0.2/0.3 x 256/1000 "
                        "samples on the model cost of 4 states with 4 and 8 objects)")
    p.add_argument("--mip-warm-start", default="mppi", choices=("mppi", "shift"),
                   help="MIP warm start: a small MPPI run plus the shifted plan (default), or the shifted plan")
    p.add_argument("--mip-cuts", type=int, default=0, help="CBC cut level for the MIP (-1 automatic; default 0: "
                                                           "no cuts, better incumbents in short time limits)")
    p.add_argument("--region-quantile", type=float, default=0.95, help="trust region quantile of the data's pushes")
    p.add_argument("--no-region", dest="region", action="store_false", help="no action trust region")
    p.add_argument("--solver-process", action=argparse.BooleanOptionalAction, default=True,
                   help="run the MIP planner in a worker process (default on, as in `nn2mip control`): a CBC "
                        "crash or hang costs one step (logged, the shifted plan is applied, a fresh worker starts), "
                        "not the run. Not a setting of the results: a rerun with either resumes the same file")
    p.add_argument("--pruning", action="store_true", help="also L1-prune the GNN and evaluate it")
    p.add_argument("--no-control", dest="control", action="store_false", help="stop after the prediction stage")
    p.add_argument("--no-prediction", dest="prediction", action="store_false",
                   help="skip the prediction stage (closed loop only, e.g. another control protocol in its own "
                        "--results folder beside the default one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", default="results/sorting", help="results folder (default results/sorting)")
    p.add_argument("--work", default="runs/experiments/sorting", help="cache of data and models")
    p.add_argument("--force", action="store_true", help="recompute cached stages and finished episodes")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    return p.parse_args(argv)


def config_of(args) -> SortingConfig:
    over = dict(transitions=args.transitions, width=args.width, epochs=args.epochs, epochs_search=args.epochs_search,
                epochs_per_round=args.epochs_per_round, seed=args.seed,
                schedule=None if args.schedule is None else tuple(int(s) for s in args.schedule.split(",")))
    if args.quick:
        return SortingConfig.quick(**over)
    return SortingConfig(**{k: v for k, v in over.items() if v is not None})


def control_settings(args) -> dict:
    q = args.quick
    var = VARIATIONS if not args.variations else [tuple(int(x) for x in v.split("x"))
                                                  for v in args.variations.split(",")]
    return {"variations": [list(v) for v in var], "episodes": args.episodes or (1 if q else 10),
            "steps_per_object": args.steps_per_object or (1.0 if q else 2.0),
            "horizon": args.horizon or 1, "time_limit": args.time_limit or (0.3 if q else 1.5),
            "planners": [p.strip() for p in args.planners.split(",") if p.strip()],
            "mppi": {"samples": args.mppi_samples, "noise": args.mppi_noise},
            "mip": {"warm_start": args.mip_warm_start, "cuts": args.mip_cuts},
            "region_quantile": args.region_quantile if args.region else None, "cost": "l1",
            "model_relus": args.model_relus, "seed": args.seed}


def scale_of(args) -> str:
    if args.quick:
        return "quick"
    sizes = ("transitions", "width", "schedule", "epochs", "epochs_search", "epochs_per_round")
    return "custom" if any(getattr(args, k) is not None for k in sizes) else "default"


# ------------------------------------------------------------------ stage 2: prediction
def prediction_stage(run: SortingRun, res, with_pruning: bool) -> None:
    """Errors of every spectrum model (ours, and L1 pruning with ``with_pruning``) on N = 2..8."""
    methods = {"ours": run.spectrum}
    if with_pruning:
        methods["l1_prune"] = run.pruned
    for method, get in methods.items():
        spec = get()
        for i, relus in enumerate(spec.relu_counts):
            name = f"prediction/{method}/{'full' if i == 0 else f'relu{spec.budgets[i]}'}"
            if res.done(name) and res.get(name).get("source") == spec.meta["cache"]:
                continue
            e = run.errors(spec.models[i])
            res.put(name, {"method": method, "budget": spec.budgets[i], "relu_count": relus,
                           "val_loss": spec.val_errors[i], "source": spec.meta["cache"], "by_objects": e})
            print(f"[{TAG}] {name}: {relus} ReLUs, one-step error per object " +
                  ", ".join(f"N={n} {v['step1_mean']:.1f}" for n, v in e.items()), flush=True)
    if res.data.get("binaries", {}).get("source") != run.spectrum().meta["cache"]:
        from nn2mip.frontends.gnn import binaries_table, format_binaries_table

        spec = run.spectrum()
        lo, hi = position_bounds(run)
        rows = binaries_table([m.double() for m in spec.models], ns=(2, 3, 4, 6, 8), pos_bounds=(lo, hi))
        for m in spec.models:
            m.float()
        print(f"[{TAG}] MIP binaries of one step, every position and push point in the data's box:\n"
              + format_binaries_table(rows), flush=True)
        res.set("binaries", {"source": spec.meta["cache"], "pos_bounds": [lo, hi], "rows": rows,
                             "what": "binaries of one lowered step (no action trust region, every position and "
                                     "push point anywhere in the data's position box), ours' spectrum"})


def plot_prediction(data: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments import save_figure

    cases = data["cases"]
    methods = sorted({e["method"] for n, e in cases.items() if n.startswith("prediction/")})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    cmap = plt.get_cmap("viridis")
    for ax, key, title in ((axes[0], "step1_mean", "one step"), (axes[1], "stepH_mean", "H steps")):
        for m_i, method in enumerate(methods):
            pts = sorted((e for n, e in cases.items() if n.startswith(f"prediction/{method}/")),
                         key=lambda e: e["relu_count"])
            if not pts:
                continue
            sizes = sorted(int(n) for n in pts[0]["by_objects"])
            for j, n in enumerate(sizes):
                x = [e["relu_count"] for e in pts]
                y = [e["by_objects"][str(n)][key] if str(n) in e["by_objects"] else e["by_objects"][n][key]
                     for e in pts]
                ax.plot(x, y, "o-" if method == "ours" else "s--", color=cmap(j / max(len(sizes) - 1, 1)),
                        label=f"{method}, N={n}", alpha=1.0 if method == "ours" else 0.6)
            if m_i == 0:
                still = [pts[0]["by_objects"][str(n)]["no_motion_" + key] for n in sizes]
                for j, s in enumerate(still):
                    ax.axhline(s, color=cmap(j / max(len(sizes) - 1, 1)), lw=0.8, ls=":")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("ReLUs of the shared GNN weights")
        ax.set_ylabel("mean per-object position error")
        h = next((e["by_objects"] for n, e in cases.items() if n.startswith("prediction/")), {})
        horizon = next(iter(h.values()), {}).get("horizon", "H")
        ax.set_title(f"{title if key == 'step1_mean' else f'{horizon} steps'} (trained on 2 objects; dotted: "
                     "no motion)", fontsize=9)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, ncol=2)
    save_figure(fig, path)


# ------------------------------------------------------------------ stage 3: closed loop
def position_bounds(run: SortingRun, margin: float = 0.1):
    """Per-axis box of every object position: the data's range widened by ``margin`` of its width."""
    pts = run.data().obs.reshape(-1, 2)
    lo, hi = pts.min(0), pts.max(0)
    w = hi - lo
    ws = float(run.data().meta.get("workspace", 500.0))
    return np.maximum(lo - margin * w, 0.0), np.minimum(hi + margin * w, ws)


def region_of(run: SortingRun, quantile: float | None):
    from nn2mip.control.sorting_region import SortingRegion

    if quantile is None:
        return None
    ds = run.data()
    return SortingRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, 4), n_objects=2,
                             quantile=quantile, workspace=float(ds.meta.get("workspace", 500.0)))


def make_planners(model, n_objects: int, run: SortingRun, cl: dict, region, solver_process: bool = False):
    """The planners of ``cl["planners"]`` for N objects; with ``solver_process`` the MIP one is an
    :class:`~nn2mip.control.isolated.IsolatedPlanner` (call ``close`` on it when done)."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner
    from nn2mip.control.isolated import IsolatedPlanner
    from nn2mip.control.sorting_region import sorting_mip_planner

    ws = float(run.data().meta.get("workspace", 500.0))
    lo, hi = position_bounds(run)
    setup = {"state_dim": 2 * n_objects, "action_dim": 4, "history": 1, "action_low": np.zeros(4),
             "action_high": np.full(4, ws), "action_values": None,
             "state_bounds": (np.tile(lo, n_objects), np.tile(hi, n_objects)),
             "model_options": {"n_objects": n_objects}}
    reg = None if region is None else region.for_objects(n_objects)
    out = {}
    for name in cl["planners"]:
        kw = dict(horizon=cl["horizon"], time_limit=cl["time_limit"], cost=Cost("l1"), action_region=reg)
        if name == "mip":
            # make_planner's MIP, from the subclass whose warm-start check handles the region
            dims = {k: setup[k] for k in ("state_dim", "action_dim", "history", "action_low", "action_high",
                                          "action_values")}
            # CBC's cut level (python-mip Model.cuts), applied at every solve (it outlives the
            # re-tightening rebuilds); cuts 0 found better incumbents within 1 s here (see the docstring)
            opts = {} if cl["mip"].get("cuts") is None else {"cuts": int(cl["mip"]["cuts"])}
            mip_kw = dict(state_bounds=setup["state_bounds"], solver="cbc", warm_start=cl["mip"]["warm_start"],
                          compile_model=model, compile_options=setup["model_options"], solver_options=opts, **dims,
                          **kw)
            if solver_process:
                # the same planner, built in a worker from picklable arguments; the timeout
                # catches a hung CBC (seen once at 0 % CPU), as `nn2mip control` does
                out[name] = IsolatedPlanner(sorting_mip_planner, model, timeout=max(60.0, 10 * cl["time_limit"]),
                                            **mip_kw)
            else:
                out[name] = sorting_mip_planner(model, **mip_kw)
            continue
        if name == "mppi":
            kw.update(samples=cl["mppi"]["samples"], noise=cl["mppi"]["noise"])
        out[name] = make_planner(name, model, setup, seed=cl["seed"], **kw)
    return out


def _round(x, digits: int = 3):
    """Floats rounded (workspace units and seconds need no more): keeps the results file small."""
    if isinstance(x, float):
        return round(x, digits)
    if isinstance(x, dict):
        return {k: _round(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v, digits) for v in x]
    return x


class _Recording:
    """``env`` that keeps every observation ``reset`` and ``step`` return (the states the planner
    acted in), for :func:`model_check`; everything else is the env's own."""

    def __init__(self, env):
        self.env, self.observations = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.observations = [np.asarray(obs, float)]
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        self.observations.append(np.asarray(out[0], float))
        return out


def model_check(model, observations, actions, goal) -> list[dict]:
    """Per executed push: the planning cost (L1 to the goal) before it, after it as the model
    predicts from the true state, and after it in the simulator.

    ``l1_real - l1_model`` is the model's optimism about the push the planner chose. An exact
    optimiser of the model may pick pushes the model overrates (the optimiser's curse), so its
    gains under the model need not survive the simulator; this measures whether they do (on 2x1
    at horizon 1 they did: the MIP's pushes had the larger real gain and the smaller optimism).
    """
    from nn2mip.control.rollout import predict

    goal = np.asarray(goal, float)
    out = []
    for t, a in enumerate(actions):
        s, nxt = observations[t], observations[t + 1]
        pred = predict(model, s[None], np.zeros((0, len(a))), np.asarray(a, float)[None])[1]
        out.append({"l1_before": float(np.abs(s - goal).sum()), "l1_model": float(np.abs(pred - goal).sum()),
                    "l1_real": float(np.abs(nxt - goal).sum())})
    return out


def _compact(ep: dict) -> dict:
    """What the results keep of an episode log (the full logs would be megabytes)."""
    keep = ("t", "seconds", "status", "gap", "plan_source", "warm_start", "warm_objective", "binaries",
            "model_objective", "action", "l1_before", "l1_model", "l1_real",
            "distance", "fallback", "error")
    return _round({"seed": ep["seed"], "initial": ep["initial_metrics"], "final": ep["metrics"],
                   "fallbacks": ep["fallbacks"], "errors": ep["errors"], "seconds": ep["seconds"],
                   "steps": [{k: r.get(k) for k in keep if r.get(k) is not None} for r in ep["steps"]]})


def summarize(eps: list[dict]) -> dict:
    secs = [s["seconds"] for e in eps for s in e["steps"] if "seconds" in s]
    src = [s.get("plan_source") for e in eps for s in e["steps"] if s.get("plan_source")]
    status = [s.get("status") for e in eps for s in e["steps"] if s.get("status")]
    bins = [s["binaries"] for e in eps for s in e["steps"] if s.get("binaries") is not None]
    chk = np.array([[s["l1_before"], s["l1_model"], s["l1_real"]] for e in eps for s in e["steps"]
                    if s.get("l1_real") is not None]).reshape(-1, 3)
    return {"episodes": len(eps), "success_rate": float(np.mean([bool(e["final"]["success"]) for e in eps])),
            "final_distance_mean": float(np.mean([e["final"]["distance"] for e in eps])),
            "final_distance_median": float(np.median([e["final"]["distance"] for e in eps])),
            "final_distance_sem": float(np.std([e["final"]["distance"] for e in eps], ddof=1) / np.sqrt(len(eps)))
            if len(eps) > 1 else None,
            "initial_distance_mean": float(np.mean([e["initial"]["distance"] for e in eps])),
            "objects_inside_mean": float(np.mean([e["final"]["n_inside"] for e in eps])),
            "step_seconds_median": float(np.median(secs)) if secs else None,
            "step_seconds_p90": float(np.percentile(secs, 90)) if secs else None,
            "solver_plan_fraction": float(np.mean([s == "solver" for s in src])) if src else None,
            "optimal_fraction": float(np.mean([s == "optimal" for s in status])) if status else None,
            "binaries_median": float(np.median(bins)) if bins else None,
            "fallbacks": int(sum(e["fallbacks"] for e in eps)), "errors": int(sum(e["errors"] for e in eps)),
            # planner workers that died (a CBC crash, a hang killed), --solver-process episodes only
            **({"worker_deaths": int(sum(e["solver_process"]["worker_deaths"] for e in eps if "solver_process" in e))}
               if any("solver_process" in e for e in eps) else {}),
            # per push (episodes run with the model check): L1 gain the model predicted, the gain
            # in the simulator, and the model's optimism (real - predicted cost after the push)
            **({"checked_steps": len(chk), "model_gain_mean": float(np.mean(chk[:, 0] - chk[:, 1])),
                "real_gain_mean": float(np.mean(chk[:, 0] - chk[:, 2])),
                "optimism_mean": float(np.mean(chk[:, 2] - chk[:, 1])),
                "optimism_median": float(np.median(chk[:, 2] - chk[:, 1]))} if len(chk) else {})}


def paired_comparison(mip, mppi) -> dict:
    """Per-episode comparison of final distances on the same seeds (episode k starts alike for both).

    ``mip_closer_episodes`` of ``of``; the mean and s.e.m. of ``mip - mppi`` (negative: the MIP
    ends closer); the two-sided exact sign-test p-value of the closer counts (ties dropped), the
    chance of a split at least this uneven if neither planner were better. The paired s.e.m. is
    the one to read: both planners fail on the same hard starts, which inflates the unpaired s.e.m.
    """
    from math import comb

    a, b = np.asarray(mip, float), np.asarray(mppi, float)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise ValueError(f"paired_comparison needs two equal-length 1-D lists of final distances, got "
                         f"{a.shape} and {b.shape}")
    diff = a - b
    wins, losses = int(np.sum(diff < 0)), int(np.sum(diff > 0))
    m = wins + losses
    k = min(wins, losses)
    p = min(1.0, 2.0 * sum(comb(m, i) for i in range(k + 1)) / 2.0 ** m) if m else 1.0
    return {"mip_closer_episodes": wins, "of": len(diff), "difference_mean": float(diff.mean()),
            "difference_sem": float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else None,
            "sign_test_p": float(p)}


def control_stage(run: SortingRun, res, cl: dict, progress: bool = True, solver_process: bool = False) -> None:
    """Episodes of every planner on every variation, interleaved; each saved as it finishes.

    ``solver_process``: the MIP planner runs in a worker process (:func:`make_planners`)."""
    from nn2mip.control.mpc import run_episode
    from nn2mip.envs.sorting import SortingEnv

    spec = run.spectrum()
    budget = cl["model_relus"] or spec.budgets[-1]
    if budget not in spec.budgets:
        raise SystemExit(f"--model-relus {budget}: the spectrum has budgets {spec.budgets}")
    model = spec.models[spec.budgets.index(budget)].float().eval()
    region = region_of(run, cl["region_quantile"])
    res.set("control_model", {"budget": budget, "relu_count": spec.relu_counts[spec.budgets.index(budget)],
                              "source": spec.meta["cache"], "region": None if region is None else region.describe()})
    for nc, npc in cl["variations"]:
        var = f"{nc}x{npc}"
        n = nc * npc
        steps = max(1, int(round(cl["steps_per_object"] * n)))
        todo = [(k, p) for k in range(cl["episodes"]) for p in cl["planners"]
                if not res.done(f"control/{var}/{p}/{k}")]
        if todo:
            env = _Recording(SortingEnv(n_colors=nc, n_per_color=npc))
            t0 = time.perf_counter()
            planners = make_planners(model, n, run, cl, region, solver_process=solver_process)
            build = time.perf_counter() - t0
            try:
                for k, p in todo:  # episode k of every planner before k + 1: load hits them alike
                    restarts = getattr(planners[p], "restarts", None)
                    ep = run_episode(env, planners[p], steps=steps, seed=cl["seed"] + 1000 * n + k)
                    acts = [r["action"] for r in ep["steps"]]
                    for r, m in zip(ep["steps"], model_check(model, env.observations, acts, ep["goal"])):
                        r.update(m)
                    c = _compact(ep)
                    c["planner_build_seconds"] = build
                    if restarts is not None:  # an isolated planner: how often its worker died this episode
                        c["solver_process"] = {"worker_deaths": planners[p].restarts - restarts}
                    res.put(f"control/{var}/{p}/{k}", c)
                    print(f"[{TAG}] {var} {p} episode {k}: distance {c['initial']['distance']:.0f} -> "
                          f"{c['final']['distance']:.0f}, success {c['final']['success']}, "
                          f"{np.median([s.get('seconds', 0) for s in c['steps']]):.2f} s/step"
                          + (f", {c['errors']} planner errors" if c["errors"] else ""), flush=True)
            finally:
                for pl in planners.values():
                    if hasattr(pl, "close"):
                        pl.close()
        summ = {p: summarize([res.get(f"control/{var}/{p}/{k}") for k in range(cl["episodes"])])
                for p in cl["planners"]}
        paired = {}
        if {"mip", "mppi"} <= set(cl["planners"]):  # the same seeds: episode k starts alike for both
            d = [(res.get(f"control/{var}/mip/{k}")["final"]["distance"],
                  res.get(f"control/{var}/mppi/{k}")["final"]["distance"]) for k in range(cl["episodes"])]
            paired = paired_comparison([a for a, _ in d], [b for _, b in d])
        res.set("control_summary", {**res.data.get("control_summary", {}),
                                    var: {"n_objects": n, "steps": steps, **summ, **paired}})


def plot_control(data: dict, cl: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments import save_figure

    summ = data.get("control_summary", {})
    vars_ = [f"{a}x{b}" for a, b in cl["variations"] if f"{a}x{b}" in summ]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    x = np.arange(len(vars_))
    w = 0.8 / max(len(cl["planners"]), 1)
    colors = {"mip": "tab:blue", "mppi": "tab:orange", "cem": "tab:green"}
    for i, p in enumerate(cl["planners"]):
        d = [summ[v][p]["final_distance_mean"] for v in vars_]
        s = [summ[v][p]["success_rate"] for v in vars_]
        err = [summ[v][p].get("final_distance_sem") or 0.0 for v in vars_]
        axes[0].bar(x + i * w, d, w, yerr=err, capsize=2, label=p.upper(), color=colors.get(p))
        axes[1].bar(x + i * w, s, w, label=p.upper(), color=colors.get(p))
    init = [summ[v][cl["planners"][0]]["initial_distance_mean"] for v in vars_]
    axes[0].plot(x + w * (len(cl["planners"]) - 1) / 2, init, "k_", ms=20, label="initial")
    for ax, lab in ((axes[0], "final distance, sum over objects (mean, s.e.m.)"), (axes[1], "success rate")):
        ax.set_xticks(x + w * (len(cl["planners"]) - 1) / 2, [f"{v}\n(N={summ[v]['n_objects']})" for v in vars_])
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    m = data.get("control_model", {})
    fig.suptitle(f"sorting, one GNN ({m.get('relu_count')} ReLUs) trained on 2 objects; {cl['episodes']} episodes, "
                 f"horizon {cl['horizon']}, {cl['time_limit']:g} s/step", fontsize=9)
    save_figure(fig, path)


def main(argv=None) -> int:
    from nn2mip.experiments import ResultsFile

    args = parse_args(argv)
    torch.set_num_threads(1)  # the machine is shared; the models are small
    cfg = config_of(args)
    scale = scale_of(args)
    suffix = "" if scale == "default" else f"_{scale}"
    run = SortingRun(cfg, Path(args.work) / scale, force=args.force, progress=args.progress)
    out = Path(args.results)
    if args.prediction:
        pred = ResultsFile(out / f"prediction{suffix}.json", {"scale": scale, "config": cfg.to_dict()},
                           force=args.force)
        pred.set("what", "mean per-object position error (workspace units, 500 = the workspace side) after 1 and "
                         f"{cfg.horizon} steps on held-out random-push episodes with N objects, of GNNs trained on "
                         "2 objects and sparsified (ours) or L1-pruned, vs the ReLUs of the shared weights")
        prediction_stage(run, pred, args.pruning)
        plot_prediction(pred.data, out / f"prediction{suffix}.png")
    if args.control:
        cl = control_settings(args)
        # the episodes and variations are not settings of the results: a rerun with more adds to them
        # (nor is --solver-process, which is not in cl: the same solves, in another process)
        same = {k: v for k, v in cl.items() if k not in ("episodes", "variations")}
        res = ResultsFile(out / f"control{suffix}.json", {"scale": scale, "config": cfg.to_dict(), "control": same},
                          force=args.force)
        res.set("episodes_summarized", cl["episodes"])
        res.set("what", "closed-loop sorting: final sum over objects of the distance to the colour's goal centre "
                        "and success (all objects inside their goal disc), MIP-MPC vs MPPI at the same per-step "
                        "time limit, same seeds, same action trust region, same model for all variations")
        res.set("machine_note", "2 CPU cores shared with other jobs (load varies); torch 1 thread")
        res.set("scale", f"{scale}: {cl['episodes']} episodes per variation and planner (seeds "
                         f"{cl['seed']}+1000 N+k), {cl['steps_per_object']:g} pushes per object, horizon "
                         f"{cl['horizon']}, {cl['time_limit']:g} s per step for every planner; model trained on "
                         f"{cfg.transitions} 2-object transitions, {cfg.epochs} epochs + {cfg.epochs_search} search + "
                         f"{cfg.epochs_per_round} per round (the paper: 150k, 100 per round)")
        res.set("mppi_tuning", "noise 0.05/0.1/0.2/0.3 x samples 256/1000 compared on the model cost of MPPI's "
                               "plans at 4 random states with 4 and with 8 objects (1.5 s each): noise 0.2 with "
                               "256 samples was best at both; the MIP's CBC cut level 0 vs default was chosen "
                               "the same way (2 states, 4 objects, 1 s)")
        res.set("model_check", "per push (steps l1_before/l1_model/l1_real; summaries model_gain_mean, "
                               "real_gain_mean, optimism_mean = mean of l1_real - l1_model): the planning cost "
                               "(L1 to the goal) before the push, after it as the model predicts from the true "
                               "state, and after it in the simulator; episodes run before the check have none")
        control_stage(run, res, cl, args.progress, solver_process=args.solver_process)
        plot_control(res.data, cl, out / f"control{suffix}.png")
        for var, s in res.data.get("control_summary", {}).items():
            print(f"[{TAG}] {var} (N={s['n_objects']}, {s['steps']} steps): " + "  ".join(
                f"{p}: distance {s[p]['final_distance_mean']:.0f} success {s[p]['success_rate']:.0%} "
                f"({s[p]['step_seconds_median']:.2f} s/step)" for p in cl["planners"])
                + (f"  paired: MIP closer in {s['mip_closer_episodes']}/{s['of']}, MIP - MPPI "
                   f"{s['difference_mean']:.0f} +- {s['difference_sem'] or 0:.0f}" if "difference_mean" in s else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
