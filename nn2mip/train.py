"""Training dynamics models on the multi-step simulation error (reference §3.1).

The loss feeds the model's own predictions back for ``rollout`` steps, so the model is
trained on what planners use it for. The pieces are public so the sparsifier trains on
the same objective:

- :class:`WindowLoader` yields batches ``(obs, actions)`` of windows: ``obs`` is
  ``(B, history + rollout, obs_dim)`` and ``actions`` ``(B, history + rollout - 1, action_dim)``
  (see :func:`nn2mip.data.make_windows`).
- :func:`rollout_loss` ``(model, batch) -> scalar tensor`` is the ``loss_fn`` hook of
  ``nn2mip.sparsify.sparsify``; :func:`split_windows` gives the matching train/validation
  tensor tuples and :func:`fit_normalization` the normalisation of a fresh (gated) model.
- :func:`train_dynamics` fits the normalisation, trains with Adam and early stopping
  on the validation rollout loss, and returns the best model and a report.
"""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path

import numpy as np
import torch

from nn2mip.data import Dataset, DatasetError, data_ranges, load_dataset, make_windows, window_count
from nn2mip.errors import Nn2mipError


class TrainingArgumentError(Nn2mipError, ValueError):
    """A training budget or setting that cannot be used (zero epochs, a non-positive rate)."""


class TrainingError(Nn2mipError, FloatingPointError):
    """A training run that diverged (non-finite loss), with what to change."""


class WindowLoader:
    """Batches of trajectory windows as torch tensors, re-iterable once per epoch.

    Args:
        dataset: the trajectories.
        history, rollout: each window holds ``history + rollout`` states.
        batch_size: windows per batch (the last batch may be smaller).
        shuffle: reshuffle each epoch with a generator seeded by ``seed``.
        device, dtype: where the batches live.
    """

    def __init__(self, dataset: Dataset, history: int, rollout: int, batch_size: int = 256, shuffle: bool = True,
                 seed: int = 0, device="cpu", dtype=torch.float32):
        if rollout < 1:
            raise ValueError(f"rollout must be at least 1 step, got {rollout}")
        obs, actions = make_windows(dataset, history + rollout)
        self.history, self.rollout, self.batch_size, self.shuffle = history, rollout, int(batch_size), shuffle
        self.obs = torch.as_tensor(obs, dtype=dtype, device=device)
        self.actions = torch.as_tensor(actions, dtype=dtype, device=device)
        self._gen = torch.Generator().manual_seed(seed)

    def __len__(self) -> int:
        return math.ceil(self.obs.shape[0] / self.batch_size)

    @property
    def windows(self) -> int:
        return self.obs.shape[0]

    def __iter__(self):
        n = self.obs.shape[0]
        order = torch.randperm(n, generator=self._gen).to(self.obs.device) if self.shuffle else None
        for s in range(0, n, self.batch_size):
            if order is None:
                yield self.obs[s:s + self.batch_size], self.actions[s:s + self.batch_size]
            else:
                idx = order[s:s + self.batch_size]
                yield self.obs[idx], self.actions[idx]


def split_windows(dataset, history: int, rollout: int, val_fraction: float = 0.1, seed: int = 0, device="cpu",
                  dtype=torch.float32):
    """Train/validation windows as tensor tuples ``((obs, actions), (obs, actions))``, split by episode.

    The split is :meth:`Dataset.split` with the same ``seed`` as :func:`train_dynamics`, so a
    model trained there and fine-tuned on these tuples (e.g. by ``nn2mip.sparsify.sparsify(...,
    loss_fn=rollout_loss)``, which shuffles tuples of tensors into minibatches) never sees
    its validation episodes.
    """
    ds, _ = _as_dataset(dataset)
    train_ds, val_ds = ds.split(val_fraction, seed=seed)
    out = []
    for part in (train_ds, val_ds):
        loader = WindowLoader(part, history, rollout, shuffle=False, device=device, dtype=dtype)
        out.append((loader.obs, loader.actions))
    return out[0], out[1]


