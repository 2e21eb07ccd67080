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
import zipfile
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


def _describe_bad_file(path: Path, kind: str) -> str | None:
    """Why ``path`` cannot be a ``kind`` (``.npz`` / ``.npy``) file at all, or None."""
    if not path.exists():
        return f"{path}: no such file"
    if path.is_dir():
        return f"{path} is a directory, not a {kind} file"
    if path.stat().st_size == 0:
        return f"{path} is empty (0 bytes), not a {kind} file"
    return None


def _load_failure(exc: Exception) -> str:
    """One line on why numpy could not read an array, without numpy's advice to allow pickles."""
    text = str(exc)
    if "allow_pickle" in text or "pickle" in text.lower():
        return "it holds pickled Python objects (an object array), and nn2mip reads numeric arrays only"
    if isinstance(exc, (EOFError, zipfile.BadZipFile)) or "truncated" in text.lower() or "EOF" in text:
        return "it is truncated or damaged"
    first = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
    return f"it does not read as a numpy array ({first})"


def load_npz(path, what: str = "numpy archive", expected: str = "") -> dict:
    """All arrays of an ``.npz`` file as ``{name: ndarray}``, never unpickling anything.

    A missing, empty, truncated or foreign file, or one holding object arrays, raises
    :class:`DatasetError` with one line: the file, what is wrong, and ``expected`` (what
    the caller needs, e.g. "an nn2mip dataset from `nn2mip collect`").
    """
    path = Path(path)
    tail = f"; expected {expected}" if expected else ""
    why = _describe_bad_file(path, ".npz")
    if why is None and not zipfile.is_zipfile(path):
        why = f"{path} is not a {what}: not a complete .npz (zip) archive (truncated, or another kind of file)"
    if why is None:
        with zipfile.ZipFile(path) as z:
            foreign = [n for n in z.namelist() if not n.endswith(".npy")]
        if foreign:
            why = (f"{path} is a zip archive but not a {what} (.npz): {len(foreign)} of its members are not numpy "
                   f"arrays (e.g. {foreign[0]!r}; a torch checkpoint is a zip archive too)")
    if why is not None:
        raise DatasetError(why + tail)
    try:
        with np.load(path, allow_pickle=False) as f:
            return {name: f[name] for name in f.files}
    except Exception as exc:  # zip/CRC errors, EOF, object arrays, bad headers: all one line
        raise DatasetError(f"{path} cannot be read as a {what} (.npz): {_load_failure(exc)}{tail}") from None


def load_npy(path, what: str = "array", expected: str = "") -> np.ndarray:
    """A numeric ``.npy`` array (float), never unpickling; :class:`DatasetError` in one line otherwise."""
    path = Path(path)
    tail = f"; expected {expected}" if expected else ""
    why = _describe_bad_file(path, ".npy")
    if why is not None:
        raise DatasetError(f"{what}: {why}{tail}")
    try:
        arr = np.load(path, allow_pickle=False)
        if isinstance(arr, np.lib.npyio.NpzFile):
            arr.close()
            raise ValueError("it is an .npz archive, not a single .npy array")
        return np.asarray(arr, dtype=float)
    except Exception as exc:
        reason = str(exc) if "npz archive" in str(exc) else _load_failure(exc)
        raise DatasetError(f"{what}: {path} cannot be read as a numeric .npy file: {reason}{tail}") from None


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
    expected = "an nn2mip dataset (.npz with obs, actions and meta arrays, from `nn2mip collect`)"
    arrays = load_npz(path, "dataset", expected)
    missing = [k for k in ("obs", "actions", "meta") if k not in arrays]
    if missing:
        raise DatasetError(f"{path} is not an nn2mip dataset: it has no {', '.join(missing)} array "
                           f"(it holds {', '.join(sorted(arrays)[:6]) or 'no arrays'}); expected {expected}")
    try:
        meta = json.loads(str(arrays["meta"]))
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
    except ValueError as exc:
        raise DatasetError(f"{path}: its meta array is not the JSON metadata of an nn2mip dataset ({exc})") from None
    obs, actions = arrays["obs"], arrays["actions"]
    if not (np.issubdtype(obs.dtype, np.number) and np.issubdtype(actions.dtype, np.number)):
        raise DatasetError(f"{path}: obs and actions must be numeric arrays, got {obs.dtype} and {actions.dtype}")
    if not isinstance(meta.get("version", 0), int) or meta.get("version", 0) > SCHEMA_VERSION:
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
