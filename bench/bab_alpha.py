"""alpha-CROWN against CROWN in the branch-and-bound planner's lower bounds, in the same run.

:class:`nn2mip.control.bab.BaBPlanner` bounds each subdomain by back-substituting the cost's
linear pieces through the horizon-unrolled IR (CROWN at the forward pass's intervals);
``alpha_iters > 0`` optimises the lower slopes of the unstable ReLUs per box (projected Adam,
the best iterate kept: never below CROWN). This bench measures what that buys, per case:

* ``root``: the bound of the root box alone (the whole action box, shrunk by the push region
  where there is one) with ``alpha_iters`` in ``--root-iters`` (0 = CROWN), and its seconds:
  the cleanest number (no search, no timing noise in the bound itself);
* ``search``: BaB at equal time per plan (``--budget``) under each of ``--configs``
  (``[ROOT+]ITERS[@ROUNDS]``: ``ROOT`` alpha-CROWN steps at the root (default ``ITERS``), ``ITERS``
  in each branching round, in the first ``ROUNDS`` rounds only if given; ``0``: CROWN): certified
  bound, relative gap, subdomains bounded, plan cost; per problem the ratios to the CROWN run
  (``bound``, ``gap``, ``subdomains``), medians in the summary. With ``--max-rounds`` every run
  stops after that many rounds instead (equal work, not equal time: give a budget that is not
  reached, e.g. ``--budget 30 --warm-fraction 0.03``).

Cases (``--cases``):

* ``push24``: a 24-ReLU push-T checkpoint (``--push-model``; ``nn2mip collect push_t -n 10000``,
  ``nn2mip train --hidden 24 --epochs 20 --patience 5``), seeded push-T problems
  (:func:`nn2mip.experiments.spectra.problems`), L1 cost, at ``--push-horizons``;
* ``obstacles``: push_t_obstacles scenes as in bench/obstacles_open_loop.py (its 24-ReLU model
  trained here for ``--train-seconds``, the push region and the hard obstacle constraint), at
  ``--obstacle-horizons``;
* ``full768``: bench/bab.py's freshly initialised 12-256-256-256-8 model (768 ReLUs; random
  weights, no checkpoint) at ``--full-horizons``.

Prints one JSON line per plan, then the summary; ``-o`` writes ``{"summary", "rows"}``.

    nice -n 10 python bench/bab_alpha.py --push-model runs/bab/push_dense24.pt -o results/bab_planner/alpha_crown.json
    python bench/bab_alpha.py --quick --push-model runs/bab/push_dense24.pt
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bab import TUNED_MPPI  # noqa: E402 - bench/bab.py: the same BaB settings


def parse_config(text: str) -> dict:
    """``"10"`` -> alpha_iters 10 at the root and every round; ``"10@2"`` -> the root and the first 2
    rounds; ``"50+0"`` -> 50 steps at the root, none after; ``"0"`` -> CROWN."""
    head, _, rounds = text.partition("@")
    root, _, iters = head.rpartition("+")
    return {"alpha_iters": int(iters), "alpha_root_iters": int(root) if root else int(iters),
            "alpha_rounds": int(rounds) if rounds else None}


def root_bounds(planner, hist, goal, iters_list) -> dict:
    """The root box's bound (the box the planner starts from) per ``alpha_iters``, with seconds."""
    p = getattr(planner, "inner", planner)  # the obstacle scenes wrap the planner
    lo = torch.as_tensor(np.tile(p.action_low, p.horizon), dtype=p.dtype)[None]
    hi = torch.as_tensor(np.tile(p.action_high, p.horizon), dtype=p.dtype)[None]
    lo, hi = p.cons.tighten(lambda a, b: p.bounds.states(hist[0], hist[1], a, b), hist[0][-1], lo, hi)
    out = {}
    for k in iters_list:
        t0 = time.perf_counter()
        lb = float(p.lower_bounds(hist[0], hist[1], goal, lo, hi, alpha_iters=k).lb[0])
        out[str(k)] = {"bound": lb, "seconds": round(time.perf_counter() - t0, 4)}
    return out


def run_plan(planner, hist, goal, score=None) -> dict:
    planner.reset()
    t0 = time.perf_counter()
    plan = planner.plan(hist, goal)
    st = planner.last_stats
    row = {"seconds": round(time.perf_counter() - t0, 2), "objective": st["objective"],
           "best_bound": st["best_bound"], "gap_rel": st["gap"], "gap_abs": st["gap_abs"],
           "subdomains": st["subdomains"], "rounds": st["rounds"], "status": st["status"]}
    if score is not None:
        row.update(score(plan))
    return row


