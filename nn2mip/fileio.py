"""Safe file output: atomic writes that never overwrite a user's file without ``force``."""

from __future__ import annotations

import contextlib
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
