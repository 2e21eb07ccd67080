"""PWA recovery (paper §4, Fig. "Recover the ground truth piecewise affine functions"):
sparsify an over-parameterised MLP down to 2 ReLUs on samples of a 4-piece PWA function
and check it found the true function and region partition; L1 channel pruning beside it.

``run(quick=..., out_dir=...)`` is what ``examples/pwa_recovery.py`` and ``nn2mip demo pwa``
call. It writes ``results.json`` and ``regions.png`` into ``out_dir``.
"""

from __future__ import annotations

import copy
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

import nn2mip
from nn2mip.envs import pwa
from nn2mip.fileio import atomic_path, check_writable
from nn2mip.sparsify import regions
from nn2mip.sparsify.modules import SparseMLP, fold_normalization
from nn2mip.sparsify.prune import prune_l1
from nn2mip.sparsify.rounds import sparsify

SCHEDULE = [25, 20, 15, 10, 6, 4, 2]  # the paper's rounds
# The paper trains with lr 1e-4 and 6,000 epochs per round; these settings reach the same
# 2-ReLU recovery in minutes on a CPU (higher lr, a fast lr for the gate logits, a short
# weights-only polish of each saved model; a round whose validation error jumps is redone).
FULL = dict(hidden=[96, 192, 192, 96], epochs_initial=200, epochs_search=60, epochs_per_round=100,
            epochs_polish=30, lr=1e-3, lr_gates=1e-2, batch_size=400, lam_relu=2e-3, lam_id=1e-4, lam_reg=0.0,
            retries=2)
QUICK = dict(FULL, hidden=[48, 96, 96, 48], epochs_initial=120, epochs_search=40, epochs_per_round=60,
             epochs_polish=20)
BOX_LO, BOX_HI = np.array([-1.0, -1.0]), np.array([1.0, 1.0])


def _model_numpy(model):
    def f(x):
        with torch.no_grad():
            return model(torch.as_tensor(x, dtype=torch.float32)).numpy()[:, 0].astype(float)
    return f


def merged_pieces(graph, pieces, tol: float):
    """Map pattern code -> piece id, merging patterns whose affine maps agree within ``tol``
    (a ReLU with a negligible kink splits a region without changing the function)."""
    ids, reps = {}, []
    for p in pieces:
        key = np.concatenate([p.A.ravel(), p.c.ravel()])
        for j, r in enumerate(reps):
            if np.max(np.abs(r - key)) <= tol:
                ids[regions.piece_code(p)] = j
                break
        else:
            ids[regions.piece_code(p)] = len(reps)
            reps.append(key)
    return ids


def analyse(model, fn: pwa.PWAFunction, grid_n: int = 201) -> dict:
    """Grid error, compiled size, region partition and sympy form of one (raw-units) model."""
    G = pwa.grid(grid_n)
    yt = fn(G)
    out_range = float(yt.max() - yt.min())
    yp = _model_numpy(model)(G)
    rmse = float(np.sqrt(np.mean((yp - yt) ** 2)))
    graph = nn2mip.lower(model, input_bounds=(BOX_LO, BOX_HI))
    summ = graph.summary()
    # the IR must compute what torch computes (exactness of the lowering)
    ir_err = float(np.max(np.abs(graph.evaluate(G)[:, 0] - yp)))
    res = {"grid_rmse": rmse, "grid_rmse_pct_of_range": 100 * rmse / out_range, "output_range": out_range,
           "max_abs_error": float(np.max(np.abs(yp - yt))), "binaries": int(summ.binaries),
           "relu_units_after_passes": int(summ.relu), "ir_vs_torch_max_diff": ir_err}
    if summ.relu <= 10:
        pieces = regions.affine_pieces(graph)
        ids = merged_pieces(graph, pieces, tol=1e-3 * max(out_range, 1e-9))
        found = np.array([ids[c] for c in regions.pattern_codes(graph, G)])
        agree, mapping = regions.region_agreement(fn.piece(G), found)
        res.update(region_agreement=agree, pieces_found=int(len(np.unique(found))),
                   piecewise=str(regions.to_sympy(pieces, points=G)), found_pieces_on_grid=found,
                   piece_mapping=mapping)
    else:
        res.update(region_agreement=None, pieces_found=None, piecewise=None)
    return res


