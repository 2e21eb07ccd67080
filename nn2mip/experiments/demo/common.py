"""Pieces every demo shares: the stage clock, console lines, torch threads for small models,
the checked output folder and atomic JSON/text writes."""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

import torch

from nn2mip.fileio import FileExistsNoForceError, atomic_path, to_jsonable


class Clock:
    """Wall and CPU seconds of consecutive stages (CPU: this process, all its threads, and its
    finished child processes). On a busy machine the wall time grows with the load; the CPU
    time is about what an idle one needs."""

    def __init__(self):
        self.wall, self.cpu = {}, {}
        self._start = self._mark = self._now()

    @staticmethod
    def _now() -> tuple[float, float]:
        t = os.times()
        return time.perf_counter(), t.user + t.system + t.children_user + t.children_system

    def lap(self, name: str) -> None:
        now = self._now()
        self.wall[name] = now[0] - self._mark[0]
        self.cpu[name] = now[1] - self._mark[1]
        self._mark = now

    def totals(self) -> tuple[dict, dict]:
        now = self._now()
        return ({**self.wall, "total": now[0] - self._start[0]}, {**self.cpu, "total": now[1] - self._start[1]})


def say(msg: str) -> None:
    print(f"[nn2mip demo] {msg}", flush=True)


@contextlib.contextmanager
def small_model_threads(n: int = 1):
    """torch intra-op threads for the demo's small models (restored afterwards).

    Matrices of a few dozen units gain nothing from several threads, and on a machine whose
    cores are busy, torch's default (one thread per core) makes every thread wait for the
    slowest: ``demo --quick`` beside 4 busy processes spent 11.1 s in sparsify with the
    default threads and 1.3 s with one.
    """
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def prepare_out(out, force: bool, files) -> Path:
    """The output folder, checked: an existing file is an error; a folder that holds anything
    is refused without ``force`` (with it only the demo's own ``files`` are replaced)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsNoForceError(f"--out {out} is a file, not a folder; give a folder (e.g. --out runs/demo)")
    if out.is_dir() and any(out.iterdir()) and not force:
        mine = sorted(p.name for p in out.iterdir() if p.name in files)
        what = "an earlier demo run" if "summary.json" in mine else "files"
        raise FileExistsNoForceError(f"--out {out} already holds {what}; pass --force to overwrite the demo's files "
                                     f"({', '.join(files)}) there, or choose an empty --out")
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_json(path: Path, obj) -> None:
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(to_jsonable(obj), indent=1))


def write_text(path: Path, text: str) -> None:
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(text)


