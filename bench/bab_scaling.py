"""Scaling: plan quality at equal time as the pushing model grows, for the MIP (CBC) and BaB.

For each pushing checkpoint of ``--models`` (its ReLU count read from the model), at each horizon
of ``--horizons``, from the same ``--problems`` seeded push-T problems
(:func:`nn2mip.experiments.spectra.problems`), with ``--budget`` seconds a plan for every planner
(bench/bab.py's settings and functions):

* ``mppi``: the tuned MPPI (1000 samples, noise 0.05, temperature 0.01), the reference;
* ``bab``: :class:`nn2mip.control.bab.BaBPlanner` (MPPI warm start, ``--warm-fraction`` of the
  budget): ``ratio`` (its cost / MPPI's), its certified lower bound and relative gap;
* ``mip``: the MIP with CBC (MPPI warm start, build time excluded, bench/bab.py's ``mip_row``):
  ``built``, ``found`` (CBC returned its own incumbent; otherwise the planner returns the warm
  start), status, ``ratio``, CBC's proven bound and the certified gap of the returned plan,
  variables / rows / binaries and whether they fit a size-limited Gurobi licence.

The certified gap of a plan is ``(cost - bound) / cost`` with the bound its planner proved
(``None`` for the MIP when CBC reported no bound); costs are the L1 distance of the predicted
keypoints to the goal's over the horizon (``Cost()``), evaluated with the torch model. Prints one
JSON object per model, horizon and problem, then the summary (medians over problems, and per model
``relaxation_width_h1``: how much wider BaB's root bounds on the next state are than the spread of
sampled pushes, bench/bab.py's measure);
``--output PREFIX`` writes PREFIX.json (summary and rows) and PREFIX.png (x: ReLUs, log scale;
top: cost / MPPI's per horizon, bottom: certified gap per horizon; MIP and BaB).

    python bench/bab_scaling.py --models runs/scaling/spectrum/model_03_relu15.pt,runs/scaling/push_dense24.pt,\
runs/scaling/push_dense128.pt,runs/scaling/push_full768.pt --horizons 2,5,10 --problems 4 --budget 3 \
        --output results/bab_planner/scaling
    python bench/bab_scaling.py --quick --output /tmp/scaling   # two random tiny models, seconds
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bab  # noqa: E402  (bench/bab.py: the planners' settings, one problem's BaB/MPPI row, the MIP's row)

#: --quick: random residual MLPs of the push-T contract with these hidden widths
QUICK_HIDDEN = ((3,), (4, 4))


def load_models(args) -> list[tuple[str, object, dict]]:
    """``[(label, model, meta)]``: the checkpoints of ``--models``, or ``--quick``'s random ones."""
    if args.quick:
        return [(f"random{'x'.join(map(str, h))}", *bab.random_model(h, args.seed)) for h in QUICK_HIDDEN]
    from nn2mip.checkpoint import load_checkpoint

    return [(Path(p).stem, *load_checkpoint(p)) for p in args.models.split(",") if p]


def certified_gap(cost: float, bound) -> float | None:
    """``(cost - bound) / cost`` of a plan against its planner's proven lower bound (None: no bound).

    CBC proves its bound on the float64 program; the plan's cost comes from the float32 torch model,
    so at a proven optimum the bound can lie a rounding error above the cost: a gap within
    ``-1e-6`` is 0, a larger negative one is kept (it would be a wrong bound)."""
    if bound is None or not np.isfinite(bound):
        return None
    gap = float((cost - bound) / max(abs(cost), 1e-10))
    return 0.0 if -1e-6 <= gap < 0 else gap


def mip_entry(model, setup, H, budget, problem, cost, mppi_cost) -> dict:
    """bench/bab.py's MIP row (CBC with ``budget``) plus ``found``, ``ratio`` and ``certified_gap``."""
    try:
        row = bab.mip_row(model, setup, H, budget, problem, cost, solve=True)
    except Exception as exc:  # a planning failure is a measured outcome here, not a crash of the sweep
        return {"built": True, "found": False, "error": f"{type(exc).__name__}: {str(exc)[:300]}"}
    if row["built"]:
        row["found"] = row["plan_source"] == "solver" and row["status"] in ("optimal", "feasible")
        row["ratio"] = float(row["cost"] / mppi_cost) if mppi_cost else None
        row["certified_gap"] = certified_gap(row["cost"], row["best_bound"])
    else:
        row["found"] = False
    return row