def run_function(name: str, settings: dict, seed: int = 0, progress: bool = True) -> dict:
    """Sparsify and prune on one function; return the analyses and the spectra."""
    fn = pwa.get_function(name)
    X, Y = pwa.sample(fn, 1600, seed=seed)
    Xv, Yv = pwa.sample(fn, 400, seed=seed + 1000)
    y_mean, y_std = float(Y.mean()), float(Y.std())
    tr = (torch.as_tensor(X), torch.as_tensor((Y - y_mean) / y_std))
    va = (torch.as_tensor(Xv), torch.as_tensor((Yv - y_mean) / y_std))
    s = dict(settings)
    hidden = s.pop("hidden")
    torch.manual_seed(seed)
    net = SparseMLP(2, 1, hidden)
    t0 = time.perf_counter()
    c0 = time.process_time()
    ours = sparsify(net, tr, va, schedule=SCHEDULE, seed=seed, progress=progress, **s)
    t_ours, c_ours = time.perf_counter() - t0, time.process_time() - c0
    # the baseline starts from the same full model and gets the same epochs per round
    t0, c0 = time.perf_counter(), time.process_time()
    base = prune_l1(ours.models[0], tr, va, schedule=SCHEDULE, epochs_initial=0, pretrained=True,
                    epochs_per_round=s["epochs_per_round"] + s["epochs_polish"], lr=s["lr"],
                    lam_reg=s["lam_reg"], batch_size=s["batch_size"], seed=seed, progress=progress)
    t_base, c_base = time.perf_counter() - t0, time.process_time() - c0
    out = {"function": name, "true_piecewise": str(fn.sympy()), "seconds": {"ours": t_ours, "baseline": t_base},
           "cpu_seconds": {"ours": c_ours, "baseline": c_base}}
    for key, spec in (("ours", ours), ("baseline", base)):
        m2 = fold_normalization(copy.deepcopy(spec[2]), y_mean=y_mean, y_std=y_std).eval()
        a = analyse(m2, fn)
        # at 4 ReLUs (one per hidden layer) a pruned ReLU MLP is not forced to be constant
        a4 = analyse(fold_normalization(copy.deepcopy(spec[4]), y_mean=y_mean, y_std=y_std).eval(), fn)
        a["at_4_relus"] = {k: a4[k] for k in ("grid_rmse_pct_of_range", "region_agreement", "binaries",
                                              "pieces_found")}
        G = pwa.grid(101)
        yt = fn(G)
        a["spectrum"] = []
        for m, b, n, e in zip(spec.models, spec.budgets, spec.relu_counts, spec.val_errors):
            raw = fold_normalization(copy.deepcopy(m), y_mean=y_mean, y_std=y_std).eval()
            rmse = float(np.sqrt(np.mean((_model_numpy(raw)(G) - yt) ** 2)))
            a["spectrum"].append({"budget": b, "relus": n, "val_mse_normalised": e,
                                  "grid_rmse_pct_of_range": 100 * rmse / float(yt.max() - yt.min())})
        out[key] = a
    out["ours"]["round_attempts"] = [r.get("attempt", 0) + 1 for r in ours.meta["rounds"]]
    out["_spectra"] = (ours, base)
    return out