def compare(rows: list[dict], configs: list[str]) -> dict:
    """Per config: medians over problems and the per-problem ratios to the CROWN run (config ``"0"``)."""
    out = {}
    base = {r["problem"]: r["search"]["0"] for r in rows if "0" in r["search"]}
    for c in configs:
        rs = [r for r in rows if c in r["search"]]
        med = lambda f: float(np.median([f(r["search"][c]) for r in rs]))  # noqa: E731
        e = {"gap_rel_median": med(lambda s: s["gap_rel"]), "best_bound_median": med(lambda s: s["best_bound"]),
             "subdomains_median": med(lambda s: s["subdomains"]), "objective_median": med(lambda s: s["objective"])}
        if c != "0" and base:
            pairs = [(r["search"][c], base[r["problem"]]) for r in rs if r["problem"] in base]
            def ratio(key):  # over the problems where the CROWN run's value is positive
                got = [a[key] / b[key] for a, b in pairs if b[key] > 0]
                return float(np.median(got)) if got else None

            e.update({"bound_ratio_median": ratio("best_bound"), "gap_ratio_median": ratio("gap_rel"),
                      "subdomains_ratio_median": ratio("subdomains"),
                      "bound_higher_share": float(np.mean([a["best_bound"] > b["best_bound"] for a, b in pairs]))})
        out[c] = e
    roots = [r["root"] for r in rows]
    out["root"] = {}
    for k in roots[0]:
        # the ratio over the problems where CROWN's root bound is positive (None where none is)
        ratios = [x[k]["bound"] / x["0"]["bound"] for x in roots if x["0"]["bound"] > 0]
        out["root"][k] = {"bound_median": float(np.median([x[k]["bound"] for x in roots])),
                          "seconds_median": float(np.median([x[k]["seconds"] for x in roots])),
                          "ratio_to_crown_median": float(np.median(ratios)) if ratios else None,
                          "positive_share": float(np.mean([x[k]["bound"] > 0 for x in roots]))}
    return out


def bab_options(args) -> dict:
    return {"batch": args.batch, "warm_fraction": args.warm_fraction, "warm_options": dict(TUNED_MPPI),
            "local_noise": TUNED_MPPI["noise"], "local_temperature": TUNED_MPPI["temperature"], "seed": args.seed,
            "max_rounds": args.max_rounds}


def push_cases(args, name, model, meta, horizons, n_problems, configs, root_iters):
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import problems

    env = make("push_t")
    setup = planner_setup(meta, env)
    probs = problems(env, n_problems, setup["history"], seed=args.seed)
    rows = []
    for H in horizons:
        planners = {c: make_planner("bab", model, setup, horizon=H, time_limit=args.budget, cost=Cost(),
                                    **bab_options(args), **parse_config(c)) for c in configs}
        for k, (hist, goal) in enumerate(probs):
            row = {"case": name, "horizon": H, "problem": k,
                   "root": root_bounds(planners[configs[0]], hist, goal, root_iters), "search": {}}
            for c in configs:
                row["search"][c] = run_plan(planners[c], hist, goal)
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows


def obstacle_cases(args, horizons, configs, root_iters):
    from formulations import push_model
    from obstacles_open_loop import score, setting

    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make
    from nn2mip.experiments.obstacles import build_planner
    from nn2mip.train import checkpoint_meta

    model, ds, epochs = push_model(3000, args.train_seconds, args.seed)
    meta = checkpoint_meta(model, ds, None)
    env = make("push_t_obstacles", n_obstacles=2)
    scenes = list(range(args.seed, args.seed + args.scenes))
    env.reset(seed=scenes[0])
    setup = planner_setup(meta, env)
    rows = []
    for H in horizons:
        cfg, region, constraint = setting(ds, env, args.budget, H)
        cfg.seed = args.seed
        planners = {}
        for c in configs:
            cfg.planner_options = {**cfg.planner_options,
                                   "bab": {**cfg.planner_options.get("bab", {}), **parse_config(c),
                                           "warm_fraction": args.warm_fraction, "max_rounds": args.max_rounds}}
            planners[c] = build_planner(cfg, "bab", model, setup, region, constraint, env, 1.0)
        for s in scenes:
            obs, _ = env.reset(seed=s)
            goal = env.sample_goal(None)
            hist = (np.asarray(obs, float)[None], np.zeros((0, env.action_dim)))
            row = {"case": "obstacles", "horizon": H, "problem": int(s), "search": {}}
            for c in configs:
                p = planners[c]
                p.reset()  # the scene's obstacles
                constraint.set_polygons(env.obstacles)
                if "root" not in row:
                    row["root"] = root_bounds(p, hist, goal, root_iters)
                row["search"][c] = run_plan(p, hist, goal,
                                            lambda plan: {"clear": bool(score(model, constraint, 1.0, hist, goal,
                                                                              plan)["clear"])})
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows, epochs


