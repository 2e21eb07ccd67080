"""The sorting rows of the pruning ablation (Appendix C): our sparsifier vs L1 channel pruning of
the gated InteractionGNN at the same ReLU budgets (:class:`~nn2mip.experiments.sorting.run.SortingRun`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nn2mip.experiments.ablation_report import format_table, plot, table_row
from nn2mip.experiments.common import ResultsFile, say

TAG = "pruning"


def sorting_config(args):
    """The sorting chain's sizes: SortingConfig (quick or default) with ``--sorting-sizes`` applied."""
    from dataclasses import fields

    from nn2mip.experiments.sorting.run import SortingConfig

    over = {}
    types = {f.name: f.type for f in fields(SortingConfig)}
    for item in (args.sorting_sizes or "").split(","):
        if not item.strip():
            continue
        key, _, val = item.partition("=")
        key = key.strip().replace("-", "_")
        if key not in types:
            raise SystemExit(f"--sorting-sizes: unknown key {key!r}; choose from {', '.join(types)}")
        over[key] = tuple(int(v) for v in val.split("/")) if key == "schedule" else (
            float(val) if "." in val or "e" in val else int(val))
    over["seed"] = args.seed
    if args.quick:
        return SortingConfig.quick(**over)
    return SortingConfig(**over)


def run_sorting(args) -> dict:
    """Ours vs L1 channel pruning of the sorting GNN: errors vs ReLUs -> ``pruning_sorting*.json/png``."""
    from nn2mip.experiments.sorting.run import SortingRun

    cfg = sorting_config(args)
    scale = "quick" if args.quick else ("custom" if args.sorting_sizes else "default")
    suffix = "" if scale == "default" else f"_{scale}"
    run = SortingRun(cfg, Path(args.work) / "sorting" / scale, force=args.force, progress=args.progress)
    out = Path(args.results)
    res = ResultsFile(out / f"pruning_sorting{suffix}.json", {"scale": scale, "config": cfg.to_dict()},
                      force=args.force)
    res.set("what", "sorting GNN trained on 2 objects: per-object position error on held-out random-push episodes "
                    "(Euclidean, % of the training data's position range; mean over windows and objects at step 1 "
                    "and step H: with 2 objects and N; a median would be ~0, most objects are not touched), ours vs L1 channel pruning at the same budgets, same full "
                    "model, data, loss and epochs per round")
    pos = run.data().obs.reshape(-1, 2)
    span = float(np.mean(pos.max(0) - pos.min(0)))
    res.set("position_range", span)
    for method, get in (("ours", run.spectrum), ("l1_prune", run.pruned)):
        spec = get()
        for i, budget in enumerate(spec.budgets):
            name = f"sorting/{method}/{'full' if i == 0 else f'relu{budget}'}"
            if res.done(name) and res.get(name).get("source") == spec.meta["cache"]:
                continue
            e = run.errors(spec.models[i])
            two = e[2]
            res.put(name, {"task": "sorting", "method": method, "budget": budget, "relu_count": spec.relu_counts[i],
                           "val_rollout_loss": spec.val_errors[i], "horizon": two["horizon"],
                           "one_step_pct": 100 * two["step1_mean"] / span,
                           "horizon_step_pct": 100 * two["stepH_mean"] / span,
                           "by_objects_pct": {n: {"one_step_mean": 100 * v["step1_mean"] / span,
                                                  "horizon_step_mean": 100 * v["stepH_mean"] / span}
                                              for n, v in e.items()},
                           "source": spec.meta["cache"]})
            say(TAG, f"{name}: {spec.relu_counts[i]} ReLUs, mean error (2 objects) step 1 "
                     f"{100 * two['step1_mean'] / span:.2f}%, step {two['horizon']} "
                     f"{100 * two['stepH_mean'] / span:.2f}%")
    rows = []
    for b in cfg.schedule:
        row = {"task": "sorting", "relus": b}
        for m in ("ours", "l1_prune"):
            e = res.data["cases"].get(f"sorting/{m}/relu{b}")
            if e:
                row[m] = {**table_row(e), "by_objects_pct": e["by_objects_pct"]}
        rows.append(row)
    res.set("table", rows)
    if run.seconds:
        res.set("seconds", {**res.data.get("seconds", {}), **run.seconds})
    plot(res.data, ["sorting"], out / f"pruning_sorting{suffix}.png")
    print(format_table(rows))
    return {**res.data, "path": str(res.path)}
