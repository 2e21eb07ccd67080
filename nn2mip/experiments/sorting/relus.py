"""Sorting closed loop vs the ReLUs of the GNN (paper Fig. 6's x-axis), MIP and MPPI.

``examples/sorting_control.py --model-relus B --results DIR`` runs the closed loop with one
model of the spectrum; this script reads several such results files (one per model) and
puts them side by side: per variation, mean final distance and success vs the model's
ReLUs, for each planner, over the episodes every file has (the same seeds ``seed + 1000 N
+ k`` in every file, so the k-th episode starts alike for every model and planner).

    python examples/sorting_relus.py results/sorting/relu8_h1_40episodes/control.json results/sorting/relu16/control.json \\
        results/sorting/relu32/control.json results/sorting/relu64/control.json -o results/sorting/relus
        # -> results/sorting/relus.json, relus.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

TAG = "sorting_relus"


def episodes_of(data: dict, var: str, planner: str) -> dict[int, dict]:
    """The recorded episodes ``k -> episode`` of one variation and planner in a results file."""
    pre = f"control/{var}/{planner}/"
    return {int(k[len(pre):]): e for k, e in data.get("cases", {}).items() if k.startswith(pre)}


def table(files: dict[str, dict], planners=("mip", "mppi")) -> dict:
    """Rows per variation and model: mean final distance and success rate of each planner over
    the episode indices that every file with that variation has, for every planner."""
    if not files:
        raise SystemExit(f"[{TAG}] no results files given")
    seeds = {json.dumps(d["settings"]["control"].get("seed")) for d in files.values()}
    if len(seeds) > 1:
        raise SystemExit(f"[{TAG}] the files use different seeds ({sorted(seeds)}): their episodes do not start alike")
    variations = []
    for d in files.values():
        for v in d.get("control_summary", {}):
            if v not in variations:
                variations.append(v)
    rows = []
    for var in variations:
        # the files that ran this variation (a model without it is left out of its panel)
        have = {f: d for f, d in files.items() if any(episodes_of(d, var, p) for p in planners)}
        eps = {(f, p): episodes_of(d, var, p) for f, d in have.items() for p in planners}
        common = sorted(set.intersection(*(set(e) for e in eps.values()))) if eps else []
        if not common:
            continue
        for f, d in have.items():
            row = {"variation": var, "relus": int(d["control_model"]["relu_count"]), "file": f,
                   "episodes": len(common)}
            for p in planners:
                fin = [eps[(f, p)][k]["final"] for k in common]
                row[p] = {"final_distance_mean": float(np.mean([x["distance"] for x in fin])),
                          "final_distance_sem": float(np.std([x["distance"] for x in fin], ddof=1) / np.sqrt(len(fin)))
                          if len(fin) > 1 else None,
                          "success_rate": float(np.mean([bool(x["success"]) for x in fin]))}
            rows.append(row)
    return {"rows": sorted(rows, key=lambda r: (variations.index(r["variation"]), r["relus"])),
            "planners": list(planners)}


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    variations = list(dict.fromkeys(r["variation"] for r in res["rows"]))
    fig, axes = plt.subplots(1, len(variations), figsize=(3.0 * len(variations), 3.2), squeeze=False)
    for ax, var in zip(axes[0], variations):
        rows = [r for r in res["rows"] if r["variation"] == var]
        x = [r["relus"] for r in rows]
        for p in res["planners"]:
            y = [r[p]["final_distance_mean"] for r in rows]
            e = [r[p]["final_distance_sem"] or 0.0 for r in rows]
            ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=p.upper())
        ax.set_xscale("log", base=2)
        ax.set_xticks(x, [str(v) for v in x])
        ax.set_title(f"{var} ({rows[0]['episodes']} episodes)", fontsize=9)
        ax.set_xlabel("ReLUs of the GNN")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("final distance (mean, s.e.m.)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("sorting: closed loop vs ReLUs, same starts for every model and planner", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None) -> int:
    from nn2mip.experiments.common import ResultsFile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="sorting_control.py results files (control.json), one per model")
    ap.add_argument("-o", "--out", default="results/sorting/relus", help="output path without suffix")
    ap.add_argument("--force", action="store_true", help="overwrite existing outputs")
    args = ap.parse_args(argv)
    files = {}
    for f in args.files:
        try:
            files[f] = json.loads(Path(f).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"[{TAG}] {f}: not a readable results file ({exc})") from None
        if "control_model" not in files[f]:
            raise SystemExit(f"[{TAG}] {f}: not a sorting_control.py results file (no control_model)")
    res = table(files)
    out = Path(args.out)
    from nn2mip.experiments.common import ExperimentError

    try:
        rf = ResultsFile(out.with_suffix(".json"), {"files": list(files)}, force=args.force)
    except ExperimentError as exc:
        raise SystemExit(f"[{TAG}] {exc}") from None
    rf.set("what", "sorting closed loop per model of the spectrum: mean final distance / success of MIP and MPPI "
                   "over the episode indices common to every file (same seeds)")
    rf.set("table", res)
    plot(res, out.with_suffix(".png"))
    for r in res["rows"]:
        print(f"[{TAG}] {r['variation']} {r['relus']:>3} ReLUs ({r['episodes']} ep): " + "  ".join(
            f"{p} {r[p]['final_distance_mean']:.0f} ({r[p]['success_rate']:.0%})" for p in res["planners"]))
    return 0
