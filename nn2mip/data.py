"""Datasets of trajectories: ``.npz`` files that carry their metadata.

Schema (version 1)::

    obs      float32 (E, T+1, obs_dim)   observations y_0..y_T of E episodes
    actions  float32 (E, T, action_dim)  actions u_0..u_{T-1}  (discrete actions stored as their value)
    meta     JSON string: {"task", "obs_dim", "action_dim", "seed", "version", "nn2mip_version",
                           "action_low", "action_high", "discrete_actions" (list of values or null),
                           "obs_names" (optional), "n_objects" (optional), ...}

``transitions = E * T``. Loading checks the schema and explains a mismatch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nn2mip.errors import Nn2mipError
from nn2mip.fileio import atomic_path

SCHEMA_VERSION = 1


class DatasetError(Nn2mipError, ValueError):
    """A dataset file that is missing, malformed, or does not match what was asked for."""


@dataclass
class Dataset:
    obs: np.ndarray
    actions: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return self.obs.shape[0]

    @property
    def transitions(self) -> int:
        return self.actions.shape[0] * self.actions.shape[1]

    @property
    def obs_dim(self) -> int:
        return self.obs.shape[2]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple["Dataset", "Dataset"]:
        """Split by episode (never inside one) into train and validation sets."""
        rng = np.random.default_rng(seed)
        idx = rng.permutation(self.episodes)
        n_val = max(1, int(round(val_fraction * self.episodes))) if self.episodes > 1 else 0
        val, tr = idx[:n_val], idx[n_val:]
        return (Dataset(self.obs[tr], self.actions[tr], dict(self.meta)),
                Dataset(self.obs[val], self.actions[val], dict(self.meta)))


def _validate(obs, actions, meta, where: str):
    if obs.ndim != 3 or actions.ndim != 3:
        raise DatasetError(f"{where}: obs must be (episodes, T+1, obs_dim) and actions (episodes, T, action_dim); "
                           f"got {obs.shape} and {actions.shape}")
    if obs.shape[0] != actions.shape[0] or obs.shape[1] != actions.shape[1] + 1:
        raise DatasetError(f"{where}: obs {obs.shape} and actions {actions.shape} disagree: each episode needs "
                           "one more observation than actions")
    for key, val in (("obs_dim", obs.shape[2]), ("action_dim", actions.shape[2])):
        if key in meta and meta[key] != val:
            raise DatasetError(f"{where}: metadata says {key}={meta[key]} but the arrays have {val}")
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(actions))):
        raise DatasetError(f"{where}: contains NaN or infinite values")


def save_dataset(path, obs, actions, meta: dict, force: bool = False) -> Path:
    """Write a dataset atomically (refuses to overwrite without ``force``)."""
    from nn2mip import __version__

    obs = np.asarray(obs, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float32)
    meta = dict(meta)
    meta.setdefault("obs_dim", int(obs.shape[-1]))
    meta.setdefault("action_dim", int(actions.shape[-1]))
    meta["version"] = SCHEMA_VERSION
    meta["nn2mip_version"] = __version__
    _validate(obs, actions, meta, str(path))
    with atomic_path(path, force=force, suffix=".npz") as tmp:
        np.savez_compressed(tmp, obs=obs, actions=actions, meta=np.array(json.dumps(meta)))
    return Path(path)


def load_dataset(path, task: str | None = None) -> Dataset:
    """Load and check a dataset; with ``task``, refuse one collected for another task."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset; make one with `nn2mip collect TASK -o {path}`")
    try:
        with np.load(path, allow_pickle=False) as f:
            obs, actions, meta = f["obs"], f["actions"], json.loads(str(f["meta"]))
    except (KeyError, ValueError, OSError) as exc:
        raise DatasetError(f"{path} is not an nn2mip dataset (expected obs, actions and meta arrays): {exc}") from exc
    if meta.get("version", 0) > SCHEMA_VERSION:
        raise DatasetError(f"{path} has dataset version {meta.get('version')}; this nn2mip reads up to "
                           f"{SCHEMA_VERSION}: upgrade nn2mip")
    if task is not None and meta.get("task") != task:
        raise DatasetError(f"{path} holds data of task {meta.get('task')!r}, not {task!r}")
    _validate(obs, actions, meta, str(path))
    return Dataset(obs, actions, meta)


# --------------------------------------------------------------------------- windows
# Training and evaluation look at trajectories through fixed-length windows: a window of
# ``length`` states y_s..y_{s+length-1} with the ``length - 1`` actions u_s..u_{s+length-2}
# between them. A model with history h and a rollout of r steps uses windows of length
# h + r: the first h states (and h-1 actions) are its history, the remaining r states its
# targets, fed by the last r actions.


def window_count(dataset: Dataset, length: int) -> int:
    """Number of windows of ``length`` states in ``dataset`` (every start inside every episode)."""
    if length < 1:
        raise DatasetError(f"a window needs at least 1 state, got length={length}")
    per_episode = dataset.obs.shape[1] - length + 1
    return max(per_episode, 0) * dataset.episodes


def make_windows(dataset: Dataset, length: int) -> tuple[np.ndarray, np.ndarray]:
    """All windows of ``length`` consecutive states of every episode.

    Returns ``(obs, actions)`` of shapes ``(N, length, obs_dim)`` and
    ``(N, length - 1, action_dim)``, ordered episode by episode then by start time. Windows
    never cross an episode boundary. Raises :class:`DatasetError` when the episodes are
    shorter than ``length`` states.
    """
    steps = dataset.obs.shape[1]
    if length < 1:
        raise DatasetError(f"a window needs at least 1 state, got length={length}")
    if steps < length:
        raise DatasetError(f"episodes hold {steps} observations, fewer than the window of {length} states "
                           "(history + rollout) asks for: lower --history/--rollout or collect longer episodes")
    n = steps - length + 1
    # sliding_window_view gives (E, n, dim, length); move the window axis before the dims
    ow = np.lib.stride_tricks.sliding_window_view(dataset.obs, length, axis=1).transpose(0, 1, 3, 2)
    obs = ow.reshape(-1, length, dataset.obs_dim)
    if length > 1:
        aw = np.lib.stride_tricks.sliding_window_view(dataset.actions, length - 1, axis=1)
        actions = aw[:, :n].transpose(0, 1, 3, 2).reshape(-1, length - 1, dataset.action_dim)
    else:
        actions = np.zeros((obs.shape[0], 0, dataset.action_dim), dtype=dataset.actions.dtype)
    # copies: the sliding views are read-only and alias the dataset
    return np.array(obs, copy=True), np.array(actions, copy=True)


def data_ranges(dataset: Dataset) -> dict:
    """Per-dimension ``obs_min/obs_max/action_min/action_max`` of a dataset, as plain lists."""
    return {"obs_min": dataset.obs.min(axis=(0, 1)).astype(float).tolist(),
            "obs_max": dataset.obs.max(axis=(0, 1)).astype(float).tolist(),
            "action_min": dataset.actions.min(axis=(0, 1)).astype(float).tolist(),
            "action_max": dataset.actions.max(axis=(0, 1)).astype(float).tolist()}
