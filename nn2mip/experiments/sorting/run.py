"""The sorting task's cached chain: 2-object data -> GNN spectrum (ours, L1 pruning) -> errors.

Shared by ``examples/sorting_control.py`` (closed loop, prediction error vs ReLUs on 2-8
objects) and ``examples/pruning_ablation.py`` (the sorting rows of Appendix C). Each
stage is cached under ``root`` in a file named after a hash of exactly the settings it
depends on (as :class:`nn2mip.experiments.TaskRun` does for the MLP tasks), so a rerun
resumes and a run with other settings never picks up a stale stage.

* :meth:`SortingRun.data`: random pushes with 2 objects (``nn2mip.envs.collect``);
* :meth:`SortingRun.eval_data`: held-out episodes per number of objects;
* :meth:`SortingRun.full`: a gated :class:`~nn2mip.models.gnn.InteractionGNN` with every
  unit a ReLU, trained on one-step windows with resting far objects added
  (:class:`nn2mip.envs.sorting.FarObjectLoader`);
* :meth:`SortingRun.spectrum`: our sparsifier from the full model (``nn2mip.sparsify``);
* :meth:`SortingRun.pruned`: L1 channel pruning from the same full model at the same
  budgets and fine-tuning epochs (``nn2mip.sparsify.prune.prune_gnn_l1``);
* :func:`prediction_errors`: per-object position errors after 1 and ``horizon`` steps.
"""

from __future__ import annotations

import copy
import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

# (colours, objects per colour) -> N objects; the environment supports N in {2, 3, 4, 6, 8}
VARIATIONS = [(2, 1), (3, 1), (2, 2), (3, 2), (2, 3), (2, 4)]
EVAL_SIZES = {2: (2, 1), 3: (3, 1), 4: (2, 2), 6: (3, 2), 8: (2, 4)}  # N -> the env that has N objects


@dataclass
class SortingConfig:
    """Sizes and hyper-parameters of the sorting chain.

    The defaults fit 2 shared CPU cores in about half an hour (60k transitions, 30 epochs, 10
    per round); the paper's sizes are 150k transitions and 100 epochs per round. The loss
    weights and learning rate are the paper's (lambda_ReLU 3e-4, lambda_ID 3e-5, lambda_reg 1e-4,
    lr 1e-3), the width its 64 hidden units (512 ReLUs).
    """

    transitions: int = 60_000
    eval_episodes: int = 200
    horizon: int = 5
    width: int = 64  # hidden units per layer: edge (w, w, w) + pusher (w, w) + node (w, w, w) = 8 w ReLUs
    schedule: tuple = (64, 32, 16, 8)
    epochs: int = 30
    epochs_search: int = 10
    epochs_per_round: int = 10
    far_objects: int = 2
    lam_relu: float = 3e-4
    lam_id: float = 3e-5
    lam_reg: float = 1e-4
    lr: float = 1e-3
    batch_size: int = 256
    seed: int = 0
    workers: int = 1

    @classmethod
    def quick(cls, **over) -> "SortingConfig":
        base = dict(transitions=2_000, eval_episodes=30, width=16, schedule=(16, 8), epochs=4, epochs_search=2,
                    epochs_per_round=2)
        base.update({k: v for k, v in over.items() if v is not None})
        return cls(**base)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["schedule"] = list(self.schedule)
        return d


_DATA = ("transitions", "seed")
_FULL = _DATA + ("width", "epochs", "far_objects", "lr", "batch_size")
STAGE_KEYS = {"data": _DATA, "eval": ("eval_episodes", "horizon", "seed"), "full": _FULL,
              "spectrum": _FULL + ("schedule", "epochs_search", "epochs_per_round", "lam_relu", "lam_id", "lam_reg"),
              "pruned": _FULL + ("schedule", "epochs_per_round", "lam_reg")}


def _say(msg: str) -> None:
    print(f"[sorting] {msg}", flush=True)


def _write_json(path: Path, obj) -> None:
    from nn2mip.fileio import atomic_path, to_jsonable

    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(to_jsonable(obj), indent=1))


