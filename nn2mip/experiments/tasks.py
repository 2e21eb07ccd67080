"""The cached collect -> train -> sparsify -> prune chain of one task at one scale (paper Fig. 4a,
Appendix C).

:class:`TaskRun` collects the data, trains the full ReLU model, sparsifies it to a schedule
(our Gumbel-softmax sparsifier) and L1-prunes it at the same ReLU budgets
(:func:`nn2mip.experiments.pruning.prune_l1_dynamics`). Each finished stage is a file under
the run directory (``data.npz``, ``test.npz``, ``full.pt``, ``spectrum/``, ``pruned/``) and
is loaded instead of recomputed when the script is run again.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from nn2mip.experiments.common import jsonable, say, write_json
from nn2mip.experiments.pruning import gated_copy, prune_l1_dynamics


@dataclass
class TaskConfig:
    """Sizes and hyper-parameters of one task's collect -> train -> sparsify chain."""

    task: str
    transitions: int
    test_episodes: int
    horizon: int
    hidden: tuple
    schedule: tuple
    epochs: int
    epochs_search: int
    epochs_per_round: int
    lam_relu: float
    lam_id: float
    lam_reg: float
    lr: float
    rollout: int = 3
    history: int = 1
    batch_size: int = 256
    seed: int = 0
    workers: int = 1
    data: str | None = None  # a dataset file to use instead of collecting

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"], d["schedule"] = list(self.hidden), list(self.schedule)
        return d


# The paper's loss weights (docs/design.md section 6); rope follows its own.
PAPER_WEIGHTS = {"push_t": dict(lam_relu=2e-3, lam_id=1e-4, lam_reg=3e-4, lr=5e-4),
                 "rope": dict(lam_relu=2e-3, lam_id=5e-5, lam_reg=1e-4, lr=5e-4)}


def task_config(task: str, quick: bool, **over) -> TaskConfig:
    """The quick (minutes on 2 CPU cores) or full (the paper's sizes) settings of ``task``."""
    w = dict(PAPER_WEIGHTS.get(task, PAPER_WEIGHTS["push_t"]))
    if quick:
        # lr 1e-3: the few quick epochs must move the weights and gates far enough
        base = dict(transitions=10_000, test_episodes=200, horizon=10, hidden=(128, 128), schedule=(36, 24, 18, 15),
                    epochs=40, epochs_search=10, epochs_per_round=10, **dict(w, lr=1e-3))
    else:
        full_sizes = {"push_t": 50_000, "rope": 60_000}
        base = dict(transitions=full_sizes.get(task, 50_000), test_episodes=500, horizon=20, hidden=(256, 256, 256),
                    schedule=(36, 24, 18, 15), epochs=200, epochs_search=100,
                    epochs_per_round=400 if task == "push_t" else 500, **w)
    base.update({k: v for k, v in over.items() if v is not None})
    return TaskConfig(task=task, **base)


def add_chain_arguments(p) -> None:
    """The sizes of a task's chain on the command line (data, schedule, widths, horizon, epochs;
    unset: :func:`task_config`'s defaults)."""
    p.add_argument("--transitions", type=int, help="training transitions (default: paper 50,000/60,000; quick 3,000)")
    p.add_argument("--schedule", help="ReLU budgets, comma separated (default 36,24,18,15)")
    p.add_argument("--hidden", help="hidden widths, comma separated (default 256,256,256; quick 64,64)")
    p.add_argument("--horizon", type=int, help="prediction steps (default 20; quick 10)")
    p.add_argument("--epochs", type=int, help="max epochs of the full model (default 200; quick 15)")
    p.add_argument("--epochs-search", type=int, help="gate-learning epochs before the rounds (default 100; quick 10)")


_DATA = ("task", "transitions", "seed", "data")
_FULL = _DATA + ("hidden", "history", "rollout", "epochs", "lr", "batch_size")
# the settings each cached stage depends on
STAGE_KEYS = {"data": _DATA, "test": ("task", "test_episodes", "horizon", "seed"), "full": _FULL,
              "spectrum": _FULL + ("schedule", "epochs_search", "epochs_per_round", "lam_relu", "lam_id", "lam_reg"),
              "pruned": _FULL + ("schedule", "epochs_per_round", "lam_reg")}


