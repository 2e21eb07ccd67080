"""Shared helpers of the experiment drivers: command-line lists, console lines, atomic JSON
and PNG files, the machine's facts, and :class:`ResultsFile` (a JSON results file of named
cases, rewritten atomically after each finished case; a rerun skips the cases it already
holds, ``force`` recomputes; it records the run's settings and refuses to mix results of
different settings).
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import torch

from nn2mip.errors import Nn2mipError
from nn2mip.fileio import atomic_path, to_jsonable


class ExperimentError(Nn2mipError, RuntimeError):
    """An experiment that cannot go on as asked (e.g. cached results of other settings)."""


def int_list(text):
    """``"36,24,18"`` -> ``(36, 24, 18)``; None stays None (a command-line list of ints)."""
    return None if text is None else tuple(int(v) for v in text.split(",") if v.strip())


def add_run_arguments(p, results: str) -> None:
    """The arguments every cached experiment script shares: seed, collection workers, the
    results folder (default ``results``), the cache folder, --force and --no-progress."""
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="data collection processes")
    p.add_argument("--results", default=results, help=f"results folder (default {results})")
    p.add_argument("--work", default="runs/experiments", help="cache of data, checkpoints and spectra")
    p.add_argument("--force", action="store_true", help="recompute cached stages and finished cases")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")


def say(tag: str, msg: str) -> None:
    print(f"[{tag}] {msg}", flush=True)


jsonable = to_jsonable  # numpy -> plain Python, non-finite floats -> None


def write_json(path, obj) -> Path:
    """Write ``obj`` as indented JSON, atomically (a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(jsonable(obj), indent=2))
    return path


def save_figure(fig, path, dpi: int = 90) -> Path:
    """Save a matplotlib figure as PNG atomically and close it (90 dpi keeps plots well under 300 KB)."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, force=True, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
        palette_png(tmp)
    plt.close(fig)
    return path


def palette_png(path) -> Path:
    """Rewrite a PNG in place as a 256-colour palette image: plots have few colours, and this
    makes them about 3x smaller with no visible change (results/ stays within its size budget)."""
    from PIL import Image

    path = Path(path)
    with Image.open(path) as im:
        im.load()
        q = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    q.save(path, format="PNG", optimize=True)
    return path


def machine() -> dict:
    """The facts of the machine a result was made on."""
    import os

    return {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads()}


class ResultsFile:
    """A JSON file ``{"settings", "machine", "cases": {name: entry}, ...}`` saved after every case.

    Args:
        path: the JSON file.
        settings: the run's settings; an existing file made with other settings is refused
            (pass ``force`` to start it afresh, or write elsewhere).
        force: ignore and overwrite what the file holds.
    """

    def __init__(self, path, settings: dict, force: bool = False):
        self.path = Path(path)
        self.settings = jsonable(settings)
        self.data = {"settings": self.settings, "machine": machine(), "cases": {}}
        if self.path.exists() and not force:
            try:
                old = json.loads(self.path.read_text())
            except json.JSONDecodeError as exc:
                raise ExperimentError(f"{self.path} is not valid JSON ({exc}); delete it or pass --force") from exc
            if old.get("settings") != self.settings:
                diff = sorted(k for k in set(old.get("settings", {})) | set(self.settings)
                              if old.get("settings", {}).get(k) != self.settings.get(k))
                raise ExperimentError(f"{self.path} holds results of other settings (differing: {', '.join(diff)}); "
                                      "pass --force to recompute them, or --results elsewhere")
            self.data["cases"] = old.get("cases", {})
            for k, v in old.items():
                if k not in ("settings", "machine", "cases"):
                    self.data[k] = v

    def done(self, name: str) -> bool:
        return name in self.data["cases"]

    def get(self, name: str):
        return self.data["cases"][name]

    def put(self, name: str, entry) -> None:
        """Record a finished case and rewrite the file."""
        self.data["cases"][name] = jsonable(entry)
        self.save()

    def set(self, key: str, value) -> None:
        """A top-level entry (a summary, a note) beside the cases."""
        self.data[key] = jsonable(value)
        self.save()

    def save(self) -> None:
        self.data["machine"] = machine()
        write_json(self.path, self.data)
