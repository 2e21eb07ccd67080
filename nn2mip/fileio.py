"""Safe file output: atomic writes that never overwrite a user's file without ``force``."""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path


class FileExistsNoForceError(FileExistsError):
    pass


def check_writable(path, force: bool = False) -> Path:
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsNoForceError(f"{path} exists; pass force=True (--force on the command line) to overwrite it")
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def atomic_path(path, force: bool = False, suffix: str | None = None):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    ``suffix`` (default: ``path``'s own) lets writers that choose the format from the
    extension see the right one.
    """
    path = check_writable(path, force)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix,
                               dir=str(path.parent))
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp creates the file 0600; give the result the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def to_jsonable(x):
    """``x`` with numpy values turned into plain Python and non-finite floats into ``None``
    (strict JSON has no NaN), recursively through dicts, lists and tuples."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x