@dataclass
class TaskRun:
    """The cached stages of one task's chain under ``root`` (see the module docstring).

    Each stage's file name carries a hash of the settings it depends on (``STAGE_KEYS``), with
    those settings beside it in ``<stage>-<hash>.settings.json``; ``force`` recomputes every stage.
    """

    config: TaskConfig
    root: Path
    force: bool = False
    progress: bool = True
    tag: str = "experiment"
    seconds: dict = field(default_factory=dict)

    def __post_init__(self):
        self.root = Path(self.root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._data = self._test = self._full = self._spectrum = self._pruned = None
        self._split = None

    def path(self, stage: str, ext: str = "", extra: dict | None = None) -> Path:
        """Where ``stage`` is cached: its name plus a hash of exactly the settings it depends on
        (``STAGE_KEYS[stage]`` and ``extra``), so a run with other settings never picks up a stale
        stage, and one with the same reuses it."""
        cfg = self.config.to_dict()
        sub = {**{k: cfg[k] for k in STAGE_KEYS[stage]}, **(extra or {})}
        digest = hashlib.sha1(json.dumps(jsonable(sub), sort_keys=True).encode()).hexdigest()[:10]
        p = self.root / f"{stage}-{digest}{ext}"
        side = self.root / f"{stage}-{digest}.settings.json"
        if not side.exists():
            write_json(side, sub)
        return p

    # ------------------------------------------------------------------ data
    def data(self):
        """The training dataset (``--data``, the cached ``data.npz``, or collected now)."""
        from nn2mip.data import load_dataset, save_dataset
        from nn2mip.envs.collect import collect

        if self._data is None:
            c = self.config
            path = self.path("data", ".npz")
            if c.data:
                self._data = load_dataset(c.data)
            elif path.exists() and not self.force:
                self._data = load_dataset(path)
            else:
                say(self.tag, f"{c.task}: collecting {c.transitions} random transitions ...")
                t0 = time.perf_counter()
                self._data = collect(c.task, transitions=c.transitions, seed=c.seed, workers=c.workers,
                                     progress=self.progress)
                save_dataset(path, self._data.obs, self._data.actions, self._data.meta, force=True)
                self.seconds["collect"] = time.perf_counter() - t0
        return self._data

    def test(self):
        """Held-out test episodes of ``horizon`` steps (their own seed), for the long-horizon errors."""
        from nn2mip.data import load_dataset, save_dataset
        from nn2mip.envs.collect import collect

        if self._test is None:
            c = self.config
            path = self.path("test", ".npz")
            if path.exists() and not self.force:
                self._test = load_dataset(path)
            else:
                self._test = collect(c.task, transitions=c.test_episodes * c.horizon, episode_length=c.horizon,
                                     seed=c.seed + 100_003, workers=c.workers, progress=False)
                save_dataset(path, self._test.obs, self._test.actions, self._test.meta, force=True)
        return self._test

    def windows(self):
        """Train/validation rollout windows, split by episode as :func:`nn2mip.train.train_dynamics` does."""
        from nn2mip.train import split_windows

        if self._split is None:
            c = self.config
            self._split = split_windows(self.data(), c.history, c.rollout, seed=c.seed)
        return self._split

    def meta_of(self, model) -> dict:
        from nn2mip.train import checkpoint_meta

        return checkpoint_meta(model, self.data(), None)

    # ------------------------------------------------------------------ models
    def full(self):
        """The full ReLU model, trained on the rollout loss (cached as ``full.pt``)."""
        from nn2mip.checkpoint import load_model, save_checkpoint
        from nn2mip.train import checkpoint_meta, train_dynamics

        if self._full is None:
            c = self.config
            path = self.path("full", ".pt")
            if path.exists() and not self.force:
                self._full, _ = load_model(path)
            else:
                say(self.tag, f"{c.task}: training the full model {list(c.hidden)} for up to {c.epochs} epochs "
                              f"on the {c.rollout}-step rollout loss ...")
                t0 = time.perf_counter()
                model, report = train_dynamics(self.data(), hidden=c.hidden, history=c.history, rollout=c.rollout,
                                               epochs=c.epochs, lr=c.lr, batch_size=c.batch_size, seed=c.seed,
                                               progress=self.progress, patience=max(10, c.epochs // 5))
                save_checkpoint(path, model, checkpoint_meta(model, self.data(), report), force=True)
                self._full = model
                self.seconds["train"] = time.perf_counter() - t0
        return self._full

    def spectrum(self):
        """Our sparsifier's spectrum from the full model (cached in ``spectrum/``)."""
        from nn2mip.sparsify import Spectrum, sparsify
        from nn2mip.train import rollout_loss

        if self._spectrum is None:
            c = self.config
            d = self.path("spectrum")
            if (d / "spectrum.json").exists() and not self.force:
                self._spectrum = Spectrum.load(d)
            else:
                say(self.tag, f"{c.task}: sparsifying to {list(c.schedule)} ReLUs ({c.epochs_search} search + "
                              f"{c.epochs_per_round} epochs per round) ...")
                t0 = time.perf_counter()
                train, val = self.windows()
                net = gated_copy(self.full())
                spec = sparsify(net, train, val, schedule=list(c.schedule), pretrained=True, epochs_initial=0,
                                epochs_search=c.epochs_search, epochs_per_round=c.epochs_per_round,
                                lam_relu=c.lam_relu, lam_id=c.lam_id, lam_reg=c.lam_reg, lr=c.lr,
                                loss_fn=rollout_loss, batch_size=c.batch_size, seed=c.seed, progress=self.progress)
                spec.save(d, force=True, meta_fn=self.meta_of)
                self._spectrum = spec
                self.seconds["sparsify"] = time.perf_counter() - t0
            self._spectrum.meta["cache"] = d.name  # which cached spectrum a result came from
        return self._spectrum

    def pruning_schedule(self) -> list[int]:
        """L1 pruning's budgets: the schedule's, plus every ReLU count our sparsifier's models ended
        with (it may end below a budget, its spare units becoming identities), so the two are
        compared at the same budgets *and* at the same ReLU counts."""
        spec = self.spectrum()
        total = spec.relu_counts[0]
        counts = set(self.config.schedule) | {n for n in spec.relu_counts[1:] if 0 < n < total}
        return sorted(counts, reverse=True)

    def pruned(self):
        """The L1-pruning spectrum at :meth:`pruning_schedule`, same data and epochs per round (``pruned/``)."""
        from nn2mip.sparsify import Spectrum

        if self._pruned is None:
            c = self.config
            sched = self.pruning_schedule()
            d = self.path("pruned", extra={"l1_schedule": sched})
            if (d / "spectrum.json").exists() and not self.force:
                self._pruned = Spectrum.load(d)
            else:
                say(self.tag, f"{c.task}: L1 channel pruning to {sched} ReLUs "
                              f"({c.epochs_per_round} epochs per round) ...")
                t0 = time.perf_counter()
                train, val = self.windows()
                spec = prune_l1_dynamics(self.full(), train, val, sched,
                                         epochs_per_round=c.epochs_per_round, lr=c.lr, lam_reg=c.lam_reg,
                                         batch_size=c.batch_size, seed=c.seed, progress=self.progress)
                spec.save(d, force=True, meta_fn=self.meta_of)
                self._pruned = spec
                self.seconds["prune"] = time.perf_counter() - t0
            self._pruned.meta["cache"] = d.name
        return self._pruned

    # ------------------------------------------------------------------ evaluation
    def prediction(self, model) -> dict:
        """Open-loop prediction errors of ``model`` on the test episodes, ranges from the training data."""
        from nn2mip.evaluation import dataset_ranges, prediction_error
        from nn2mip.train import summarize_errors

        errs = prediction_error(model, self.test(), horizon=self.config.horizon, ranges=dataset_ranges(self.data()))
        return summarize_errors(errs)

    def no_motion(self) -> dict:
        """The no-motion baseline ``y_{t+k} = y_t`` on the same test windows."""
        from nn2mip.evaluation import dataset_ranges, persistence_error
        from nn2mip.train import summarize_errors

        return summarize_errors(persistence_error(self.test(), horizon=self.config.horizon,
                                                  history=self.config.history, ranges=dataset_ranges(self.data())))


SIZE_OPTIONS = ("transitions", "schedule", "hidden", "horizon", "epochs", "epochs_search", "epochs_per_round", "data")


def scale_of(args) -> str:
    """``quick`` (``--quick``), ``full`` (the paper's sizes) or ``custom`` (sizes given on the command line)."""
    if args.quick:
        return "quick"
    return "custom" if any(getattr(args, k, None) is not None for k in SIZE_OPTIONS) else "full"


def suffix_of(scale: str) -> str:
    """The results file suffix of a scale: ``prediction_quick.json``, ``prediction.json``, ..."""
    return "" if scale == "full" else f"_{scale}"


def scale_note(scale: str) -> str:
    return {"quick": "quick: small data and few epochs, a smoke-scale run (NOT the paper's numbers)",
            "full": "full: the paper's data sizes and epochs",
            "custom": "custom: sizes set on the command line (see settings)"}[scale]
