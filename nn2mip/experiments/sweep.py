"""Resumable sweeps: run a function over many cases on a process pool, Ray, or serially.

``run_sweep(fn, cases, out_dir)`` calls ``fn(case)`` for every case (a JSON-able dict, e.g.
``{"model": "relu36.pt", "planner": "mip", "goal": 3, "seed": 0}``; :func:`grid` builds the
product of models x planners x goals x seeds). Each finished case is written at once, and
atomically, to ``out_dir/<key>.json`` where ``key = case_key(case)`` is a stable hash of the
case's JSON, so:

* an interrupted sweep, run again with the same arguments, loads the finished cases and
  recomputes only the rest (a case's file is either complete or absent, never half-written);
* a case that raises is recorded (``"status": "error"``, the error and its traceback) and
  the other cases still run; on the next run errored cases are tried again unless
  ``retry_errors=False``;
* a worker process that dies (e.g. a solver's SIGSEGV) is replaced; the cases it may have
  been running are tried again in a fresh pool, and a case that was in flight at
  ``max_crashes`` deaths is recorded as an error.

Results are the same whatever the backend, for the same cases: ``fn`` gets nothing but
the case (seeds belong in the case), each worker uses one torch thread (also faster with
several workers on a small machine), and the record written holds no timing or
host-dependent field except ``seconds`` (timings that ``fn`` itself puts in its result
differ, of course).

Backends: ``"process"`` (default; a local ``spawn`` process pool, so ``fn`` must be an
importable module-level function, as for Ray), ``"ray"`` (a Ray cluster when ``ray`` is
installed: ``pip install -e '.[scale]'``; connect to a cluster with ``ray.init(address=...)``
before the sweep, or a local one is started for it, with ``workers`` CPUs and the driver's
``sys.path``, and shut down after it) and ``"serial"`` (in this process, for debugging).
Only the driver writes files, so Ray workers need no shared filesystem.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from nn2mip.errors import Nn2mipError
from nn2mip.fileio import atomic_path

__all__ = ["run_sweep", "grid", "case_key", "load_results", "SweepError", "BACKENDS"]

BACKENDS = ("process", "ray", "serial")


class SweepError(Nn2mipError, ValueError):
    """A sweep that cannot run as asked (bad cases, unknown backend, missing Ray)."""


def _canonical(case) -> str:
    try:
        return json.dumps(case, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise SweepError(f"a sweep case must be a JSON-able dict (str/int/float/bool/None/list/dict "
                         f"values, finite floats); {case!r} is not: {exc}") from exc


def case_key(case: dict) -> str:
    """A stable 16-hex-digit key of ``case`` (sha256 of its sorted-keys JSON): the same across
    runs, machines and Python versions, different for any change of a value."""
    if not isinstance(case, dict):
        raise SweepError(f"a sweep case must be a dict, got {type(case).__name__}: {case!r}")
    return hashlib.sha256(_canonical(case).encode()).hexdigest()[:16]


def grid(**axes) -> list[dict]:
    """The product of the axes as case dicts, e.g. ``grid(model=[...], planner=[...], seed=[0, 1])``
    (the last axis varies fastest)."""
    names = list(axes)
    for n in names:
        if isinstance(axes[n], (str, bytes)) or not hasattr(axes[n], "__iter__"):
            raise SweepError(f"grid axis {n!r} must be a list of values, got {axes[n]!r}")
    return [dict(zip(names, vals)) for vals in itertools.product(*(list(axes[n]) for n in names))]


def _worker_init():
    """One thread per worker: no oversubscription of the machine, and the same float sums as
    a one-thread serial run. Set before ``fn``'s module is imported (it arrives with the
    first case), so torch starts with one thread without being imported here."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    _one_torch_thread()


def _one_torch_thread():
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def _execute(fn, case: dict) -> dict:
    """Run one case and return its record (never raises for an error of ``fn``)."""
    t0 = time.perf_counter()
    try:
        result = fn(case)
        _canonical(result)  # fail here, inside the case, if the result cannot be stored
        rec = {"status": "ok", "result": result, "error": None}
    except Exception as exc:  # recorded; the sweep goes on
        rec = {"status": "error", "result": None, "error": f"{type(exc).__name__}: {exc}",
               "traceback": traceback.format_exc()}
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _execute_in_worker(fn, case):
    _one_torch_thread()  # fn's import may just have loaded torch
    return _execute(fn, case)