def prediction_errors(model, ds, horizon: int) -> dict:
    """Per-object position errors (workspace units) of ``model`` on dataset ``ds``.

    One-step mean and ``horizon``-step median/quartiles of the Euclidean distance between the
    predicted and the true object positions, over windows and objects, next to the
    no-motion baseline (``y_{t+k} = y_t``).
    """
    from nn2mip.data import make_windows

    h = model.history
    horizon = max(1, min(horizon, ds.obs.shape[1] - h))
    obs, act = make_windows(ds, h + horizon)
    obs_t, act_t = torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(act, dtype=torch.float32)
    was = model.training
    model.eval()
    with torch.no_grad():
        pred = model.float().rollout(obs_t[:, :h], act_t[:, :h - 1], act_t[:, h - 1:]).numpy()
    model.train(was)
    truth = obs[:, h:]
    n = obs.shape[-1] // 2

    def per_object(a, b):  # (W, steps, N)
        return np.linalg.norm((a - b).reshape(*a.shape[:2], n, 2), axis=-1)

    e = per_object(pred, truth)
    still = per_object(np.repeat(obs[:, h - 1:h], horizon, axis=1), truth)
    return {"n_objects": n, "windows": int(obs.shape[0]), "horizon": horizon,
            "step1_mean": float(e[:, 0].mean()), "step1_median": float(np.median(e[:, 0])),
            "stepH_mean": float(e[:, -1].mean()),
            "stepH_median": float(np.median(e[:, -1])), "stepH_p25": float(np.percentile(e[:, -1], 25)),
            "stepH_p75": float(np.percentile(e[:, -1], 75)),
            "no_motion_step1_mean": float(still[:, 0].mean()), "no_motion_stepH_mean": float(still[:, -1].mean()),
            "no_motion_stepH_median": float(np.median(still[:, -1]))}