def rollout_loss(model, batch) -> torch.Tensor:
    """Multi-step simulation error of ``model`` on a batch of windows (a scalar tensor).

    ``batch = (obs, actions)`` with ``obs`` (B, h + r, obs_dim) and ``actions``
    (B, h + r - 1, action_dim), as :class:`WindowLoader` yields; ``h = model.history`` and
    ``r`` follows from the window length. The model sees the first ``h`` recorded states,
    then predicts ``r`` states autoregressively from its own predictions and the recorded
    actions. The loss is the mean over windows, steps and state dimensions of
    ``((ŷ - y) / model.out_std)²``: the squared error in the model's normalised output
    units (for a residual model, the per-dimension std of one-step changes), so the loss
    is scale-free and comparable across tasks.
    """
    obs, actions = batch
    h = model.history
    if obs.dim() != 3 or obs.shape[1] <= h:
        raise ValueError(f"a batch for a history-{h} model needs windows of more than {h} states, got obs "
                         f"{tuple(obs.shape)}")
    pred = model.rollout(obs[:, :h], actions[:, :h - 1], actions[:, h - 1:])
    return (((pred - obs[:, h:]) / model.out_std) ** 2).mean()


@torch.no_grad()
def evaluate_loss(model, loader, loss_fn=rollout_loss) -> float:
    """Mean ``loss_fn`` over a loader's windows, in eval mode without gradients."""
    was_training = model.training
    model.eval()
    total, count = 0.0, 0
    try:
        for batch in loader:
            n = batch[0].shape[0]
            total += float(loss_fn(model, batch)) * n
            count += n
    finally:
        model.train(was_training)
    return total / max(count, 1)


def fit_normalization(model, dataset: Dataset) -> None:
    """Set ``model``'s normalisation from the training trajectories.

    Inputs: per-dimension mean/std of states and of actions, repeated for each history
    slot. Outputs: mean/std of ``y_{t+1} - y_t`` for a residual model, of ``y_{t+1}`` otherwise.
    """
    obs = dataset.obs.reshape(-1, dataset.obs_dim).astype(np.float64)
    act = dataset.actions.reshape(-1, dataset.action_dim).astype(np.float64)
    h = model.history
    if getattr(model, "input_map", None) is not None:  # statistics of the features P x the network reads
        feats = _window_inputs(dataset, h) @ model.input_map.detach().cpu().double().numpy().T
        in_mean, in_std = feats.mean(0), feats.std(0)
    else:
        in_mean = np.concatenate([np.tile(obs.mean(0), h), np.tile(act.mean(0) if act.size else np.zeros(0), h)])
        in_std = np.concatenate([np.tile(obs.std(0), h), np.tile(act.std(0) if act.size else np.zeros(0), h)])
    nxt = dataset.obs[:, 1:].reshape(-1, dataset.obs_dim).astype(np.float64)
    target = nxt - dataset.obs[:, :-1].reshape(-1, dataset.obs_dim) if model.residual else nxt
    model.set_normalization(in_mean, in_std, target.mean(0), target.std(0))


def _window_inputs(dataset: Dataset, history: int) -> np.ndarray:
    """Every flat model input ``(y_{t-h+1..t}, u_{t-h+1..t})`` of the dataset, ``(N, h (S + A))`` float64."""
    obs, act = make_windows(dataset, history + 1)  # the next state is not an input
    n = obs.shape[0]
    return np.concatenate([obs[:, :history].reshape(n, -1), act.reshape(n, -1)], axis=1).astype(np.float64)


def _as_dataset(dataset):
    if isinstance(dataset, Dataset):
        return dataset, None
    return load_dataset(dataset), str(dataset)