def _execute_in_ray(fn, case):
    _worker_init()
    return _execute_in_worker(fn, case)


def _path(out_dir: Path, key: str) -> Path:
    return out_dir / f"{key}.json"


def _write(out_dir: Path, key: str, case: dict, rec: dict) -> dict:
    rec = {"key": key, "case": case, **rec}
    with atomic_path(_path(out_dir, key), force=True) as tmp:
        tmp.write_text(json.dumps(rec, indent=1, allow_nan=False))
    return rec


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # unreadable: treated as not finished, recomputed


def load_results(out_dir) -> dict[str, dict]:
    """All case records in ``out_dir`` as ``{key: record}`` (record: key, case, status,
    result, error, seconds)."""
    out = {}
    for p in sorted(Path(out_dir).glob("*.json")):
        rec = _read(p)
        if rec is not None and "key" in rec and "case" in rec:
            out[rec["key"]] = rec
    return out


def run_sweep(fn, cases, out_dir, backend: str = "process", workers: int | None = None, progress: bool = True,
              retry_errors: bool = True, max_crashes: int = 2) -> list[dict]:
    """Run ``fn(case)`` for every case, resuming from ``out_dir``; see the module docstring.

    Args:
        fn: a function ``case -> JSON-able result``; for ``process``/``ray`` a module-level
            function (it is sent to other processes by reference).
        cases: a list of JSON-able dicts; duplicates are run once.
        out_dir: directory of the per-case JSON records (created if missing).
        backend: ``"process"`` (default), ``"ray"`` or ``"serial"``.
        workers: processes (``process``; default ``os.cpu_count()``) or concurrent Ray tasks
            (default: all the cluster gives).
        progress: a tqdm bar over the cases (finished ones count at once).
        retry_errors: run cases again whose stored record is an error.
        max_crashes: worker deaths a case may be in flight for before it is recorded as an error.

    Returns:
        The records in the order of ``cases``: ``{"key", "case", "status": "ok"|"error",
        "result", "error", "seconds"}``.
    """
    if backend not in BACKENDS:
        raise SweepError(f"unknown sweep backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    cases = list(cases)
    keys = [case_key(c) for c in cases]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if backend == "ray":
        _import_ray()  # fail before anything runs
    done: dict[str, dict] = {}
    for k, c in zip(keys, cases):
        rec = _read(_path(out_dir, k)) if k not in done and _path(out_dir, k).exists() else None
        if rec is None or rec.get("case") != json.loads(_canonical(c)):
            continue  # absent, unreadable, or (never seen) a different case under the same key
        if rec.get("status") == "ok" or (rec.get("status") == "error" and not retry_errors):
            done[k] = rec
    todo = {k: c for k, c in zip(keys, cases) if k not in done}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(set(keys)), initial=len(done), desc="sweep", unit="case")

    def finish(key, rec):
        done[key] = _write(out_dir, key, todo[key], rec)
        if bar is not None:
            bar.update(1)
            errors = sum(r["status"] == "error" for r in done.values())
            if errors:
                bar.set_postfix(errors=errors)

    try:
        if backend == "serial":
            _run_serial(fn, todo, finish)
        elif backend == "process":
            _run_process(fn, todo, finish, workers or os.cpu_count() or 1, max_crashes)
        else:
            _run_ray(fn, todo, finish, workers)
    finally:
        if bar is not None:
            bar.close()
    return [done[k] for k in keys]


def _run_serial(fn, todo: dict, finish) -> None:
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    try:
        if torch is not None:
            torch.set_num_threads(1)  # the same float sums as one-thread workers
        for k, c in todo.items():
            finish(k, _execute(fn, c))
    finally:
        if torch is not None:
            torch.set_num_threads(threads)


