"""Safe file output: atomic writes that never overwrite a user's file without ``force``."""

from __future__ import annotations

import contextlib
import logging
import math
import os
import tempfile
from pathlib import Path

log = logging.getLogger("nn2mip")


class FileExistsNoForceError(FileExistsError):
    pass


def check_writable(path, force: bool = False) -> Path:
    """``path`` as a Path, if a file may be written there: refuses an existing file without
    ``force``, a directory, and a parent that is a file. Creates nothing (a failure later
    leaves no empty folder behind); :func:`ensure_parent` / :func:`atomic_path` create the
    folders when the file is written."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; give a file path")
    if path.exists() and not force:
        raise FileExistsNoForceError(f"{path} exists; pass force=True (--force on the command line) to overwrite it")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise NotADirectoryError(f"cannot write {path}: {parent} is a file, not a folder")
    return path


def ensure_parent(path) -> list[Path]:
    """Create the missing folders above ``path``, saying so (logger ``nn2mip``, shown by the
    CLI); returns the folders created, outermost first."""
    path = Path(path)
    missing = []
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        missing.append(parent)
        parent = parent.parent
    if missing:
        path.parent.mkdir(parents=True, exist_ok=True)
        log.info("created folder %s", path.parent)
    return missing[::-1]


def remove_empty(folders) -> None:
    """Remove ``folders`` (innermost last in the list) where they are empty: undo :func:`ensure_parent`."""
    for folder in reversed(list(folders)):
        try:
            folder.rmdir()
        except OSError:
            return


def default_mode() -> int:
    """The permissions a plain ``open()`` gives a new file under the current umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path, force: bool = False, suffix: str | None = None):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    ``suffix`` (default: ``path``'s own) lets writers that choose the format from the
    extension see the right one. Missing folders are created (and announced); on failure
    the temporary file and the folders created for it are removed.
    """
    path = check_writable(path, force)
    created = ensure_parent(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix,
                                   dir=str(path.parent))
    except OSError:
        remove_empty(created)
        raise
    os.close(fd)
    ok = False
    try:
        yield Path(tmp)
        # mkstemp creates the file 0600; give the result the permissions a plain open() would
        os.chmod(tmp, default_mode())
        os.replace(tmp, path)
        ok = True
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if not ok:
            remove_empty(created)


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
