"""Random-interaction datasets: episodes of ``env.sample_action`` pushes, in several processes.

Episode ``e`` of a collection with seed ``s`` depends only on ``(s, e)``: the scene is
reset with a seed drawn from ``SeedSequence([s, e])`` and the actions come from
``default_rng([s, e, 1])``; each reset builds a fresh simulation. The dataset is
therefore the same for any number of workers.

Datasets hold whole episodes, so the number of transitions is rounded up to a multiple
of the episode length (``meta["transitions"]`` is the actual count).

Stopping: an exception in the caller (``KeyboardInterrupt`` on Ctrl-C, or whatever a
signal handler raises) stops every worker within one simulation step and cancels the
queued chunks before it propagates; workers ignore SIGINT themselves (the caller decides)
and die with their parent process (``PR_SET_PDEATHSIG`` on Linux, and a watchdog thread
on every platform), so killing the caller leaves no orphans at full CPU.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from nn2mip.data import Dataset, save_dataset
from nn2mip.envs.registry import make, spec

__all__ = ["collect", "collect_to_file", "episode_seed"]

_ENV_CACHE: dict = {}


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of ``episode`` in a collection seeded with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def _env(task: str, env_kw: dict):
    key = (task, json.dumps(env_kw, sort_keys=True, default=str))  # values may be dicts or lists
    if key not in _ENV_CACHE:
        _ENV_CACHE.clear()  # one task per worker at a time
        _ENV_CACHE[key] = make(task, render_mode=None, **env_kw)
    return _ENV_CACHE[key]


class CollectionStopped(RuntimeError):
    """A worker's chunk was abandoned because the collection is stopping."""


_STOP = None  # in a worker: the pool's stop event


def _worker_init(stop, parent_pid: int) -> None:
    """Runs first in every worker: take the stop event, leave SIGINT to the parent (Ctrl-C
    reaches the whole process group; the parent stops the pool), restore SIGTERM's default
    (a forked worker inherits the caller's handlers), and die with the parent."""
    global _STOP
    _STOP = stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent(parent_pid)


def _die_with_parent(parent_pid: int, poll: float = 0.5) -> None:
    """Exit this process when ``parent_pid`` is gone: at once on Linux (the kernel sends SIGKILL,
    ``prctl(PR_SET_PDEATHSIG)``), else within ``poll`` seconds (a daemon thread watching
    ``os.getppid()``, which changes when the parent dies and the process is re-parented)."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass  # no prctl: the watchdog below still works
    if os.getppid() != parent_pid:  # the parent died before the line above
        os._exit(1)

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll)
        os._exit(1)

    threading.Thread(target=watch, name="nn2mip-parent-watchdog", daemon=True).start()


def _run_chunk(job) -> tuple[np.ndarray, np.ndarray]:
    """Episodes ``start..stop-1`` -> (obs (n, T+1, d), actions (n, T, a)). Runs in a worker; raises
    :class:`CollectionStopped` at the next step once the pool's stop event is set."""
    task, env_kw, T, seed, start, stop = job
    env = _env(task, env_kw)
    n = stop - start
    obs = np.empty((n, T + 1, env.obs_dim), dtype=np.float32)
    act = np.empty((n, T, env.action_dim), dtype=np.float32)
    for i, e in enumerate(range(start, stop)):
        o, _ = env.reset(seed=episode_seed(seed, e))
        rng = np.random.default_rng([int(seed), int(e), 1])
        obs[i, 0] = o
        for t in range(T):
            if _STOP is not None and _STOP.is_set():
                raise CollectionStopped("collection stopped")
            a = env.check_action(env.sample_action(rng))
            o, *_ = env.step(a)
            act[i, t] = a
            obs[i, t + 1] = o
    return obs, act