def sweep(entries, horizons, probs, budget, seed=0, batch=32, warm_fraction=0.3, log=print):
    """``(rows, widths)``: one row per model, horizon and problem (see the module doc; ``log`` gets
    each as JSON), and per model how loose BaB's root is (bench/bab.py's ``relaxation_width``: the
    next state's bounds over the whole action box at H=1 against the spread of sampled pushes,
    on the first problem)."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make
    from nn2mip.sparsify.spectrum import count_relus

    env, cost, rows, widths = make("push_t"), Cost(), [], {}
    for label, model, meta in entries:
        setup, relus = planner_setup(meta, env), count_relus(model)
        for H in horizons:
            bab_p, mppi = bab.make_planners(model, setup, H, budget, cost, seed, batch, warm_fraction)
            if label not in widths:
                widths[label] = bab.relaxation_width(model, setup, probs[0], bab_p, seed=seed)
                log(json.dumps({"model": label, "relus": relus, "relaxation_width_h1": widths[label]}))
            for k, problem in enumerate(probs):
                r = bab.plan_row(model, bab_p, mppi, problem, cost)
                r["bab"]["ratio"] = r.pop("ratio_bab_to_mppi")
                r["bab"]["certified_gap"] = r["bab"]["gap_rel"]
                row = {"model": label, "relus": relus, "horizon": H, "problem": k, "budget_s": budget, **r,
                       "mip": mip_entry(model, setup, H, budget, problem, cost, r["mppi"]["cost"])}
                log(json.dumps(row))
                rows.append(row)
    return rows, widths


def _median(values):
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def summarise(rows, widths=None) -> list[dict]:
    """Per model (fewest ReLUs first) and horizon: medians over problems and the MIP's counts."""
    out = []
    for label in sorted({r["model"] for r in rows}, key=lambda m: next(r["relus"] for r in rows if r["model"] == m)):
        mine = [r for r in rows if r["model"] == label]
        per_h = {}
        for H in sorted({r["horizon"] for r in mine}):
            rs = [r for r in mine if r["horizon"] == H]
            mips = [r["mip"] for r in rs]
            built = [m for m in mips if m.get("vars") is not None]
            per_h[str(H)] = {
                "problems": len(rs), "mppi_cost_median": _median(r["mppi"]["cost"] for r in rs),
                "bab_ratio_median": _median(r["bab"]["ratio"] for r in rs),
                "bab_certified_gap_median": _median(r["bab"]["certified_gap"] for r in rs),
                "bab_certified_gap_range": [min(r["bab"]["certified_gap"] for r in rs),
                                            max(r["bab"]["certified_gap"] for r in rs)],
                "bab_optimal": sum(r["bab"]["status"] == "optimal" for r in rs),
                "bab_subdomains_median": _median(r["bab"]["subdomains"] for r in rs),
                "bab_seconds_max": max(r["bab"]["seconds"] for r in rs),
                "mip_built": sum(bool(m.get("built")) for m in mips), "mip_found": sum(bool(m["found"]) for m in mips),
                "mip_optimal": sum(m.get("status") == "optimal" for m in mips),
                "mip_ratio_median": _median(m.get("ratio") for m in mips),
                "mip_certified_gap_median": _median(m.get("certified_gap") for m in mips),
                "mip_no_bound": sum(m.get("certified_gap") is None for m in mips),
                "mip_seconds_max": max((m.get("seconds") or 0.0 for m in mips), default=None),
                "mip_size": ({k: built[0][k] for k in ("vars", "rows", "binaries", "fits_size_limited_gurobi")}
                             if built else None)}
        out.append({"model": label, "relus": mine[0]["relus"], "relaxation_width_h1": (widths or {}).get(label),
                    "horizons": per_h})
    return out