def plot(results: list[dict], path, grid_n: int = 201) -> None:
    """True vs recovered regions (ours, pruning baseline), one row per function."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 3, figsize=(11, 3.6 * len(results)), squeeze=False)
    G = pwa.grid(grid_n)
    for row, r in zip(axes, results):
        fn = pwa.get_function(r["function"])
        panels = [("ground truth", fn.piece(G), None)]
        for key, title in (("ours", "Gumbel sparsified"), ("baseline", "L1 channel pruning")):
            a = r[key]
            if a.get("found_pieces_on_grid") is None:
                panels.append((title, np.zeros(len(G), int), a))
                continue
            mapped = np.array([a["piece_mapping"].get(int(c), 4 + int(c)) for c in a["found_pieces_on_grid"]])
            panels.append((title, mapped, a))
        for ax, (title, lab, a) in zip(row, panels):
            ax.imshow(lab.reshape(grid_n, grid_n), origin="lower", extent=(-1, 1, -1, 1), cmap="tab10",
                      vmin=0, vmax=9, interpolation="nearest")
            if a is not None:
                agr = a.get("region_agreement")
                title += f"\nRMSE {a['grid_rmse_pct_of_range']:.2f}% of range"
                title += f", regions {100 * agr:.1f}%" if agr is not None else ""
            ax.set_title(f"{r['function']}: {title}", fontsize=9)
            ax.set_xlabel("x1")
            ax.set_ylabel("x2")
    fig.tight_layout()
    with atomic_path(path, force=True, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _jsonable(r: dict) -> dict:
    out = {}
    for k, v in r.items():
        if k.startswith("_") or k in ("found_pieces_on_grid", "piece_mapping"):
            continue
        out[k] = _jsonable(v) if isinstance(v, dict) else v
    return out


def run(quick: bool = False, out_dir="results/pwa", functions=("pwa1", "pwa2"), seed: int = 0,
        progress: bool = True, force: bool = False, save_spectra: bool = False) -> dict:
    """Run the PWA recovery experiment; write ``results.json`` and ``regions.png`` to ``out_dir``.

    Returns the JSON-able summary (per function: grid RMSE as % of the output range, region
    agreement, binaries after compilation, the recovered ``sympy.Piecewise``, for our 2-ReLU
    model and the pruning baseline's). Refuses to overwrite existing results without ``force``.
    """
    torch.set_num_threads(1)  # the machine is shared; one core is what the timings assume
    out = Path(out_dir)
    check_writable(out / "results.json", force=force)
    check_writable(out / "regions.png", force=force)
    settings = QUICK if quick else FULL
    t0, c0 = time.perf_counter(), time.process_time()
    results = [run_function(name, settings, seed=seed, progress=progress) for name in functions]
    summary = {"quick": quick, "settings": settings, "schedule": SCHEDULE, "seed": seed,
               "seconds_total": time.perf_counter() - t0, "cpu_seconds_total": time.process_time() - c0,
               "machine": {"python": platform.python_version(), "torch": torch.__version__,
                           "threads": torch.get_num_threads(), "cpus": _cpu_count(), "load_avg": _load()},
               "functions": {r["function"]: _jsonable(r) for r in results}}
    out.mkdir(parents=True, exist_ok=True)
    plot(results, out / "regions.png")
    if save_spectra:
        for r in results:
            ours, base = r["_spectra"]
            ours.save(out / f"{r['function']}_spectrum", force=force)
            base.save(out / f"{r['function']}_pruned", force=force)
    with atomic_path(out / "results.json", force=force) as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    summary["_results"] = results
    return summary


def _cpu_count():
    import os

    return os.cpu_count()


def _load():
    import os

    try:
        return list(os.getloadavg())
    except OSError:
        return None


def report(summary: dict) -> str:
    """A readable report of :func:`run`'s summary."""
    lines = [f"PWA recovery ({'quick' if summary['quick'] else 'full'}): {summary['seconds_total']:.0f} s wall, "
             f"{summary['cpu_seconds_total']:.0f} s CPU"]
    for name, r in summary["functions"].items():
        lines.append(f"\n{name}: true f = {r['true_piecewise']}")
        for key in ("ours", "baseline"):
            a = r[key]
            agr = a.get("region_agreement")
            lines.append(f"  {key:<9} 2-ReLU model: grid RMSE {a['grid_rmse_pct_of_range']:.3f}% of range, "
                         f"region agreement {'n/a' if agr is None else f'{100 * agr:.2f}%'}, "
                         f"binaries {a['binaries']}")
            if a.get("piecewise"):
                lines.append(f"            recovered: {a['piecewise']}")
            a4 = a["at_4_relus"]
            agr4 = a4["region_agreement"]
            lines.append(f"            at 4 ReLUs: grid RMSE {a4['grid_rmse_pct_of_range']:.3f}% of range, region "
                         f"agreement {'n/a' if agr4 is None else f'{100 * agr4:.2f}%'}")
            curve = ", ".join(f"{e['relus']}:{e['grid_rmse_pct_of_range']:.2f}%" for e in a["spectrum"])
            lines.append(f"            spectrum (ReLUs: grid RMSE): {curve}")
    return "\n".join(lines)
