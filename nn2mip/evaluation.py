"""Prediction-error metrics of dynamics models over trajectories (reference Fig. 4a).

:func:`prediction_error` rolls a model out open loop from every window of a dataset
(history taken from the data, then only the recorded actions) and measures, at each of
``horizon`` steps, the error against the recorded states: in raw units and as a percentage
of the per-dimension data range. The spread over windows is summarised by the 25th, 50th
and 75th percentiles, as in the paper's long-horizon prediction plots.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from nn2mip.data import Dataset, DatasetError, load_dataset, make_windows

METRICS = ("rmse", "mae")
PERCENTILES = (25, 50, 75)


@dataclass
class PredictionErrors:
    """Open-loop prediction errors of a model on a set of windows.

    Attributes:
        abs_errors: (N, horizon, obs_dim) absolute errors |ŷ - y| in raw units.
        ranges: (obs_dim,) per-dimension data range (max - min) used for percentages.
        metric: ``"rmse"`` (root mean square over dimensions) or ``"mae"`` (mean absolute).
        errors: (N, horizon) the metric per window and step, raw units.
        errors_pct: (N, horizon) the metric on errors divided by the range, in percent.
        percentiles, percentiles_pct: ``{25: (horizon,), 50: ..., 75: ...}`` over windows.
    """

    abs_errors: np.ndarray
    ranges: np.ndarray
    metric: str = "rmse"
    errors: np.ndarray = field(init=False)
    errors_pct: np.ndarray = field(init=False)
    percentiles: dict = field(init=False)
    percentiles_pct: dict = field(init=False)

    def __post_init__(self):
        self.errors = _reduce(self.abs_errors, self.metric)
        self.errors_pct = _reduce(self.abs_errors / self.ranges * 100.0, self.metric)
        self.percentiles = {p: np.percentile(self.errors, p, axis=0) for p in PERCENTILES}
        self.percentiles_pct = {p: np.percentile(self.errors_pct, p, axis=0) for p in PERCENTILES}

    @property
    def horizon(self) -> int:
        return self.abs_errors.shape[1]

    @property
    def windows(self) -> int:
        return self.abs_errors.shape[0]

    def median(self, step: int, pct: bool = False) -> float:
        """Median error after ``step`` steps (1-based), raw or in % of the range."""
        if not 1 <= step <= self.horizon:
            raise ValueError(f"step must be in 1..{self.horizon}, got {step}")
        return float((self.percentiles_pct if pct else self.percentiles)[50][step - 1])

    def to_dict(self) -> dict:
        """A JSON-able summary: percentiles per step, raw and in percent."""
        return {"metric": self.metric, "horizon": self.horizon, "windows": self.windows,
                "ranges": self.ranges.tolist(),
                "percentiles": {str(p): v.tolist() for p, v in self.percentiles.items()},
                "percentiles_pct": {str(p): v.tolist() for p, v in self.percentiles_pct.items()}}

    def __str__(self) -> str:
        lines = [f"prediction error ({self.metric}, {self.windows} windows): step  p25  median  p75  (median % of range)"]
        for k in range(self.horizon):
            lines.append(f"  {k + 1:>3}  {self.percentiles[25][k]:.4g}  {self.percentiles[50][k]:.4g}  "
                         f"{self.percentiles[75][k]:.4g}  ({self.percentiles_pct[50][k]:.3g}%)")
        return "\n".join(lines)


def _reduce(abs_err: np.ndarray, metric: str) -> np.ndarray:
    if metric == "rmse":
        return np.sqrt(np.mean(abs_err ** 2, axis=-1))
    if metric == "mae":
        return np.mean(abs_err, axis=-1)
    raise ValueError(f"unknown metric {metric!r}; choose one of {METRICS}")


def dataset_ranges(dataset: Dataset, min_range: float = 1e-12) -> np.ndarray:
    """Per-dimension ``max - min`` of the observations; constant dimensions get range 1."""
    r = (dataset.obs.max(axis=(0, 1)) - dataset.obs.min(axis=(0, 1))).astype(np.float64)
    return np.where(r < min_range, 1.0, r)


@torch.no_grad()
def rollout_windows(model, obs: np.ndarray, actions: np.ndarray, batch_size: int = 4096) -> np.ndarray:
    """Open-loop predictions for windows ``obs`` (N, h+H, d), ``actions`` (N, h+H-1, a): (N, H, d)."""
    h = model.history
    param = next(iter(model.buffers()), None)
    dtype = param.dtype if param is not None else torch.float32
    device = param.device if param is not None else torch.device("cpu")
    was_training = model.training
    model.eval()
    try:
        out = []
        for s in range(0, obs.shape[0], batch_size):
            o = torch.as_tensor(obs[s:s + batch_size], dtype=dtype, device=device)
            a = torch.as_tensor(actions[s:s + batch_size], dtype=dtype, device=device)
            out.append(model.rollout(o[:, :h], a[:, :h - 1], a[:, h - 1:]).cpu().numpy())
    finally:
        model.train(was_training)
    return np.concatenate(out, axis=0) if out else np.zeros((0, obs.shape[1] - h, obs.shape[2]))


def prediction_error(model, dataset, horizon: int = 10, metric: str = "rmse", ranges=None,
                     max_windows: int | None = None, seed: int = 0, batch_size: int = 4096) -> PredictionErrors:
    """Open-loop ``horizon``-step prediction errors of ``model`` on the trajectories of ``dataset``.

    Args:
        model: a dynamics model with ``history`` and ``rollout(y_hist, u_hist, future_actions)``
            (:class:`nn2mip.models.mlp.DynamicsMLP`), evaluated in eval mode without gradients.
        dataset: a :class:`~nn2mip.data.Dataset` or a path to one.
        horizon: number of autoregressive steps.
        metric: ``"rmse"`` or ``"mae"`` over state dimensions.
        ranges: per-dimension ranges for the percentages (default: the dataset's own).
        max_windows: evaluate a seeded random subset of at most this many windows.
    """
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose one of {METRICS}")
    if horizon < 1:
        raise ValueError(f"horizon must be at least 1, got {horizon}")
    ds = dataset if isinstance(dataset, Dataset) else load_dataset(dataset)
    if ds.obs_dim != model.obs_dim or ds.action_dim != model.action_dim:
        raise DatasetError(f"the model predicts {model.obs_dim} states from {model.action_dim} actions, the "
                           f"dataset has {ds.obs_dim} and {ds.action_dim}")
    obs, actions = make_windows(ds, model.history + horizon)
    if max_windows is not None and obs.shape[0] > max_windows:
        idx = np.sort(np.random.default_rng(seed).choice(obs.shape[0], max_windows, replace=False))
        obs, actions = obs[idx], actions[idx]
    pred = rollout_windows(model, obs, actions, batch_size=batch_size)
    abs_err = np.abs(pred.astype(np.float64) - obs[:, model.history:].astype(np.float64))
    rng = dataset_ranges(ds) if ranges is None else np.broadcast_to(np.asarray(ranges, float), (ds.obs_dim,))
    return PredictionErrors(abs_err, np.asarray(rng, dtype=np.float64), metric)


def max_horizon(dataset: Dataset, history: int) -> int:
    """The longest open-loop horizon the dataset's episodes allow for a history-``history`` model."""
    return dataset.obs.shape[1] - history


def persistence_error(dataset, horizon: int = 10, history: int = 1, metric: str = "rmse", ranges=None
                      ) -> PredictionErrors:
    """Errors of the no-motion baseline ``y_{t+k} = y_t`` on the same windows as :func:`prediction_error`.

    A learned model should beat it by a wide margin; it puts a model's percentages in context
    (in pushing data most pushes move the object, so staying still is far from free).
    """
    ds = dataset if isinstance(dataset, Dataset) else load_dataset(dataset)
    obs, _ = make_windows(ds, history + horizon)
    last = obs[:, history - 1:history].astype(np.float64)
    abs_err = np.abs(obs[:, history:].astype(np.float64) - last)
    rng = dataset_ranges(ds) if ranges is None else np.broadcast_to(np.asarray(ranges, float), (ds.obs_dim,))
    return PredictionErrors(abs_err, np.asarray(rng, dtype=np.float64), metric)