def plot(rows, path) -> None:
    """x: ReLUs (log); top row: cost / MPPI's per horizon; bottom: certified gap per horizon.
    Lines join the medians, dots are problems; a MIP dot is hollow where CBC returned no plan of
    its own (the MPPI warm start stood in) and its gap is drawn at 1 where CBC proved no bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hs = sorted({r["horizon"] for r in rows})
    fig, ax = plt.subplots(2, len(hs), figsize=(3.2 * len(hs), 5.4), sharex=True, squeeze=False)
    style = {"mip": ("tab:blue", "s", "MIP (CBC)"), "bab": ("tab:red", "o", "BaB")}
    rng = np.random.default_rng(0)
    for j, H in enumerate(hs):
        rs = [r for r in rows if r["horizon"] == H]
        relus = sorted({r["relus"] for r in rs})
        for who, (colour, marker, name) in style.items():
            shift = 0.96 if who == "mip" else 1.04  # side by side at each size
            for i, field in enumerate(("ratio", "certified_gap")):
                meds = []
                for n in relus:
                    vals = [(r[who].get(field), r[who].get("found", True)) for r in rs if r["relus"] == n]
                    if field == "certified_gap":
                        vals = [(1.0 if v is None else v, f) for v, f in vals]
                    vals = [(v, f) for v, f in vals if v is not None]
                    jitter = n * shift * np.exp(rng.uniform(-0.03, 0.03, len(vals)))
                    for x, (v, f) in zip(jitter, vals):
                        ax[i, j].scatter(x, v, s=14, marker=marker, edgecolors=colour, alpha=0.6,
                                         facecolors=colour if f else "none", linewidths=0.8)
                    meds.append(np.median([v for v, _ in vals]) if vals else np.nan)
                ax[i, j].plot(np.array(relus) * shift, meds, color=colour, marker=marker, ms=4, lw=1.2,
                              label=name if (i, j) == (0, 0) else None)
        ax[0, j].axhline(1.0, color="grey", lw=0.7, ls="--")
        ax[0, j].set_title(f"H = {H}")
        ax[1, j].set_ylim(-0.03, 1.05)
        ax[1, j].set_xscale("log")
        ax[1, j].set_xticks(relus)
        ax[1, j].set_xticklabels([str(n) for n in relus])
        ax[1, j].minorticks_off()
        ax[1, j].set_xlabel("ReLUs")
    ax[0, 0].set_ylabel("cost / tuned MPPI's")
    ax[1, 0].set_ylabel("certified gap (rel.)")
    ax[0, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"pushing, {rows[0]['budget_s']:g} s per plan (hollow: CBC found no plan, the MIP returned its "
                 "MPPI warm start; gap 1: no bound)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", help="comma-separated pushing checkpoints (nn2mip train / nn2mip sparsify)")
    ap.add_argument("--horizons", default="2,5,10")
    ap.add_argument("--problems", type=int, default=4)
    ap.add_argument("--budget", type=float, default=3.0, help="seconds per plan (every planner)")
    ap.add_argument("--batch", type=int, default=32, help="BaB subdomains split per round")
    ap.add_argument("--warm-fraction", type=float, default=0.3, help="BaB's share of the budget for its MPPI "
                    "warm start")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="two random tiny models, horizons 1,2, 1 problem, 0.5 s")
    ap.add_argument("--output", help="write PREFIX.json (summary and rows) and PREFIX.png")
    args = ap.parse_args(argv)
    if not args.models and not args.quick:
        ap.error("give --models PATH,PATH,... or --quick")
    if args.quick:
        args.horizons, args.problems, args.budget = "1,2", 1, 0.5
    torch.set_num_threads(1)
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import problems

    entries = load_models(args)
    horizons = [int(h) for h in args.horizons.split(",")]
    probs = problems(make("push_t"), args.problems, 1, seed=args.seed)
    t0 = time.perf_counter()
    rows, widths = sweep(entries, horizons, probs, args.budget, args.seed, args.batch, args.warm_fraction,
                 log=lambda s: print(s, flush=True))
    summary = {"budget_s": args.budget, "problems": args.problems, "horizons": horizons, "seed": args.seed,
               "batch": args.batch, "warm_fraction": args.warm_fraction, "mppi": bab.TUNED_MPPI,
               "models": summarise(rows, widths), "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps({"summary": summary}), flush=True)
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
        plot(rows, out.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
