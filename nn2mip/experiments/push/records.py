"""The records of a pushing run: console lines, result JSONs written atomically, stable digests
of JSON-able values and the machine's facts.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np


def say(msg: str) -> None:
    print(f"[push_experiment {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def write_result(path: Path, result: dict) -> None:
    from nn2mip.fileio import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(jsonable(result), indent=1))


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def digest(x) -> str:
    """A stable hex digest of a JSON-able value."""
    import hashlib

    return hashlib.sha1(json.dumps(jsonable(x), sort_keys=True).encode()).hexdigest()


def differences(a: dict, b: dict) -> list[str]:
    """The keys whose values differ between two fingerprints."""
    return sorted(k for k in {*a, *b} if a.get(k) != b.get(k))


def machine() -> dict:
    import os
    import platform

    return {"cpus": os.cpu_count(), "load_average_at_start": list(os.getloadavg()), "python": platform.python_version(),
            "note": "2 CPU cores shared with other jobs (load 2-7); every planner of a model ran interleaved, "
                    "goal by goal, so load hits them alike"}
