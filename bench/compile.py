"""Compile benchmark: build time and MIP size of horizon-unrolled programs, naive vs default.

Model: an MLP 12 -> 256 -> 256 -> 256 -> 8 (state 8, action 4, history 1) with random
weights — dense (768 ReLUs) and sparsified by randomly fixing units to ID / Zero so that
36 / 24 / 18 / 15 ReLUs remain. For each model and horizon (1 / 5 / 10 / 20) it builds
the naive program (``passes=None``: no passes, static box bounds at every step) and the
default one (structural passes, bounds through time from the fixed initial state) in
the same run, then solves each with a short time limit. OMLT (Pyomo, ReluBigMFormulation)
builds the same network H times side by side when it is installed (bench env only:
``pip install omlt pyomo``).

Prints one JSON object per line: ``{"case": "build", ...}`` per build, ``{"case":
"compare", ...}`` per (model, horizon) with the ratios, and a first ``{"case": "machine"}``.

    python bench/compile.py            # full run (minutes)
    python bench/compile.py --quick    # dense + one sparse model, horizons 1 and 10
    python bench/compile.py --task-models   # CartPole + push spectrum: naive / interval / default
    python bench/compile.py --push-solve --starts 10 --time-limit 1   # CBC on the push planner MIP

``--task-models`` compares three builds in the same run: ``naive`` (no passes, static
boxes), ``interval`` (per-step interval bounds through time, the default before symbolic
bounds; ``step_passes=nn2mip.passes.step_passes(symbolic=False)``) and ``default`` (interval + symbolic
linear forms carried across steps), on task-trained models (``{"case": "task"}`` rows),
the push models with and without the push region's action box at ``t = 0``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np
import torch
from torch import nn

import nn2mip
from nn2mip.sparsify import FixedGate as Gate  # per-unit kinds, as the sparsifier makes

SIZES = [12, 256, 256, 256, 8]
STATE, ACTION = 8, 4




def make_model(relus: int | None, seed: int = 0) -> nn.Sequential:
    """The benchmark MLP; ``relus`` ReLU units left in all (None: dense), the rest ID or Zero."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    hidden = SIZES[1:-1]
    layers = []
    if relus is not None:
        # spread the ReLUs over the layers, the others half identity, half zero
        per = np.full(len(hidden), relus // len(hidden))
        per[: relus % len(hidden)] += 1
    for i, (a, b) in enumerate(zip(SIZES[:-1], SIZES[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(hidden):
            if relus is None:
                layers.append(nn.ReLU())
            else:
                kinds = rng.choice([1, 2], size=b)
                kinds[rng.choice(b, size=per[i], replace=False)] = 0
                layers.append(Gate(kinds))
    return nn.Sequential(*layers).double().eval()


def build(model, horizon, passes, y0, goal, threads, time_limit, repeat=1, **opts):
    times = []
    for _ in range(max(1, repeat)):  # the minimum of a few builds: this machine is shared and noisy
        t0 = time.perf_counter()
        prog = nn2mip.compile(model, horizon=horizon, state_dim=STATE, action_dim=ACTION, state_bounds=(-1, 1),
                              action_bounds=(-1, 1), initial=y0, passes=passes, **opts)
        times.append(time.perf_counter() - t0)
    build_s = min(times)
    prog.minimize_distance(goal, norm="l1")
    stats = prog.stats
    sol = prog.solve(time_limit=time_limit, threads=threads)
    return {"build_s": round(build_s, 4), **stats, "binaries_per_step": prog.binaries_per_step,
            "solve_s": round(sol.seconds, 3), "status": sol.status,
            "objective": None if not np.isfinite(sol.objective) else sol.objective,
            "gap": None if not np.isfinite(sol.gap) else sol.gap}


def omlt_build(model: nn.Sequential, horizon: int):
    """Build ``horizon`` OMLT blocks of the network (box input bounds), linked state to state."""
    import pyomo.environ as pyo
    from omlt import OmltBlock
    from omlt.neuralnet import NetworkDefinition, ReluBigMFormulation
    from omlt.neuralnet.layer import DenseLayer, InputLayer

    linears = [m for m in model if isinstance(m, nn.Linear)]
    gates = [m for m in model if not isinstance(m, nn.Linear)]
    t0 = time.perf_counter()
    m = pyo.ConcreteModel()
    m.steps = pyo.Block(range(horizon))
    for t in range(horizon):
        net = NetworkDefinition(scaled_input_bounds={i: (-1.0, 1.0) for i in range(SIZES[0])})
        prev = InputLayer([SIZES[0]])
        net.add_layer(prev)
        for k, lin in enumerate(linears):
            W = lin.weight.detach().numpy().T
            b = lin.bias.detach().numpy()
            act = "relu" if k < len(gates) else "linear"
            layer = DenseLayer(prev.output_size, [W.shape[1]], weights=W, biases=b, activation=act)
            net.add_layer(layer)
            net.add_edge(prev, layer)
            prev = layer
        m.steps[t].nn = OmltBlock()
        m.steps[t].nn.build_formulation(ReluBigMFormulation(net))
    m.link = pyo.ConstraintList()
    for t in range(horizon - 1):
        for i in range(STATE):
            m.link.add(m.steps[t + 1].nn.inputs[i] == m.steps[t].nn.outputs[i])
    return time.perf_counter() - t0


def machine() -> dict:
    import mip
    info = {"case": "machine", "python": platform.python_version(), "platform": platform.platform(),
            "cpus": os.cpu_count(), "torch": torch.__version__, "numpy": np.__version__, "mip": mip.__version__,
            "nn2mip": nn2mip.__version__, "loadavg_1_5_15": [round(x, 2) for x in os.getloadavg()],
            "note": "shared machine: 2 CPU cores, 4-5 engineers; one thread per process"}
    try:
        import omlt
        import pyomo
        info["omlt"], info["pyomo"] = omlt.__version__, pyomo.__version__
    except ImportError as exc:
        info["omlt"] = f"not installed ({exc.name}); pip install omlt pyomo"
    return info


def emit(obj):
    print(json.dumps(obj), flush=True)


# ---------------------------------------------------------------------- task-trained models
CARTPOLE = "results/rl/models/cartpole_mlp_1000_quick.pt"
PUSH_SPECTRUM = "runs/push_exp/spectrum"
PUSH_DATA = "runs/push_exp/push_t.npz"


def _builds():
    """The three builds compared: naive, the interval-only per-step default of the first release
    (``step_passes=step_passes(symbolic=False)``), and today's default (interval + symbolic forms)."""
    from nn2mip.passes import step_passes
    return (("naive", dict(passes=None)), ("interval", dict(step_passes=step_passes(symbolic=False))),
            ("default", {}))


def _unstable_width(prog) -> float:
    """Mean ``ub - lb`` of the pre-activations of the ReLUs that got a binary (the big-M widths)."""
    from nn2mip.ir import RELU

    widths = []
    for g in prog.graphs:
        for n in g.topo():
            d = g.node(n)
            if d["op"] == "act":
                (p,) = g.parents(n)
                lb, ub = g.node(p)["lb"], g.node(p)["ub"]
                unstable = (d["kinds"] == RELU) & (lb < 0) & (ub > 0)
                widths += (ub - lb)[unstable].tolist()
    return float(np.mean(widths)) if widths else 0.0


def push_unstable_by_sampling(model, region, env, horizon: int = 10, starts: int = 3, samples: int = 5000) -> list:
    """Per start, per step: ReLUs of the push model that take both signs on rollouts of random
    actions projected into the push region along the trajectory (the region MIP's feasible
    set). Each such unit needs a binary under *any* sound bounds: a floor for the count."""
    from nn2mip.ir import RELU
    from nn2mip.lowering import lower

    g = lower(model)
    out = []
    for k in range(starts):
        obs, _ = env.reset(seed=k)
        rng = np.random.default_rng(k)
        y = np.repeat(np.asarray(obs, float)[None], samples, 0)
        per_step = []
        for _t in range(horizon):
            acts = region.project(y, rng.uniform(region.action_low, region.action_high, size=(samples, 4)))
            vals = g.evaluate_all(np.hstack([y, acts]))
            both = 0
            for n in g.topo():
                d = g.node(n)
                if d["op"] == "act":
                    (p,) = g.parents(n)
                    z = vals[p][:, d["kinds"] == RELU]
                    both += int(((z > 0).any(0) & (z < 0).any(0)).sum())
            per_step.append(both)
            y = g.evaluate(np.hstack([y, acts]))
        out.append(per_step)
    return out


def _task_rows(name, model, kw, y0, horizons, action_box=None):
    for H in horizons:
        row = {"case": "task", "model": name, "horizon": H, "region": action_box is not None}
        for label, opts in _builds():
            t0 = time.perf_counter()
            prog = nn2mip.compile(model, horizon=H, **kw, **opts)
            if action_box is not None:
                prog.action_bounds_at = {0: action_box}
            prog.set_initial(y0)
            row[f"build_s_{label}"] = round(time.perf_counter() - t0, 4)
            row[f"relu_binaries_{label}"] = int(sum(prog.binaries_per_step))
            row[f"binaries_{label}"] = int(prog.stats["binaries"])  # with discrete-action choices
            lo, hi = prog.state_bounds_per_step
            row[f"mean_state_width_{label}"] = round(float(np.mean(hi[-1] - lo[-1])), 4)
            row[f"state_width_step1_{label}"] = round(float(np.mean(hi[1] - lo[1])), 4)
            row[f"mean_bigM_width_{label}"] = round(_unstable_width(prog), 4)
        for label in ("interval", "default"):
            row[f"removed_pct_{label}"] = round(100 * (1 - row[f"relu_binaries_{label}"]
                                                       / max(row["relu_binaries_naive"], 1)), 1)
        emit(row)


def push_setup():
    """The push spectrum ``[(relus, model)]``, planner setup, env and the push region (q = 0.95)."""
    from nn2mip.control.factory import planner_setup
    from nn2mip.control.region import PushRegion
    from nn2mip.data import load_dataset
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import load_spectrum

    entries = load_spectrum(PUSH_SPECTRUM)
    setup = planner_setup(entries[0][2])
    env = make("push_t")
    ds = load_dataset(PUSH_DATA)
    C, c0 = env.center_map()
    region = PushRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, ds.action_dim), C, c0,
                            quantile=0.95, workspace=env.workspace, end=True)
    return [(n, m) for n, m, _ in entries if n < 100], setup, env, region


def task_models(horizons, seed: int = 0) -> None:
    """Binaries naive vs interval vs default on the CartPole model and the push spectrum."""
    from nn2mip.checkpoint import load_checkpoint
    from nn2mip.control.factory import planner_setup

    model, meta = load_checkpoint(CARTPOLE)
    su = planner_setup(meta)
    kw = dict(state_dim=su["state_dim"], action_dim=su["action_dim"], history=su["history"],
              state_bounds=su["state_bounds"], action_bounds=(su["action_low"], su["action_high"]),
              action_values=list(su["action_values"]))
    for k in range(3):  # a few initial states drawn from the data box
        y0 = np.random.default_rng([seed, k]).uniform(*su["data_box"])
        _task_rows(f"cartpole_mlp_1000_quick/y0#{k}", model, kw, y0, horizons)
    models, setup, env, region = push_setup()
    kw = dict(state_dim=setup["state_dim"], action_dim=setup["action_dim"], history=setup["history"],
              state_bounds=setup["state_bounds"], action_bounds=(setup["action_low"], setup["action_high"]))
    obs, _ = env.reset(seed=seed)
    y0 = np.asarray(obs, float)
    for n, m in models:
        emit({"case": "push_sampled_unstable", "model": f"push_relu{n}", "relus": n, "horizon": max(horizons),
              "samples": 5000, "note": "per start, per step: ReLUs taking both signs on region-feasible rollouts",
              "unstable_per_start_per_step": push_unstable_by_sampling(m, region, env, horizon=max(horizons))})
        for box in (None, region.action_box(y0)):
            _task_rows(f"push_relu{n}", m, kw, y0, horizons, box)


def push_solve(horizons, starts: int, time_limit: float, relus: int = 24, seed: int = 0,
               warm_start: str | None = None) -> None:
    """CBC on the push MIP planner (region on; ``warm_start`` None or "mppi"): interval vs default bounds."""
    from nn2mip.control.factory import make_planner
    from nn2mip.experiments.spectra import problems
    from nn2mip.passes import step_passes

    models, setup, env, region = push_setup()
    model = dict(models)[relus]
    probs = problems(env, starts, setup["history"], seed=seed)
    for H in horizons:
        for label, opts in (("interval", {"step_passes": step_passes(symbolic=False)}), ("default", {})):
            planner = make_planner("mip", model, setup, horizon=H, time_limit=time_limit, warm_start=warm_start,
                                   action_region=region, compile_options=opts)
            rows = []
            for (s, a), goal in probs:
                planner.reset()  # no shifted previous plan: each start is a fresh problem
                t0 = time.perf_counter()
                try:
                    planner.plan((s, a), goal)
                except Exception as exc:  # an infeasible plan is a result here, not a crash
                    rows.append({"status": type(exc).__name__})
                    continue
                sol = planner.last_solution
                rows.append({"status": sol.status, "solve_s": sol.seconds, "gap": sol.gap,
                             "objective": sol.objective, "best_bound": sol.best_bound, "step_s": time.perf_counter() - t0,
                             "relu_binaries": int(sum(planner.program.binaries_per_step))})
            st = [r["status"] for r in rows]
            gaps = [r["gap"] for r in rows if "gap" in r and np.isfinite(r["gap"])]
            emit({"case": "push_solve", "model": f"push_relu{relus}", "horizon": H, "bounds": label,
                  "warm_start": warm_start, "seed": seed,
                  "starts": starts, "time_limit_s": time_limit, "optimal_frac": st.count("optimal") / len(st),
                  "with_incumbent_frac": (st.count("optimal") + st.count("feasible")) / len(st),
                  "mean_solve_s": round(float(np.nanmean([r.get("solve_s", np.nan) for r in rows])), 3),
                  "median_gap": None if not gaps else round(float(np.median(gaps)), 4),
                  "mean_best_bound": round(float(np.nanmean([r.get("best_bound", np.nan) for r in rows])), 3),
                  "relu_binaries": rows[0].get("relu_binaries"), "per_start": rows})


def plot_task(jsonl, png, force: bool = False) -> None:
    """PNG of a ``--task-models`` run: ReLU binaries per horizon (CartPole, first y0; push with
    the region) and the mean big-M width of the binarised units, for the three builds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.fileio import atomic_path

    rows = [json.loads(x) for x in open(jsonl) if x.strip()]
    rows = [r for r in rows if r.get("case") == "task"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    panels = [("cartpole_mlp_1000_quick/y0#0", False, "relu_binaries", "CartPole MLP: ReLU binaries"),
              ("push_relu24", True, "relu_binaries", "Push-T 24 ReLUs (region): ReLU binaries"),
              ("push_relu24", True, "mean_bigM_width", "Push-T 24 ReLUs (region): mean big-M width")]
    for ax, (model, region, key, title) in zip(axes, panels):
        sel = sorted((r for r in rows if r["model"] == model and r["region"] == region), key=lambda r: r["horizon"])
        hs = [r["horizon"] for r in sel]
        for label in ("naive", "interval", "default"):
            ax.plot(hs, [r[f"{key}_{label}"] for r in sel], marker="o", label=label)
        ax.set_xlabel("horizon")
        ax.set_title(title, fontsize=9)
        ax.set_xticks(hs)
    axes[0].legend()
    fig.tight_layout()
    with atomic_path(png, force=force) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="dense + one sparse model, horizons 1 and 10")
    ap.add_argument("--time-limit", type=float, default=None, help="solve time limit per build (s)")
    ap.add_argument("--no-solve", action="store_true", help="build only")
    ap.add_argument("--no-omlt", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=1, help="builds per case; the minimum time is reported")
    ap.add_argument("--horizons", type=str, default=None, help="comma list, e.g. 10 (overrides the defaults)")
    ap.add_argument("--models", type=str, default=None, help="comma list of ReLU counts or 'dense', e.g. dense,36")
    ap.add_argument("--task-models", action="store_true",
                    help=f"binaries naive / interval / default on task-trained models ({CARTPOLE}, {PUSH_SPECTRUM})")
    ap.add_argument("--push-solve", action="store_true",
                    help="CBC solve time, fraction optimal: push MIP planner, interval vs default bounds")
    ap.add_argument("--starts", type=int, default=10, help="--push-solve: random start/goal pairs")
    ap.add_argument("--warm-start", default=None, choices=["mppi"], help="--push-solve: the planner's warm start")
    ap.add_argument("--plot", nargs=2, metavar=("JSONL", "PNG"), help="plot a saved --task-models run and exit")
    ap.add_argument("--force", action="store_true", help="--plot: overwrite an existing PNG")
    args = ap.parse_args(argv)
    if args.plot:
        plot_task(*args.plot, force=args.force)
        return 0
    torch.set_num_threads(1)
    info = machine()
    emit(info)
    if args.task_models or args.push_solve:
        hs = [int(h) for h in args.horizons.split(",")] if args.horizons else None
        if args.task_models:
            task_models(hs or [1, 5, 10, 20], args.seed)
        if args.push_solve:
            push_solve(hs or [2, 5], args.starts, args.time_limit or 1.0, seed=args.seed, warm_start=args.warm_start)
        return 0
    have_omlt = not args.no_omlt and "not installed" not in str(info["omlt"])
    horizons = [1, 10] if args.quick else [1, 5, 10, 20]
    variants = [None, 36] if args.quick else [None, 36, 24, 18, 15]
    if args.horizons:
        horizons = [int(h) for h in args.horizons.split(",")]
    if args.models:
        variants = [None if v == "dense" else int(v) for v in args.models.split(",")]
    time_limit = args.time_limit if args.time_limit is not None else (2.0 if args.quick else 5.0)
    if args.no_solve:
        time_limit = 1e-3
    from nn2mip.passes import step_passes

    rng = np.random.default_rng(args.seed)
    y0 = rng.uniform(-0.5, 0.5, STATE)
    goal = rng.uniform(-0.5, 0.5, STATE)
    # warm-up: the first compile pays imports and first-call costs that are not build time
    build(make_model(36, args.seed), 1, "default", y0, goal, 1, 1e-3)
    for relus in variants:
        model = make_model(relus, args.seed)
        name = "dense768" if relus is None else f"sparse{relus}"
        for H in horizons:
            rows = {}
            # interval: per-step interval bounds only (the default before symbolic forms)
            for label, passes, opts in (("naive", None, {}), ("interval", "default", {"step_passes": step_passes(symbolic=False)}),
                                        ("default", "default", {})):
                r = build(model, H, passes, y0, goal, 1, time_limit, args.repeat, **opts)
                rows[label] = r
                emit({"case": "build", "model": name, "horizon": H, "build": label, "seed": args.seed,
                      "time_limit_s": time_limit, "repeat": args.repeat, **r})
            cmp_ = {"case": "compare", "model": name, "horizon": H,
                    "binaries_naive": rows["naive"]["binaries"], "binaries_default": rows["default"]["binaries"],
                    "binaries_removed": rows["naive"]["binaries"] - rows["default"]["binaries"],
                    "binaries_removed_pct": round(100 * (1 - rows["default"]["binaries"]
                                                         / max(rows["naive"]["binaries"], 1)), 1),
                    "build_s_naive": rows["naive"]["build_s"], "build_s_default": rows["default"]["build_s"],
                    "binaries_interval": rows["interval"]["binaries"], "build_s_interval": rows["interval"]["build_s"]}
            # OMLT's layers have one activation per layer (no per-unit ID / Zero): dense only
            if have_omlt and relus is None:
                try:
                    o = omlt_build(model, H)
                    cmp_["omlt_build_s"] = round(o, 3)
                    cmp_["speedup_vs_omlt"] = round(o / rows["default"]["build_s"], 2)
                    cmp_["speedup_vs_omlt_naive"] = round(o / rows["naive"]["build_s"], 2)
                except Exception as exc:  # OMLT is optional: report, do not stop the benchmark
                    cmp_["omlt_error"] = f"{type(exc).__name__}: {exc}"
            emit(cmp_)
    return 0


if __name__ == "__main__":
    sys.exit(main())
