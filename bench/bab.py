"""Branch and bound vs MPPI (and the MIP) on the full pushing model at equal time per plan.

On the unsparsified pushing model (12 -> 256 -> 256 -> 256 -> 8, 768 ReLUs; a checkpoint from
``nn2mip train``, or ``--random`` for a freshly initialised one of the same size), from seeded
push-T resets toward seeded goals (:func:`nn2mip.experiments.spectra.problems`), at each horizon:

* ``bab``: :class:`nn2mip.control.bab.BaBPlanner` with ``--budget`` seconds a plan: its cost under
  the model, the certified lower bound, the gap (absolute and relative), subdomains bounded;
* ``mppi``: MPPI with the same budget and the pushing experiment's tuned settings (1000 samples,
  noise 0.05, temperature 0.01): its cost under the model; ``ratio`` is BaB's cost / MPPI's;
* ``relaxation_width_h1``: the mean width of the next state's bounds over the whole action box at
  H=1 (BaB's forward bounds, nn2mip's CROWN pass, sampled pushes): how loose the root is;
* ``mip``: the MIP of the same problem: its size against a size-limited Gurobi licence's limits
  (2000 variables, 2000 rows) and, with ``--mip``, CBC with the same budget (build time excluded):
  status, the cost of its plan, bound and gap.

Costs are the planners' L1 distance of the predicted keypoints to the goal's over the horizon
(``nn2mip.control.costs.Cost()``). Prints one JSON object per problem and horizon, then a summary
(medians over problems); ``--output`` also writes the summary JSON.

    python bench/bab.py --model runs/bab/push_full768.pt --horizons 5,10 --budget 3 --problems 4 --mip \
        --output results/bab_planner/push_full768.json
    python bench/bab.py --random --quick
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

#: the pushing experiment's tuned MPPI (nn2mip.experiments.push.config); BaB's warm start uses it too
TUNED_MPPI = {"samples": 1000, "noise": 0.05, "temperature": 0.01}


def build_model(args):
    """``(model, meta)``: the checkpoint, or a fresh 768-ReLU MLP with the checkpoint contract of push-T."""
    if args.model:
        from nn2mip.checkpoint import load_checkpoint
        return load_checkpoint(args.model)
    return random_model((256, 256, 256), args.seed)


def random_model(hidden=(256, 256, 256), seed: int = 0):
    """``(model, meta)``: a freshly initialised residual MLP with these hidden widths and the
    checkpoint contract of push-T (state 8, action 4, history 1)."""
    from nn2mip.envs import make

    env = make("push_t")
    torch.manual_seed(seed)
    layers, d = [], env.obs_dim + env.action_dim
    for h in hidden:
        layers += [torch.nn.Linear(d, h), torch.nn.ReLU()]
        d = h
    layers.append(torch.nn.Linear(d, env.obs_dim))
    model = _residual(torch.nn.Sequential(*layers).eval(), env.obs_dim, env.action_dim)
    meta = {"obs_dim": env.obs_dim, "action_dim": env.action_dim, "history": 1,
            "action_low": np.asarray(env.action_low, float).tolist(),
            "action_high": np.asarray(env.action_high, float).tolist(), "random": True}
    return model, meta


def _residual(net, S, A):
    """``y + 20 net(x / 256 - 1)`` (residual, inputs scaled as pixel coordinates), a module that
    lowers itself (``nn2mip_lower``: the IR graph with the skip and the scaling folded in)."""
    from nn2mip.ir import Graph

    class Model(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, x):
            return x[:, :S] + 20.0 * self.net(x / 256.0 - 1.0)

        def relu_count(self) -> int:
            return sum(m.out_features for m in net if isinstance(m, torch.nn.Linear)) - S

        def nn2mip_lower(self, **_):
            g = Graph(f"random{self.relu_count()}")
            x = g.add_input("x", S + A)
            prev, lin = x, [m for m in net if isinstance(m, torch.nn.Linear)]
            for k, m in enumerate(lin):
                W = m.weight.detach().double().numpy()
                b = m.bias.detach().double().numpy()
                if k == 0:  # fold the input normalisation in
                    b = b - W.sum(1)
                    W = W / 256.0
                if k == len(lin) - 1:
                    skip = np.zeros((S, S + A))
                    skip[np.arange(S), np.arange(S)] = 1.0
                    prev = g.add_affine("out", {prev: 20.0 * W, x: skip}, 20.0 * b)
                else:
                    z = g.add_affine(f"z{k}", {prev: W}, b)
                    prev = g.add_activation(f"a{k}", z, "relu")
            g.set_outputs([prev])
            return g

    return Model().eval()


def make_planners(model, setup, H, budget, cost, seed=0, batch=32, warm_fraction=0.3):
    """``(bab, mppi)`` at horizon ``H`` with ``budget`` seconds a plan: BaB warm-started by the
    tuned MPPI, and the tuned MPPI itself."""
    from nn2mip.control.factory import make_planner

    bab = make_planner("bab", model, setup, horizon=H, time_limit=budget, cost=cost, seed=seed,
                       batch=batch, warm_fraction=warm_fraction, warm_options=TUNED_MPPI,
                       local_noise=TUNED_MPPI["noise"], local_temperature=TUNED_MPPI["temperature"])
    mppi = make_planner("mppi", model, setup, horizon=H, time_limit=budget, cost=cost, seed=seed, **TUNED_MPPI)
    return bab, mppi


def plan_row(model, bab, mppi, problem, cost) -> dict:
    """BaB's and MPPI's plans of one problem: costs under the model, BaB's bound and search
    statistics, ``ratio_bab_to_mppi``."""
    from nn2mip.control.rollout import evaluate

    (hist, goal) = problem
    bab.reset()
    mppi.reset()
    t0 = time.perf_counter()
    bplan = bab.plan(hist, goal)
    b_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    mplan = mppi.plan(hist, goal)
    m_s = time.perf_counter() - t0
    bc, mc = evaluate(model, hist[0], hist[1], np.stack([bplan, mplan]), cost, goal)
    st = bab.last_stats
    return {"bab": {"cost": float(bc), "seconds": round(b_s, 2), "best_bound": st["best_bound"],
                    "gap_abs": st["gap_abs"], "gap_rel": st["gap"], "subdomains": st["subdomains"],
                    "open": st["open"], "pruned": st["pruned"], "rounds": st["rounds"],
                    "warm_objective": st["warm_objective"], "status": st["status"]},
            "mppi": {"cost": float(mc), "seconds": round(m_s, 2)},
            "ratio_bab_to_mppi": float(bc / mc) if mc else None}


def mip_row(model, setup, H, budget, problem, cost, solve: bool):
    """The MIP's size (and with ``solve``, CBC's answer in ``budget`` seconds) on one problem."""
    from nn2mip.control.factory import make_planner
    from nn2mip.control.rollout import evaluate
    from nn2mip.solvers.gurobi import RESTRICTED_LIMITS

    (hist, goal) = problem
    t0 = time.perf_counter()
    try:
        p = make_planner("mip", model, setup, horizon=H, time_limit=budget, cost=cost, warm_start="mppi",
                         warm_planner={"name": "mppi", "time_limit": 0.2 * budget, "samples": 1000, "noise": 0.05,
                                       "temperature": 0.01})
    except Exception as exc:  # the size check (ProgramTooLargeError) or a solver failing to build
        return {"built": False, "error": f"{type(exc).__name__}: {str(exc)[:300]}",
                "build_s": round(time.perf_counter() - t0, 2)}
    build_s = time.perf_counter() - t0
    m = p.program.model
    row = {"built": True, "build_s": round(build_s, 2), "vars": int(m.num_cols), "rows": int(m.num_rows),
           "binaries": int(m.num_int),
           "fits_size_limited_gurobi": bool(m.num_cols <= RESTRICTED_LIMITS["variables"]
                                            and m.num_rows <= RESTRICTED_LIMITS["constraints"])}
    if solve:
        t1 = time.perf_counter()
        plan = p.plan(hist, goal)
        st = p.last_stats
        row.update({"seconds": round(time.perf_counter() - t1, 2), "status": st["status"],
                    "plan_source": st.get("plan_source"), "mip_objective": st["objective"],
                    "best_bound": st["best_bound"], "gap": st["gap"],
                    "cost": float(evaluate(model, hist[0], hist[1], plan[None], cost, goal)[0])})
    return row


def relaxation_width(model, setup, problem, planner, samples: int = 4000, seed: int = 0) -> dict:
    """How loose the bounds are at the root: the mean width of the next state's interval over the
    whole action box at H=1, from BaB's forward linear bounds, from nn2mip's CROWN pass
    (``propagate_symbolic``) and from sampled pushes (a lower estimate of the reachable width)."""
    from nn2mip.control.rollout import rollout
    from nn2mip.lowering import lower
    from nn2mip.passes.interval_bounds import propagate
    from nn2mip.passes.symbolic_bounds import propagate_symbolic

    (hist, _goal) = problem
    lo = torch.as_tensor(np.asarray(setup["action_low"], float))[None]
    hi = torch.as_tensor(np.asarray(setup["action_high"], float))[None]
    fwd = planner.bounds.__class__(planner.bounds.step, horizon=1, state_dim=planner.state_dim,
                                   action_dim=planner.action_dim, history=planner.history)
    y = fwd.states(hist[0], hist[1], lo, hi)[0]
    g = lower(planner.graph, passes=None)
    g.set_input_bounds(np.concatenate([np.asarray(hist[0], float).reshape(-1), np.asarray(hist[1], float).reshape(-1),
                                       lo[0].numpy()]),
                       np.concatenate([np.asarray(hist[0], float).reshape(-1), np.asarray(hist[1], float).reshape(-1),
                                       hi[0].numpy()]))
    with np.errstate(invalid="ignore"):
        propagate(g)
        propagate_symbolic(g)
    clo, chi = g.output_bounds()
    gen = torch.Generator().manual_seed(seed)
    acts = lo + (hi - lo) * torch.rand((samples, lo.shape[1]), generator=gen, dtype=torch.float64)
    with torch.no_grad():
        nxt = rollout(model, hist[0], hist[1], acts[:, None].float()).double()[:, 1]
    samp = (nxt.max(0).values - nxt.min(0).values).mean()
    return {"forward_width": float((y.u - y.l).mean()), "crown_width": float(np.mean(chi - clo)),
            "sampled_width": float(samp), "forward_over_sampled": float((y.u - y.l).mean() / samp),
            "crown_over_sampled": float(np.mean(chi - clo) / samp)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", help="a pushing checkpoint (nn2mip train ... on push_t data)")
    ap.add_argument("--random", action="store_true", help="a freshly initialised 768-ReLU model instead")
    ap.add_argument("--horizons", default="5,10")
    ap.add_argument("--budget", type=float, default=3.0, help="seconds per plan (every planner)")
    ap.add_argument("--problems", type=int, default=4)
    ap.add_argument("--batch", type=int, default=32, help="BaB subdomains split per round")
    ap.add_argument("--warm-fraction", type=float, default=0.3, help="BaB's share of the budget for its MPPI "
                    "warm start")
    ap.add_argument("--mip", action="store_true", help="also solve the MIP with CBC in the same budget")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="horizon 2, 1 problem, 1 s")
    ap.add_argument("--output", help="write the summary JSON here")
    ap.add_argument("--width-only", action="store_true", help="print relaxation_width_h1 and stop")
    args = ap.parse_args(argv)
    if not args.model and not args.random:
        ap.error("give --model PATH or --random")
    if args.quick:
        args.horizons, args.problems, args.budget = "2", 1, 1.0
    torch.set_num_threads(1)
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import problems
    from nn2mip.sparsify.spectrum import count_relus

    model, meta = build_model(args)
    env = make("push_t")
    setup = planner_setup(meta, env)
    relus = count_relus(model)  # not every hidden unit: a sparsified model's are ReLU, identity or zero
    cost = Cost()
    probs = problems(env, args.problems, setup["history"], seed=args.seed)
    rows = []
    width = None
    for H in (int(h) for h in args.horizons.split(",")):
        bab, mppi = make_planners(model, setup, H, args.budget, cost, args.seed, args.batch, args.warm_fraction)
        if width is None:
            width = relaxation_width(model, setup, probs[0], bab, seed=args.seed)
            print(json.dumps({"model": args.model or "random", "relus": relus, "relaxation_width_h1": width}),
                  flush=True)
            if args.width_only:
                return 0
        for k, (hist, goal) in enumerate(probs):
            row = {"horizon": H, "problem": k, "relus": relus, "budget_s": args.budget,
                   **plan_row(model, bab, mppi, (hist, goal), cost)}
            if k == 0 or args.mip:
                row["mip"] = mip_row(model, setup, H, args.budget, (hist, goal), cost, args.mip)
            print(json.dumps(row), flush=True)
            rows.append(row)
    summary = {"model": args.model or "random 12-256-256-256-8 (fresh init)", "relus": relus,
               "budget_s": args.budget, "problems": args.problems, "batch": args.batch, "seed": args.seed,
               "warm_fraction": args.warm_fraction, "relaxation_width_h1": width,
               "machine_threads": torch.get_num_threads(), "horizons": {}}
    for H in sorted({r["horizon"] for r in rows}):
        rs = [r for r in rows if r["horizon"] == H]
        med = lambda f: float(np.median([f(r) for r in rs]))  # noqa: E731
        mips = [r["mip"] for r in rs if "mip" in r]
        summary["horizons"][str(H)] = {
            "bab_cost_median": med(lambda r: r["bab"]["cost"]), "mppi_cost_median": med(lambda r: r["mppi"]["cost"]),
            "ratio_bab_to_mppi_median": med(lambda r: r["ratio_bab_to_mppi"]),
            "bab_gap_rel_median": med(lambda r: r["bab"]["gap_rel"]),
            "bab_gap_abs_median": med(lambda r: r["bab"]["gap_abs"]),
            "bab_best_bound_median": med(lambda r: r["bab"]["best_bound"]),
            "bab_subdomains_median": med(lambda r: r["bab"]["subdomains"]),
            "bab_seconds_max": max(r["bab"]["seconds"] for r in rs),
            "mip": mips[0] if len(mips) == 1 else mips}
    print(json.dumps({"summary": summary}), flush=True)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
