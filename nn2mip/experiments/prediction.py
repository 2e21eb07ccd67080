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
    python examples/prediction_accuracy.py --tasks push_t --spectrum runs/push_exp/spectrum \
        --data runs/push_exp/push_t.npz --name full        # an existing spectrum, no training

Outputs: ``results/prediction/<task>/prediction[_quick].json`` and ``.png``. Intermediate
stages (data, full model, spectrum) are cached under ``--work`` and reused on a rerun, as
are finished result cases; ``--force`` recomputes everything.

``--spectrum DIR --data FILE`` evaluates a spectrum that exists already (e.g. the one
``examples/push_experiment.py`` trained, its first model the full one) on fresh held-out
test episodes, with the data ranges of FILE (its training data); nothing is trained.
``--name NAME`` writes ``results/prediction/<task>_NAME/prediction.json`` and ``.png``.

Sorting: ``examples/sorting.py --save DIR`` trains and sparsifies the GNN; pass that DIR as
``--sorting-spectrum DIR`` to add its per-step errors (per-object position error in % of
the workspace's data range, on fresh 2-object test episodes) to
``results/prediction/sorting/``; ``--sorting-n 2,3,4,6,8`` evaluates it with each of these
numbers of objects (one panel each).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import torch

from nn2mip.experiments.common import (
    ExperimentError,
    ResultsFile,
    add_run_arguments,
    int_list,
    say,
)
from nn2mip.experiments.prediction_plot import plot
from nn2mip.experiments.tasks import (
    TaskRun,
    add_chain_arguments,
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
    add_chain_arguments(p)
    p.add_argument("--epochs-per-round", type=int, help="epochs per sparsification round (paper 400/500; quick 4)")
    p.add_argument("--spectrum", metavar="DIR",
                   help="an existing spectrum (first model the full one) to evaluate instead of training one; "
                        "needs --data, its training data; one task only")
    p.add_argument("--name", help="results go to <results>/<task>_NAME/prediction.json (default: <task>/)")
    p.add_argument("--sorting-spectrum", metavar="DIR",
                   help="a GNN spectrum from examples/sorting.py --save DIR: add sorting's prediction errors")
    p.add_argument("--sorting-objects", default="2,1",
                   help="test episodes' colours,objects-per-colour for --sorting-spectrum (default 2,1)")
    p.add_argument("--sorting-n", help="numbers of objects of the sorting test episodes, e.g. 2,3,4,6,8 "
                                       "(replaces --sorting-objects; one panel each)")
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
    if args.spectrum:
        if len(tasks) != 1:
            sys.exit(f"--spectrum is one task's models; name that task alone with --tasks (got {tasks})")
        return [spectrum_config(tasks[0], args)]
    return [task_config(t, args.quick, transitions=args.transitions, schedule=int_list(args.schedule),
                        hidden=int_list(args.hidden), horizon=args.horizon, epochs=args.epochs,
                        epochs_per_round=args.epochs_per_round, epochs_search=args.epochs_search,
                        seed=args.seed, workers=args.workers, data=args.data)
            for t in tasks]


# ---------------------------------------------------------------------------------- an existing spectrum
def spectrum_config(task: str, args):
    """The :class:`~nn2mip.experiments.TaskConfig` of an existing spectrum (``--spectrum DIR``).

    Sizes come from the spectrum itself -- its full model's widths and history, its budgets,
    its sparsifier's epochs per round, loss weights, learning rate and batch size (the index's
    ``meta``; the training rollout length from ``meta["config"]``, as examples/push_experiment.py
    stores it) -- so that L1 pruning (examples/pruning_ablation.py) fine-tunes exactly as our
    sparsifier did. The test episodes' count and horizon are this run's (500 x 20 steps; quick 200 x 10).
    """
    from nn2mip.data import load_dataset
    from nn2mip.sparsify import Spectrum

    if not args.data:
        sys.exit("--spectrum needs --data FILE: the spectrum's training data (its ranges scale the errors, its "
                 "episodes give the train/validation windows)")
    for opt in ("transitions", "hidden", "schedule", "epochs", "epochs_search"):
        if getattr(args, opt, None) is not None:
            sys.exit(f"--{opt.replace('_', '-')} does not apply with --spectrum: the spectrum fixes its sizes")
    spec = Spectrum.load(args.spectrum)
    meta = spec.meta
    full = spec.models[0]
    if spec.relu_counts[0] != sum(full.hidden):
        raise ExperimentError(f"{args.spectrum}: its first model has {spec.relu_counts[0]} ReLUs of "
                              f"{sum(full.hidden)} units; --spectrum needs the full all-ReLU model first (as "
                              "nn2mip.sparsify.sparsify and examples/push_experiment.py save it)")
    ds = load_dataset(args.data)
    data_task = ds.meta.get("task")
    if data_task not in (None, task):
        sys.exit(f"--data {args.data} holds {data_task} trajectories, not {task}'s; pass {data_task}'s spectrum "
                 f"with --tasks {data_task}")
    base = task_config(task, args.quick, horizon=args.horizon, seed=args.seed, workers=args.workers)
    rollout = meta.get("config", {}).get("rollout", meta.get("rollout", base.rollout))
    over = {"transitions": int(ds.actions.shape[0] * ds.actions.shape[1]), "hidden": tuple(full.hidden),
            "history": int(full.history), "schedule": tuple(spec.budgets[1:]), "rollout": int(rollout),
            "epochs": int(meta.get("epochs_initial", 0)), "data": str(args.data)}
    for key in ("epochs_search", "epochs_per_round", "lam_relu", "lam_id", "lam_reg", "lr", "batch_size"):
        if meta.get(key) is not None:
            over[key] = type(getattr(base, key))(meta[key])
    if args.epochs_per_round is not None:
        over["epochs_per_round"] = args.epochs_per_round
    return type(base)(**{**base.to_dict(), **over})


class SpectrumRun(TaskRun):
    """A :class:`~nn2mip.experiments.TaskRun` on a spectrum that exists already (``--spectrum``).

    Its first model is the full model, nothing is trained; the data file, the held-out test
    episodes and (examples/pruning_ablation.py) L1 pruning of the full model are cached as in
    TaskRun, the model stages keyed also by a hash of the spectrum's index, so pruning a
    different spectrum never picks up this one's L1 models.
    """

    def __init__(self, *args, spectrum_dir, **kw):
        # not a @dataclass itself: this script is also imported without a sys.modules entry (tests)
        self.spectrum_dir = Path(spectrum_dir)
        super().__init__(*args, **kw)

    def __post_init__(self):
        super().__post_init__()
        index = self.spectrum_dir / "spectrum.json"
        if not index.exists():
            raise ExperimentError(f"{self.spectrum_dir} holds no spectrum (spectrum.json is missing); pass the "
                                  "directory Spectrum.save or examples/push_experiment.py wrote")
        self.digest = hashlib.sha1(index.read_bytes()).hexdigest()[:10]

    def path(self, stage: str, ext: str = "", extra: dict | None = None) -> Path:
        if stage in ("full", "spectrum", "pruned"):  # these depend on the given spectrum, not on training
            extra = {**(extra or {}), "spectrum_index": self.digest}
        return super().path(stage, ext, extra)

    def spectrum(self):
        from nn2mip.sparsify import Spectrum

        if self._spectrum is None:
            self._spectrum = Spectrum.load(self.spectrum_dir)
            self._spectrum.meta["cache"] = f"{self.spectrum_dir}@{self.digest}"
        return self._spectrum

    def full(self):
        return self.spectrum().models[0]


def make_run(cfg, args, tag: str) -> TaskRun:
    """The task's cached chain: trained here (TaskRun) or on ``--spectrum`` (SpectrumRun)."""
    root = Path(args.work) / cfg.task / run_scale(args)
    if args.spectrum:
        return SpectrumRun(cfg, root, force=args.force, progress=args.progress, tag=tag, spectrum_dir=args.spectrum)
    return TaskRun(cfg, root, force=args.force, progress=args.progress, tag=tag)


def run_scale(args) -> str:
    """``spectrum`` with ``--spectrum`` (its own sizes), else quick/full/custom (``scale_of``)."""
    return "spectrum" if getattr(args, "spectrum", None) else scale_of(args)


def machine_note() -> dict:
    """The shared machine's load beside the results (the errors themselves do not depend on it)."""
    import os

    return {"cpus": os.cpu_count(), "load_average": list(os.getloadavg()),
            "note": "CPU only; 2 cores shared with other jobs"}


def note_of(scale: str) -> str:
    if scale == "spectrum":
        return ("spectrum: an existing spectrum and its training data (--spectrum, --data); sizes are those of "
                "the run that made it (see settings)")
    return scale_note(scale)


def run_task(cfg, args) -> dict:
    """Every spectrum model's prediction errors for one task; writes its JSON and PNG."""
    scale = run_scale(args)
    run = make_run(cfg, args, TAG)
    out = Path(args.results) / (f"{cfg.task}_{args.name}" if args.name else cfg.task)
    settings = {**cfg.to_dict(), "scale": scale}
    if args.spectrum:
        settings.update(spectrum=str(args.spectrum), spectrum_index_sha1=run.digest)
    res = ResultsFile(out / f"prediction{'' if args.name else suffix_of(scale)}.json", settings, force=args.force)
    res.set("scale", note_of(scale))
    res.set("what", "open-loop prediction error on held-out test episodes: RMSE over state dimensions in % of "
                    "each dimension's training-data range; percentiles 25/50/75 over test windows per step")
    res.set("machine_note", machine_note())
    res.set("test", {"episodes": cfg.test_episodes, "horizon": cfg.horizon, "seed": cfg.seed + 100_003,
                     "note": "fresh random-push episodes, never trained on"})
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
    plot(res.data, cfg.task, res.path.with_suffix(".png"))
    return res.data


def sorting_variations(args) -> list:
    """``[(colours, objects per colour)]`` of the sorting test episodes (``--sorting-n`` or ``--sorting-objects``)."""
    if args.sorting_n:
        from nn2mip.experiments.sorting.run import EVAL_SIZES

        bad = [n for n in int_list(args.sorting_n) if n not in EVAL_SIZES]
        if bad:
            sys.exit(f"--sorting-n: the sorting environment has no variation with {bad} objects; "
                     f"choose from {sorted(EVAL_SIZES)}")
        return [EVAL_SIZES[n] for n in int_list(args.sorting_n)]
    return [tuple(int(v) for v in args.sorting_objects.split(","))]


def run_sorting(args) -> dict:
    """Per-step prediction errors of every model of a saved GNN spectrum (sorting task).

    One set of cases per number of objects (``N4/full``, ``N4/relu8``, ... with ``--sorting-n``;
    ``full``, ``relu8``, ... for the single ``--sorting-objects`` variation).
    """
    import numpy as np

    from nn2mip.data import make_windows
    from nn2mip.envs.collect import collect
    from nn2mip.evaluation import PredictionErrors, dataset_ranges, rollout_windows
    from nn2mip.sparsify import Spectrum
    from nn2mip.train import summarize_errors

    scale = "quick" if args.quick else "spectrum"  # the GNN's sizes are the saved spectrum's
    horizon = args.horizon or (10 if args.quick else 20)
    variations = sorting_variations(args)
    spec = Spectrum.load(args.sorting_spectrum)
    out = Path(args.results) / (f"sorting_{args.name}" if args.name else "sorting")
    settings = {"scale": scale, "spectrum": str(args.sorting_spectrum), "horizon": horizon,
                "test_episodes": 100 if args.quick else 500, "seed": args.seed, "spectrum_meta": spec.meta}
    side = Path(str(args.sorting_spectrum).rstrip("/") + ".settings.json")  # SortingRun's stage settings
    if side.exists():
        import json

        settings["spectrum_settings"] = json.loads(side.read_text())
    if args.sorting_n:
        settings["objects"] = [c * k for c, k in variations]
    else:
        settings.update(n_colors=variations[0][0], n_per_color=variations[0][1])
    res = ResultsFile(out / f"prediction{'' if args.name else suffix_of(scale)}.json", settings, force=args.force)
    res.set("scale", note_of(scale) if args.quick else
            "spectrum: a saved GNN spectrum (--sorting-spectrum), its sizes those of the run that saved it "
            "(settings.spectrum_meta); trained on 2 objects, tested here on fresh episodes with each number of objects")
    res.set("what", "open-loop position error of every object (RMSE over the 2N coordinates, % of the "
                    "coordinates' data range in the test episodes) on fresh random-push test episodes; percentiles "
                    "25/50/75 over windows per step")
    res.set("machine_note", machine_note())
    h = spec.models[0].history
    for n_colors, n_per in variations:
        n_obj = n_colors * n_per
        group = f"N{n_obj}/" if args.sorting_n else ""
        names = [group + ("full" if i == 0 else f"relu{b}") for i, b in enumerate(spec.budgets)]
        if all(res.done(n) for n in [group + "no_motion", *names]):
            continue
        seed = args.seed + 100_003 + (n_obj if args.sorting_n else 0)
        say(TAG, f"sorting: {settings['test_episodes']} test episodes x {horizon} steps with {n_obj} objects ...")
        test = collect("sorting", transitions=settings["test_episodes"] * horizon, episode_length=horizon,
                       seed=seed, progress=False, n_colors=n_colors, n_per_color=n_per)
        rng = np.full(test.obs_dim, float(np.max(dataset_ranges(test))))  # one scale for all coordinates
        obs, act = make_windows(test, h + horizon)
        truth = obs[:, h:].astype(np.float64)
        if not res.done(group + "no_motion"):
            still = np.repeat(obs[:, h - 1:h], horizon, axis=1)
            res.put(group + "no_motion", {"objects": n_obj, **summarize_errors(PredictionErrors(np.abs(still - truth),
                                                                                                rng))})
        for i, (m, b, n) in enumerate(zip(spec.models, spec.budgets, spec.relu_counts)):
            if res.done(names[i]):
                continue
            errs = PredictionErrors(np.abs(rollout_windows(m, obs, act).astype(np.float64) - truth), rng)
            res.put(names[i], {"objects": n_obj, "budget": b, "relu_count": n, "val_rollout_loss": spec.val_errors[i],
                               **summarize_errors(errs)})
            e = res.get(names[i])
            say(TAG, f"sorting {names[i]}: {n} ReLUs, median error step 1 {e['one_step_pct']:.2f}%, "
                     f"step {horizon} {e['horizon_step_pct']:.2f}%")
    plot(res.data, "sorting", res.path.with_suffix(".png"))
    return res.data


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