def _run_process(fn, todo: dict, finish, workers: int, max_crashes: int) -> None:
    """A sliding window of ``workers`` cases in flight, so the cases a dead worker may have
    been running are known. After a worker death the pool is replaced and those suspects
    run one at a time, so only the case that really kills its worker is blamed: it is
    recorded as an error after ``max_crashes`` deaths while running alone."""
    queue = list(todo)
    suspects: list[str] = []
    crashes = dict.fromkeys(todo, 0)
    ctx = mp.get_context("spawn")  # fork after torch/OpenMP threads started can deadlock
    while queue or suspects:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
            inflight: dict = {}
            try:
                broken = _drain(pool, fn, todo, queue, suspects, inflight, finish, workers)
            except BaseException:  # Ctrl-C: do not start queued work; finished cases are on disk
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            if broken:
                lost = list(inflight.values())
                if len(lost) == 1:  # it ran alone: it is the one that kills its worker
                    k = lost[0]
                    crashes[k] += 1
                    if crashes[k] >= max_crashes:
                        finish(k, {"status": "error", "result": None, "seconds": None,
                                   "error": f"WorkerCrash: the worker process died {crashes[k]} times "
                                            "running this case alone (e.g. a segfault in a solver)"})
                        continue
                suspects.extend(lost)


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise SweepError("backend='ray' needs Ray, which is not installed; install the 'scale' extra: "
                         "pip install -e '.[scale]' (or use backend='process')") from exc
    return ray


def _drain(pool, fn, todo, queue, suspects, inflight, finish, workers) -> bool:
    """Run cases until none is left or the pool breaks; returns whether it broke."""
    while queue or suspects or inflight:
        if suspects:  # isolate: one suspect alone in the pool
            if not inflight:
                k = suspects.pop(0)
                inflight[pool.submit(_execute_in_worker, fn, todo[k])] = k
        else:
            while queue and len(inflight) < workers:
                k = queue.pop(0)
                inflight[pool.submit(_execute_in_worker, fn, todo[k])] = k
        finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
        broken = False
        for fut in finished:
            try:
                rec = fut.result()
            except BrokenProcessPool:
                broken = True  # left in ``inflight``: the caller retries it
                continue
            except Exception as exc:  # e.g. fn or its result cannot be pickled
                rec = {"status": "error", "result": None, "seconds": None,
                       "error": f"{type(exc).__name__}: {exc} (sending the case to or from the "
                                "worker failed: fn must be a module-level function and the "
                                "result JSON-able)"}
            finish(inflight.pop(fut), rec)
        if broken:
            return True
    return False


def _ray_init_kwargs(workers: int | None) -> dict:
    """How :func:`_run_ray` starts a local cluster when none is connected: the driver's
    ``sys.path`` for the workers (as a ``spawn`` pool's children have it, so ``fn`` imports the
    same way on both backends), ``workers`` CPUs when given, no dashboard (it only costs start-up)."""
    path = os.pathsep.join(p for p in [os.getcwd(), *sys.path] if p)
    old = os.environ.get("PYTHONPATH")
    kw = {"runtime_env": {"env_vars": {"PYTHONPATH": path + (os.pathsep + old if old else "")}},
          "include_dashboard": False}
    if workers:
        kw["num_cpus"] = int(workers)
    return kw


def _run_ray(fn, todo: dict, finish, workers: int | None) -> None:
    """Ray tasks, at most ``workers`` in flight. A cluster connected before (``ray.init(address=...)``)
    is used as it is; otherwise a local one is started for this sweep and shut down after it."""
    ray = _import_ray()
    started = False
    if todo and not ray.is_initialized():
        ray.init(**_ray_init_kwargs(workers))
        started = True
    try:
        _drain_ray(ray, fn, todo, finish, workers)
    finally:
        if started:
            ray.shutdown()


def _drain_ray(ray, fn, todo: dict, finish, workers: int | None) -> None:
    remote = ray.remote(_execute_in_ray)
    limit = workers or len(todo) or 1
    queue = list(todo)
    inflight = {}
    try:
        while queue or inflight:
            while queue and len(inflight) < limit:
                k = queue.pop(0)
                inflight[remote.remote(fn, todo[k])] = k
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                k = inflight.pop(ref)
                try:
                    finish(k, ray.get(ref))
                except Exception as exc:  # a dead Ray worker or a lost object
                    finish(k, {"status": "error", "result": None, "seconds": None,
                               "error": f"{type(exc).__name__}: {exc}"})
    except BaseException:  # Ctrl-C: stop what is running; finished cases are on disk
        for ref in inflight:
            ray.cancel(ref, force=True)
        raise