def train_dynamics(dataset, model=None, hidden=(256, 256, 256), history: int = 1, rollout: int = 5,
                   epochs: int = 200, lr: float = 5e-4, batch_size: int = 256, val_fraction: float = 0.1,
                   patience: int = 20, residual: bool = True, seed: int = 0, progress: bool = True,
                   device="cpu", grad_clip: float | None = 10.0, fit_norm: bool | None = None,
                   eval_horizon: int = 10, loss_fn=rollout_loss, input_map=None):
    """Train a dynamics model on the ``rollout``-step simulation error; return ``(best model, report)``.

    Args:
        dataset: a :class:`~nn2mip.data.Dataset` or a path to one.
        model: a model to train (e.g. a gated :class:`~nn2mip.models.mlp.DynamicsMLP`); default
            a new ``DynamicsMLP(hidden, history, residual)``. A given model keeps its own
            history and residual.
        rollout: autoregressive steps in the loss (1 = one-step MSE).
        epochs, lr, batch_size: Adam training budget; stops early after ``patience`` epochs
            without a better validation loss and restores the best epoch's weights.
        val_fraction: fraction of *episodes* held out for validation.
        fit_norm: fit the normalisation on the training split (default: for a new model, or a
            given one whose normalisation was never fitted).
        eval_horizon: horizon of the validation prediction errors in the report.
        loss_fn: the training objective ``loss_fn(model, batch)`` (default :func:`rollout_loss`);
            early stopping always uses :func:`rollout_loss`.
        input_map: for a new model, its fixed linear input features (``DynamicsMLP``'s
            ``input_map``, e.g. ``env.object_frame_map(history)``).

    Returns:
        ``(model, report)``: the model (eval mode, on ``device``) with the best validation
        rollout loss, and a dict with the loss curves, best epoch, timings, window counts and
        validation prediction errors (``val_metrics``).
    """
    from tqdm.auto import tqdm

    from nn2mip.evaluation import max_horizon, persistence_error, prediction_error
    from nn2mip.models.mlp import DynamicsMLP

    for key, val in (("epochs", epochs), ("patience", patience), ("batch_size", batch_size), ("rollout", rollout),
                     ("history", history)):
        if int(val) < 1:  # zero epochs would return (and save) an untrained model
            raise TrainingArgumentError(f"{key} must be at least 1, got {val}")
    if not (np.isfinite(lr) and lr > 0):
        raise TrainingArgumentError(f"lr must be a positive number, got {lr}")
    ds, ds_path = _as_dataset(dataset)
    if ds.episodes < 2:
        raise DatasetError(f"training needs at least 2 episodes to hold some out for validation, the dataset has "
                           f"{ds.episodes}")
    torch.manual_seed(seed)
    if model is None:
        model = DynamicsMLP(ds.obs_dim, ds.action_dim, hidden=hidden, history=history, residual=residual,
                            input_map=input_map)
    elif input_map is not None:
        raise ValueError("input_map is for a new model; a given model keeps its own (DynamicsMLP(input_map=...))")
    elif (model.obs_dim, model.action_dim) != (ds.obs_dim, ds.action_dim):
        raise DatasetError(f"the model maps {model.obs_dim} states and {model.action_dim} actions, the dataset has "
                           f"{ds.obs_dim} and {ds.action_dim}")
    history = model.history
    train_ds, val_ds = ds.split(val_fraction, seed=seed)
    for part, name in ((train_ds, "training"), (val_ds, "validation")):
        if window_count(part, history + rollout) == 0:
            raise DatasetError(f"the {name} episodes ({part.obs.shape[1]} observations each) are shorter than "
                               f"history + rollout = {history + rollout} states: lower --rollout")
    if fit_norm or (fit_norm is None and not bool(model.normalization_fitted)):
        fit_normalization(model, train_ds)
    model.to(device)
    dtype = model.in_mean.dtype  # batches in the model's precision (float64 models in exactness checks)
    train_loader = WindowLoader(train_ds, history, rollout, batch_size, shuffle=True, seed=seed, device=device,
                                dtype=dtype)
    val_loader = WindowLoader(val_ds, history, rollout, max(batch_size, 4096), shuffle=False, device=device,
                              dtype=dtype)
    opt = torch.optim.Adam(model.parameters(), lr=lr)

    best_val, best_state, best_epoch, bad = math.inf, copy.deepcopy(model.state_dict()), 0, 0
    train_curve, val_curve = [], []
    start = time.perf_counter()
    bar = tqdm(range(1, epochs + 1), desc="train", unit="epoch", disable=not progress, leave=False)
    for epoch in bar:
        model.train()
        total, count = 0.0, 0
        for batch in train_loader:
            loss = loss_fn(model, batch)
            if not torch.isfinite(loss):
                raise TrainingError(f"training loss became {float(loss)} at epoch {epoch}: lower lr (now {lr}) "
                                         "or the rollout length")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
            opt.step()
            total += float(loss.detach()) * batch[0].shape[0]
            count += batch[0].shape[0]
        train_curve.append(total / count)
        val = evaluate_loss(model, val_loader)
        val_curve.append(val)
        if val < best_val:
            best_val, best_state, best_epoch, bad = val, copy.deepcopy(model.state_dict()), epoch, 0
        else:
            bad += 1
        bar.set_postfix(train=f"{train_curve[-1]:.4g}", val=f"{val:.4g}", best=best_epoch)
        if bad >= patience:
            break
    bar.close()
    model.load_state_dict(best_state)
    model.eval()
    seconds = time.perf_counter() - start

    horizon = max(1, min(eval_horizon, max_horizon(val_ds, history)))
    errs = prediction_error(model, val_ds, horizon=horizon, ranges=_range_of(ds))
    still = persistence_error(val_ds, horizon=horizon, history=history, ranges=_range_of(ds))
    report = {
        "epochs_run": len(train_curve), "best_epoch": best_epoch, "best_val_loss": best_val,
        "stopped_early": len(train_curve) < epochs, "seconds": seconds,
        "train_loss": train_curve, "val_loss": val_curve,
        "train_episodes": train_ds.episodes, "val_episodes": val_ds.episodes,
        "train_windows": train_loader.windows, "val_windows": val_loader.windows,
        "transitions": ds.transitions, "dataset": ds_path,
        "config": {"hidden": list(getattr(model, "hidden", hidden)), "history": history, "rollout": rollout,
                   "residual": bool(getattr(model, "residual", residual)), "epochs": epochs, "lr": lr,
                   "batch_size": batch_size, "val_fraction": val_fraction, "patience": patience, "seed": seed},
        "val_metrics": summarize_errors(errs),
        "val_metrics_no_motion": summarize_errors(still),  # baseline y_{t+k} = y_t, for context
    }
    return model, report