@dataclass
class SortingRun:
    """The cached stages of the sorting chain under ``root`` (see the module docstring)."""

    config: SortingConfig
    root: Path
    force: bool = False
    progress: bool = True
    seconds: dict = field(default_factory=dict)

    def __post_init__(self):
        self.root = Path(self.root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._cache: dict = {}

    def path(self, stage: str, ext: str = "") -> Path:
        """``root/<stage>-<hash of the settings the stage depends on><ext>`` (settings beside it)."""
        cfg = self.config.to_dict()
        sub = {k: cfg[k] for k in STAGE_KEYS[stage]}
        digest = hashlib.sha1(json.dumps(sub, sort_keys=True).encode()).hexdigest()[:10]
        side = self.root / f"{stage}-{digest}.settings.json"
        if not side.exists():
            _write_json(side, sub)
        return self.root / f"{stage}-{digest}{ext}"

    # ------------------------------------------------------------------ data
    def _collect(self, path: Path, n_colors: int, n_per_color: int, transitions: int, seed: int,
                 episode_length=None):
        from nn2mip.data import load_dataset, save_dataset
        from nn2mip.envs.collect import collect

        if path.exists() and not self.force:
            return load_dataset(path)
        _say(f"collecting {transitions} transitions with {n_colors * n_per_color} objects ...")
        t0 = time.perf_counter()
        ds = collect("sorting", transitions=transitions, seed=seed, workers=self.config.workers,
                     progress=self.progress, episode_length=episode_length, n_colors=n_colors,
                     n_per_color=n_per_color)
        save_dataset(path, ds.obs, ds.actions, ds.meta, force=True)
        self.seconds["collect"] = self.seconds.get("collect", 0.0) + time.perf_counter() - t0
        return ds

    def data(self):
        """Training data: random pushes with 2 objects (one colour each)."""
        if "data" not in self._cache:
            c = self.config
            self._cache["data"] = self._collect(self.path("data", ".npz"), 2, 1, c.transitions, c.seed)
        return self._cache["data"]

    def eval_data(self, n_objects: int):
        """Held-out episodes (``horizon`` steps each, their own seed) with ``n_objects`` objects."""
        key = f"eval{n_objects}"
        if key not in self._cache:
            c = self.config
            nc, npc = EVAL_SIZES[int(n_objects)]
            path = self.path("eval", f"_N{n_objects}.npz")
            self._cache[key] = self._collect(path, nc, npc, c.eval_episodes * c.horizon, c.seed + 100_003 + n_objects,
                                             episode_length=c.horizon)
        return self._cache[key]

    def loaders(self):
        """Train (with far objects added) and validation loaders of one-step windows."""
        from nn2mip.envs.sorting import FarObjectLoader
        from nn2mip.train import WindowLoader

        if "loaders" not in self._cache:
            c = self.config
            train_ds, val_ds = self.data().split(0.1, seed=c.seed)
            train = WindowLoader(train_ds, 1, 1, c.batch_size, shuffle=True, seed=c.seed)
            val = WindowLoader(val_ds, 1, 1, 4096, shuffle=False)
            if c.far_objects:
                kw = self.data().meta["env_kwargs"]
                train = FarObjectLoader(train, c.far_objects, c.seed, float(kw["workspace"]),
                                        float(kw["object_radius"]), float(kw["pusher_radius"]))
            self._cache["loaders"] = (train, val)
        return self._cache["loaders"]

    def meta_of(self, model) -> dict:
        """Checkpoint metadata: the data's position range (per axis) and the training facts."""
        ds = self.data()
        pts = ds.obs.reshape(-1, 2)
        return {"task": "sorting", "trained_on_objects": 2, "history": int(model.history), "action_dim": 4,
                "position_min": pts.min(0).tolist(), "position_max": pts.max(0).tolist(),
                "workspace": float(ds.meta.get("workspace", 500.0)), "config": self.config.to_dict()}

    # ------------------------------------------------------------------ models
    def _new_model(self):
        from nn2mip.models.gnn import InteractionGNN

        w = self.config.width
        m = InteractionGNN(gated=True, edge_hidden=(w, w, w), pusher_hidden=(w, w), node_hidden=(w, w, w),
                           effect_dim=w)
        obs = self.data().obs.astype(np.float64)
        m.fit_normalization(obs[:, :-1].reshape(-1, obs.shape[-1]), obs[:, 1:].reshape(-1, obs.shape[-1]))
        return m

    def full(self):
        """The full model: gated units all fixed to ReLU, trained ``epochs`` epochs (``full.pt``)."""
        from nn2mip.checkpoint import load_model, save_checkpoint
        from nn2mip.ir import RELU
        from nn2mip.models.gnn import rollout_loss
        from nn2mip.sparsify.training import evaluate, fit

        if "full" not in self._cache:
            c = self.config
            path = self.path("full", ".pt")
            if path.exists() and not self.force:
                model, _ = load_model(path)
            else:
                torch.manual_seed(c.seed)
                model = self._new_model()
                for g in model.gates():
                    g.fix(slice(None), RELU)
                train, val = self.loaders()
                _say(f"training the full GNN ({model.relu_count()} ReLUs) for {c.epochs} epochs ...")
                t0 = time.perf_counter()
                fit(model, train, c.epochs, lr=c.lr, loss_fn=rollout_loss, batch_size=c.batch_size,
                    generator=torch.Generator().manual_seed(c.seed))
                err = evaluate(model, val, rollout_loss)
                save_checkpoint(path, model.eval(), {**self.meta_of(model), "val_error": err}, force=True)
                self.seconds["train"] = time.perf_counter() - t0
                _say(f"full model: val loss {err:.4g} ({self.seconds['train']:.0f} s)")
            self._cache["full"] = model.eval()
        return self._cache["full"]

    def spectrum(self):
        """Our sparsifier's spectrum from the full model (``spectrum-*/``)."""
        from nn2mip.models.gnn import rollout_loss
        from nn2mip.sparsify import Spectrum, sparsify

        if "spectrum" not in self._cache:
            c = self.config
            d = self.path("spectrum")
            if (d / "spectrum.json").exists() and not self.force:
                spec = Spectrum.load(d)
            else:
                train, val = self.loaders()
                net = copy.deepcopy(self.full()).train()
                _say(f"sparsifying to {list(c.schedule)} ReLUs ({c.epochs_search} search + {c.epochs_per_round} "
                     "epochs per round) ...")
                t0 = time.perf_counter()
                spec = sparsify(net, train, val, schedule=list(c.schedule), pretrained=True, epochs_initial=0,
                                epochs_search=c.epochs_search, epochs_per_round=c.epochs_per_round,
                                lam_relu=c.lam_relu, lam_id=c.lam_id, lam_reg=c.lam_reg, lr=c.lr,
                                loss_fn=rollout_loss, batch_size=c.batch_size, seed=c.seed, progress=self.progress)
                spec.save(d, force=True, meta_fn=self.meta_of)
                self.seconds["sparsify"] = time.perf_counter() - t0
            spec.meta["cache"] = d.name
            self._cache["spectrum"] = spec
        return self._cache["spectrum"]

    def pruned(self):
        """L1 channel pruning of the full model at the same budgets and epochs per round (``pruned-*/``)."""
        from nn2mip.models.gnn import rollout_loss
        from nn2mip.sparsify import Spectrum
        from nn2mip.sparsify.prune import prune_gnn_l1

        if "pruned" not in self._cache:
            c = self.config
            d = self.path("pruned")
            if (d / "spectrum.json").exists() and not self.force:
                spec = Spectrum.load(d)
            else:
                train, val = self.loaders()
                _say(f"L1 channel pruning to {list(c.schedule)} ReLUs ({c.epochs_per_round} epochs per round) ...")
                t0 = time.perf_counter()
                spec = prune_gnn_l1(self.full(), train, val, list(c.schedule), epochs_per_round=c.epochs_per_round,
                                    lr=c.lr, lam_reg=c.lam_reg, loss_fn=rollout_loss, batch_size=c.batch_size,
                                    seed=c.seed, progress=self.progress)
                spec.save(d, force=True, meta_fn=self.meta_of)
                self.seconds["prune"] = time.perf_counter() - t0
            spec.meta["cache"] = d.name
            self._cache["pruned"] = spec
        return self._cache["pruned"]

    # ------------------------------------------------------------------ evaluation
    def errors(self, model, sizes=(2, 3, 4, 6, 8)) -> dict:
        """:func:`prediction_errors` of ``model`` per number of objects ``{N: {...}}``."""
        return {int(n): prediction_errors(model, self.eval_data(n), self.config.horizon) for n in sizes}