def plot(summary: dict, path: Path) -> None:
    """Root bound per alpha-CROWN steps (relative to CROWN's; CROWN's 0 drawn at the bound itself)
    and the certified gap per config, medians per case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(summary["by_case"])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4))
    iters = [str(k) for k in summary["root_iters"]]
    for j, case in enumerate(cases):
        root = summary["by_case"][case]["root"]
        ax.plot([int(k) for k in iters], [root[k]["bound_median"] / max(root[iters[-1]]["bound_median"], 1e-9)
                                          for k in iters], marker="o", label=case, color=f"C{j}")
    ax.set_xscale("symlog", linthresh=1)
    ax.set_xlabel("alpha-CROWN steps at the root (0 = CROWN)")
    ax.set_ylabel(f"root bound / the bound at {iters[-1]} steps (median)")
    ax.legend(fontsize=7)
    width = 0.8 / len(summary["configs"])
    for k, c in enumerate(summary["configs"]):
        bx.bar(np.arange(len(cases)) + k * width, [summary["by_case"][case][c]["gap_rel_median"] for case in cases],
               width, label="CROWN" if c == "0" else c, color=f"C{k}")
    bx.set_xticks(np.arange(len(cases)) + 0.4 - width / 2, cases, rotation=30, fontsize=7)
    bx.set_ylabel("certified relative gap (median)")
    bx.legend(fontsize=7)
    bx.set_title(f"{summary['budget_s']:g} s per plan" if summary.get("max_rounds") is None
                 else f"{summary['max_rounds']} rounds per plan", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=60)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="push24,obstacles,full768")
    ap.add_argument("--push-model", help="the 24-ReLU push-T checkpoint (case push24)")
    ap.add_argument("--configs", default="0,10,10@2", help="comma list of ITERS[@ROUNDS] (module doc); 0 first")
    ap.add_argument("--root-iters", default="0,5,10,20,50,100")
    ap.add_argument("--budget", type=float, default=3.0, help="seconds per plan")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--warm-fraction", type=float, default=0.3, help="BaB's MPPI warm start share of the budget")
    ap.add_argument("--max-rounds", type=int, default=None, help="stop every run after this many rounds")
    ap.add_argument("--problems", type=int, default=3)
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--push-horizons", default="5,10")
    ap.add_argument("--obstacle-horizons", default="5,10")
    ap.add_argument("--full-horizons", default="1,2")
    ap.add_argument("--full-problems", type=int, default=2)
    ap.add_argument("--train-seconds", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="one problem per case, the first horizon, 1 s")
    ap.add_argument("-o", "--output")
    ap.add_argument("--plot", help="write the figure here (PNG); with --replot, from --output's JSON")
    ap.add_argument("--replot", action="store_true", help="no runs: plot --output's summary")
    args = ap.parse_args(argv)
    if args.replot:
        plot(json.loads(Path(args.output).read_text())["summary"], Path(args.plot))
        return 0
    torch.set_num_threads(1)
    if args.quick:
        args.problems = args.scenes = args.full_problems = 1
        args.budget, args.train_seconds = 1.0, 3.0
        args.push_horizons, args.obstacle_horizons, args.full_horizons = (
            h.split(",")[0] for h in (args.push_horizons, args.obstacle_horizons, args.full_horizons))
    configs = args.configs.split(",")
    if configs[0] != "0":
        ap.error("--configs must start with 0 (CROWN, the baseline)")
    root_iters = [int(k) for k in args.root_iters.split(",")]
    hs = lambda s: [int(h) for h in s.split(",")]  # noqa: E731
    cases = args.cases.split(",")
    t0 = time.perf_counter()
    rows, notes = [], {}
    if "push24" in cases:
        if not args.push_model:
            ap.error("case push24 needs --push-model (module doc)")
        from nn2mip.checkpoint import load_checkpoint
        model, meta = load_checkpoint(args.push_model)
        rows += push_cases(args, "push24", model, meta, hs(args.push_horizons), args.problems, configs, root_iters)
        from nn2mip.sparsify.spectrum import count_relus

        # the case is named for its usual checkpoint; any push-T checkpoint runs (count its ReLUs)
        notes["push24"] = {"model": args.push_model, "relus": count_relus(model)}
    if "obstacles" in cases:
        got, epochs = obstacle_cases(args, hs(args.obstacle_horizons), configs, root_iters)
        rows += got
        notes["obstacles"] = {"model": "bench/formulations.py push_model (hidden 12,12; 3000 pushes)", "relus": 24,
                              "epochs": epochs, "scenes": args.scenes}
    if "full768" in cases:
        from bab import build_model
        model, meta = build_model(argparse.Namespace(model=None, seed=args.seed))
        rows += push_cases(args, "full768", model, meta, hs(args.full_horizons), args.full_problems, configs,
                           root_iters)
        notes["full768"] = {"model": "random 12-256-256-256-8 (fresh init, seed %d; no checkpoint)" % args.seed,
                            "relus": 768}
    summary = {"budget_s": args.budget, "batch": args.batch, "max_rounds": args.max_rounds,
               "warm_fraction": args.warm_fraction, "configs": configs, "root_iters": root_iters,
               "cases": notes, "seconds": round(time.perf_counter() - t0, 1),
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0],
                           "threads": torch.get_num_threads()},
               "by_case": {}}
    for case in dict.fromkeys(r["case"] for r in rows):
        for H in sorted({r["horizon"] for r in rows if r["case"] == case}):
            summary["by_case"][f"{case}_H{H}"] = compare([r for r in rows if r["case"] == case and r["horizon"] == H],
                                                         configs)
    print(json.dumps({"summary": summary}), flush=True)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    if args.plot:
        plot(summary, Path(args.plot))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
