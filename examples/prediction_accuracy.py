"""Long-horizon prediction accuracy of the spectrum models (paper Fig. 4a).

Per task: collect random pushes (or ``--data``), train the full ReLU model on the
multi-step rollout loss, sparsify it to a ReLU schedule (the paper's pushing schedule
36, 24, 18, 15 by default), and measure every model's open-loop prediction error on
held-out test episodes at each step 1..horizon: the median with the 25th-75th percentile
band over test windows, as a percentage of each state dimension's data range (RMSE over
the state dimensions), beside the no-motion baseline ``y_{t+k} = y_t``.

    python examples/prediction_accuracy.py --quick            # minutes on 2 cores
    python examples/prediction_accuracy.py                    # the paper's sizes (hours)
    python examples/prediction_accuracy.py --tasks push_t --data runs/push.npz

Outputs: ``results/prediction/<task>/prediction[_quick].json`` and ``.png``. Intermediate
stages (data, full model, spectrum) are cached under ``--work`` and reused on a rerun, as
are finished result cases; ``--force`` recomputes everything.

Sorting: ``examples/sorting.py --save DIR`` trains and sparsifies the GNN; pass that DIR as
``--sorting-spectrum DIR`` to add its per-step errors (per-object position error in % of
the workspace's data range, on fresh 2-object test episodes) to
``results/prediction/sorting/``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from nn2mip.experiments import (
    ResultsFile,
    TaskRun,
    add_run_arguments,
    int_list,
    save_figure,
    say,
    scale_note,
    scale_of,
    suffix_of,
    task_config,
)

TASKS = ("push_t", "rope")
TAG = "prediction"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny data and few epochs (minutes; a smoke run)")
    p.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated tasks (default {','.join(TASKS)}; "
                                                            "cartpole and reacher work too)")
    p.add_argument("--data", help="a dataset (nn2mip collect) to train on instead of collecting; one task only")
    p.add_argument("--transitions", type=int, help="training transitions (default: paper 50,000/60,000; quick 3,000)")
    p.add_argument("--schedule", help="ReLU budgets, comma separated (default 36,24,18,15)")
    p.add_argument("--hidden", help="hidden widths, comma separated (default 256,256,256; quick 64,64)")
    p.add_argument("--horizon", type=int, help="prediction steps (default 20; quick 10)")
    p.add_argument("--epochs", type=int, help="max epochs of the full model (default 200; quick 15)")
    p.add_argument("--epochs-search", type=int, help="gate-learning epochs before the rounds (default 100; quick 10)")
    p.add_argument("--epochs-per-round", type=int, help="epochs per sparsification round (paper 400/500; quick 4)")
    p.add_argument("--sorting-spectrum", metavar="DIR",
                   help="a GNN spectrum from examples/sorting.py --save DIR: add sorting's prediction errors")
    p.add_argument("--sorting-objects", default="2,1",
                   help="test episodes' colours,objects-per-colour for --sorting-spectrum (default 2,1)")
    add_run_arguments(p, "results/prediction")
    return p.parse_args(argv)


def configs(args) -> list:
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    if "sorting" in tasks:  # the GNN comes from examples/sorting.py, not from this script's MLP chain
        if not args.sorting_spectrum:
            sys.exit("sorting's GNN is trained by examples/sorting.py: run it with --save DIR, then pass "
                     "--sorting-spectrum DIR here")
        tasks.remove("sorting")
    if args.data and len(tasks) != 1:
        sys.exit(f"--data holds one task's trajectories; name that task alone with --tasks (got {tasks})")
    return [task_config(t, args.quick, transitions=args.transitions, schedule=int_list(args.schedule),
                        hidden=int_list(args.hidden), horizon=args.horizon, epochs=args.epochs,
                        epochs_per_round=args.epochs_per_round, epochs_search=args.epochs_search,
                        seed=args.seed, workers=args.workers, data=args.data)
            for t in tasks]


def run_task(cfg, args) -> dict:
    """Every spectrum model's prediction errors for one task; writes its JSON and PNG."""
    scale = scale_of(args)
    suffix = suffix_of(scale)
    run = TaskRun(cfg, Path(args.work) / cfg.task / scale, force=args.force, progress=args.progress, tag=TAG)
    out = Path(args.results) / cfg.task
    res = ResultsFile(out / f"prediction{suffix}.json", {**cfg.to_dict(), "scale": scale}, force=args.force)
    res.set("scale", scale_note(scale))
    res.set("what", "open-loop prediction error on held-out test episodes: RMSE over state dimensions in % of "
                    "each dimension's training-data range; percentiles 25/50/75 over test windows per step")
    if not res.done("no_motion"):
        res.put("no_motion", run.no_motion())
    spec = None
    for i, budget in enumerate([None] + list(cfg.schedule)):
        name = "full" if budget is None else f"relu{budget}"
        if res.done(name):
            continue
        spec = spec or run.spectrum()
        model = spec.models[i]
        entry = {"budget": spec.budgets[i], "relu_count": spec.relu_counts[i],
                 "val_rollout_loss": spec.val_errors[i], **run.prediction(model)}
        res.put(name, entry)
        say(TAG, f"{cfg.task} {name}: {entry['relu_count']} ReLUs, median error step 1 {entry['one_step_pct']:.2f}%"
                 f", step {cfg.horizon} {entry['horizon_step_pct']:.2f}% of range")
    if run.seconds:
        res.set("seconds", {**res.data.get("seconds", {}), **run.seconds})
    plot(res.data, cfg.task, out / f"prediction{suffix}.png")
    return res.data