def _range_of(ds: Dataset) -> np.ndarray:
    from nn2mip.evaluation import dataset_ranges

    return dataset_ranges(ds)


def summarize_errors(errs) -> dict:
    """One-step and last-step medians (raw, % of range) plus the full percentiles of a PredictionErrors."""
    return {"metric": errs.metric, "horizon": errs.horizon, "windows": errs.windows,
            "one_step": errs.median(1), "one_step_pct": errs.median(1, pct=True),
            "horizon_step": errs.median(errs.horizon), "horizon_step_pct": errs.median(errs.horizon, pct=True),
            "percentiles": errs.to_dict()["percentiles"], "percentiles_pct": errs.to_dict()["percentiles_pct"]}


def checkpoint_meta(model, dataset: Dataset, report: dict | None = None, dataset_path=None) -> dict:
    """Checkpoint metadata for a trained dynamics model (what planners and the compiler read).

    Keys: ``task, obs_dim, action_dim, history, residual, hidden, normalization, data_ranges``
    (per-dimension ``obs_min/obs_max/action_min/action_max`` of the whole dataset),
    ``action_low/action_high`` (the action space, when the dataset records it),
    ``discrete_actions``, ``val_metrics``, ``train`` (config and curves summary), ``dataset``.
    """
    meta = dataset.meta
    report = report or {}
    return {
        "task": meta.get("task"), "obs_dim": model.obs_dim, "action_dim": model.action_dim,
        "history": model.history, "residual": model.residual, "hidden": list(model.hidden),
        "normalization": model.normalization(), "data_ranges": data_ranges(dataset),
        "action_low": meta.get("action_low"), "action_high": meta.get("action_high"),
        "discrete_actions": meta.get("discrete_actions"), "obs_names": meta.get("obs_names"),
        "val_metrics": report.get("val_metrics"),
        "train": {k: report[k] for k in ("config", "epochs_run", "best_epoch", "best_val_loss", "seconds",
                                         "train_windows", "val_windows", "transitions") if k in report},
        "dataset": str(Path(dataset_path).resolve()) if dataset_path else report.get("dataset"),
        "dataset_meta": {k: v for k, v in meta.items() if isinstance(v, (str, int, float, bool)) or v is None},
    }