def _mp_context(start_method: str | None = None):
    """``fork`` (fast, works from notebooks and stdin) unless torch is loaded: forking a process
    whose torch/OpenMP threads may hold locks can deadlock, so then ``spawn``."""
    if start_method is not None:
        return mp.get_context(start_method)
    if "fork" in mp.get_all_start_methods() and "torch" not in sys.modules:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def collect(task: str, transitions: int | None = None, episode_length: int | None = None, seed: int = 0,
            workers: int = 1, progress: bool = True, start_method: str | None = None, **env_kw) -> Dataset:
    """Collect a random-interaction :class:`~nn2mip.data.Dataset` from ``task``.

    Args:
        task: a task name (``push_t``/``pushing``, ``sorting``, ``rope``, ``cartpole``, ``reacher``).
        transitions: how many (rounded up to whole episodes); default: the paper's size.
        episode_length: actions per episode; default: the task's (10 for the pushing tasks).
        seed: the collection seed; the data depend on it only (not on ``workers``).
        workers: processes to run episodes in (1 = this process).
        start_method: multiprocessing start method; default ``fork`` where available unless
            torch is imported, else ``spawn``.
        progress: show a tqdm progress bar.
        **env_kw: task constructor arguments (e.g. ``n_colors=3, n_per_color=2``), kept in the metadata.
    """
    s = spec(task)
    T = int(episode_length or s.episode_length)
    n_trans = int(s.transitions if transitions is None else transitions)
    if T < 1 or n_trans < 1:
        raise ValueError(f"collect: transitions ({n_trans}) and episode_length ({T}) must be positive")
    if workers < 1:
        raise ValueError(f"collect: workers must be at least 1, got {workers}")
    env_kw = {**s.defaults, **env_kw}
    env = _env(s.name, env_kw)  # builds once here: bad kwargs fail before any process starts
    E = math.ceil(n_trans / T)
    chunk = max(1, min(50, math.ceil(E / (workers * 8))))
    jobs = [(s.name, env_kw, T, int(seed), a, min(a + chunk, E)) for a in range(0, E, chunk)]

    from tqdm.auto import tqdm

    bar = tqdm(total=E * T, unit="tr", desc=f"collect {s.name}", disable=not progress, smoothing=0.1)
    parts = []
    try:
        if workers == 1 or len(jobs) == 1:
            for job in jobs:
                parts.append(_run_chunk(job))
                bar.update((job[5] - job[4]) * T)
        else:
            # closing(): the pool stops at once when this loop is left by an exception
            with contextlib.closing(_run_pool(jobs, min(workers, len(jobs)), _mp_context(start_method))) as results:
                for job, part in results:
                    parts.append(part)
                    bar.update((job[5] - job[4]) * T)
    finally:
        bar.close()
    obs = np.concatenate([p[0] for p in parts])
    actions = np.concatenate([p[1] for p in parts])
    meta = {
        "task": s.name, "seed": int(seed), "episode_length": T, "episodes": E, "transitions": E * T,
        "obs_dim": env.obs_dim, "action_dim": env.action_dim,
        "action_low": [float(v) for v in env.action_low], "action_high": [float(v) for v in env.action_high],
        "discrete_actions": None if env.discrete_actions is None else [float(v) for v in env.discrete_actions],
        "env_kwargs": {**env_kw, **env.env_kwargs()}, "obs_names": list(getattr(env, "obs_names", [])),
        "collection": "random sample_action", "obs_low": obs.min(axis=(0, 1)).tolist(),
        "obs_high": obs.max(axis=(0, 1)).tolist(),
    }
    if hasattr(env, "n_objects"):
        meta["n_objects"] = int(env.n_objects)
        meta["colors"] = [int(c) for c in env.colors]
        meta["n_colors"] = int(env.n_colors)
    if hasattr(env, "workspace"):
        meta["workspace"] = float(env.workspace)
    return Dataset(obs, actions, meta)


def _run_pool(jobs, workers: int, ctx):
    """Yield ``(job, _run_chunk(job))`` in job order from ``workers`` processes, at most a few chunks
    a worker in flight. However the caller leaves (results done, an exception, a signal turned into
    one, the generator closed), the workers stop within one step and are joined before this returns."""
    stop = ctx.Event()
    window = collections.deque()
    todo = iter(jobs)
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init, initargs=(stop, os.getpid()))
    try:
        for job in todo:
            window.append((job, pool.submit(_run_chunk, job)))
            if len(window) >= 4 * workers:
                break
        while window:
            job, fut = window.popleft()
            part = fut.result()
            nxt = next(todo, None)
            if nxt is not None:
                window.append((nxt, pool.submit(_run_chunk, nxt)))
            yield job, part
    except BrokenProcessPool as exc:
        raise RuntimeError(
            f"collect: a worker process died ({exc}). With the 'spawn' start method the calling "
            "script must be importable (not stdin) and guard its entry point with "
            "`if __name__ == '__main__':`; or pass workers=1") from exc
    finally:
        stop.set()  # first: running chunks end at their next step
        for _, fut in window:
            fut.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def collect_to_file(path, task: str, force: bool = False, **kw) -> Dataset:
    """:func:`collect` and save to ``path`` (refuses to overwrite without ``force``, checked first)."""
    from nn2mip.fileio import check_writable

    check_writable(path, force)  # fail now, not after minutes of collection
    ds = collect(task, **kw)
    save_dataset(path, ds.obs, ds.actions, ds.meta, force=force)
    return ds