def run_sorting(args) -> dict:
    """Per-step prediction errors of every model of a saved GNN spectrum (sorting task)."""
    import numpy as np

    from nn2mip.data import make_windows
    from nn2mip.envs.collect import collect
    from nn2mip.evaluation import PredictionErrors, dataset_ranges, rollout_windows
    from nn2mip.sparsify import Spectrum
    from nn2mip.train import summarize_errors

    scale = scale_of(args)
    horizon = args.horizon or (10 if args.quick else 20)
    n_colors, n_per = (int(v) for v in args.sorting_objects.split(","))
    spec = Spectrum.load(args.sorting_spectrum)
    out = Path(args.results) / "sorting"
    settings = {"scale": scale, "spectrum": str(args.sorting_spectrum), "horizon": horizon,
                "n_colors": n_colors, "n_per_color": n_per, "test_episodes": 100 if args.quick else 500,
                "seed": args.seed, "spectrum_meta": spec.meta}
    res = ResultsFile(out / f"prediction{suffix_of(scale)}.json", settings, force=args.force)
    res.set("scale", scale_note(scale) + "; the GNN's sizes are those of the sorting.py run that saved the spectrum")
    res.set("what", "open-loop position error of every object (RMSE over the 2N coordinates, % of the "
                    "coordinates' data range) on fresh test episodes; percentiles 25/50/75 over windows per step")
    test = collect("sorting", transitions=settings["test_episodes"] * horizon, episode_length=horizon,
                   seed=args.seed + 100_003, progress=False, n_colors=n_colors, n_per_color=n_per)
    rng = np.full(test.obs_dim, float(np.max(dataset_ranges(test))))  # one scale for all coordinates
    obs, act = make_windows(test, spec.models[0].history + horizon)
    truth = obs[:, spec.models[0].history:].astype(np.float64)
    if not res.done("no_motion"):
        still = np.repeat(obs[:, spec.models[0].history - 1:spec.models[0].history], horizon, axis=1)
        res.put("no_motion", summarize_errors(PredictionErrors(np.abs(still - truth), rng)))
    for i, (m, b, n) in enumerate(zip(spec.models, spec.budgets, spec.relu_counts)):
        name = "full" if i == 0 else f"relu{b}"
        if res.done(name):
            continue
        errs = PredictionErrors(np.abs(rollout_windows(m, obs, act).astype(np.float64) - truth), rng)
        res.put(name, {"budget": b, "relu_count": n, "val_rollout_loss": spec.val_errors[i],
                       **summarize_errors(errs)})
    plot(res.data, "sorting", out / f"prediction{suffix_of(scale)}.png")
    return res.data


def plot(data: dict, task: str, path) -> None:
    """Median error vs step with a 25-75th percentile band per model (paper Fig. 4a)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    cases = data["cases"]
    names = [n for n in cases if n != "no_motion"]
    colors = plt.cm.viridis(np.linspace(0, 0.9, max(len(names), 1)))
    for n, col in zip(names, colors):
        p = cases[n]["percentiles_pct"]
        steps = np.arange(1, len(p["50"]) + 1)
        label = (f"full model, {cases[n]['relu_count']} ReLUs" if n == "full"
                 else f"budget {cases[n]['budget']}: {cases[n]['relu_count']} ReLUs")
        ax.plot(steps, p["50"], color=col, label=label)
        ax.fill_between(steps, p["25"], p["75"], color=col, alpha=0.2, linewidth=0)
    if "no_motion" in cases:
        p = cases["no_motion"]["percentiles_pct"]
        ax.plot(np.arange(1, len(p["50"]) + 1), p["50"], "k--", lw=1, label="no motion")
    ax.set_xlabel("prediction step")
    ax.set_ylabel("RMSE, % of data range")
    ax.set_title(f"{task}: long-horizon prediction error ({data['settings']['scale']})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)  # the machine is shared; the models are small
    done = [(cfg.task, run_task(cfg, args)) for cfg in configs(args)]
    if args.sorting_spectrum:
        done.append(("sorting", run_sorting(args)))
    for task, data in done:
        h = data["settings"]["horizon"]
        print(f"\n{task} ({data['settings']['scale']}): median prediction error, % of range")
        print(f"  {'model':<10} {'ReLUs':>6} {'step 1':>8} {'step ' + str(h):>8}")
        for n, e in data["cases"].items():
            print(f"  {n:<10} {e.get('relu_count', '-'):>6} {e['one_step_pct']:>8.2f} {e['horizon_step_pct']:>8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
