"""Model files: :func:`write_model` writes a python-mip model to exactly the path asked for
(``.mps``, ``.lp`` or ``.mps.gz``), atomically, never over a file without ``force``. The
isolated solve and the gurobipy route hand models over through it too."""

from __future__ import annotations

import gzip
import os
import shutil
import tempfile
from pathlib import Path

import mip

from nn2mip.errors import Nn2mipError
from nn2mip.fileio import check_writable, default_mode, ensure_parent
from nn2mip.solvers import highs

WRITE_FORMATS = (".mps", ".lp", ".mps.gz")


def write_model(model: mip.Model, path, force: bool = False) -> Path:
    """Write ``model`` to exactly ``path`` (``.mps``, ``.lp`` or ``.mps.gz``), atomically.

    python-mip's CBC backend writes ``x.mps`` as ``x.mps.mps.gz``; this writes into a
    temporary directory, normalises whatever the backend produced (gzip or not), and
    renames it onto ``path``. An existing file is refused unless ``force``. The file keeps
    the objective sense (python-mip's CBC backend writes a maximisation without it, so
    readers would minimise: an ``OBJSENSE MAX`` section is added), and an LP file names its
    integer sections ``binaries``/``generals`` (HiGHS writes ``bin``/``gen``, which CBC's LP
    reader takes for variable names, dropping integrality). The objective constant is not
    reliably part of the written file (MPS/LP readers differ on it).
    """
    path = Path(path)
    name = path.name.lower()
    fmt = next((f for f in sorted(WRITE_FORMATS, key=len, reverse=True) if name.endswith(f)), None)
    if fmt is None:
        raise Nn2mipError(f"{path}: unknown model file format; use one of {', '.join(WRITE_FORMATS)}")
    path = check_writable(path, force)
    # CBC's writers cut the path at the first ".lp"/".mps" they see (a dotted directory
    # name sends the file elsewhere), so the backend writes into a plain temporary
    # directory; the result is then copied beside ``path`` and renamed onto it.
    tmpdir = tempfile.mkdtemp(prefix="nn2mip_write_")
    staged = None
    try:
        native = ".lp" if fmt == ".lp" else ".mps"
        tmp = os.path.join(tmpdir, "model" + native)
        if tmp.lower().count(native) != 1:
            raise Nn2mipError(f"the temporary directory {tmpdir} contains {native!r}; set TMPDIR to a plain path")
        if native == ".lp" and model.solver_name.upper() == "CBC":
            # CBC's LP writer keeps ~7 significant digits (optima moved by 1e-6 relative);
            # its MPS writer is exact, so go MPS -> HiGHS -> LP
            mps = os.path.join(tmpdir, "model.mps")
            model.write(mps)
            (src_mps,) = [os.path.join(tmpdir, f) for f in os.listdir(tmpdir)]
            conv = highs.new_model()
            conv.read(src_mps)
            conv.sense = model.sense  # CBC's MPS carries no sense
            conv.write(tmp)
            os.unlink(src_mps)
        else:
            model.write(tmp)
        produced = [os.path.join(tmpdir, f) for f in os.listdir(tmpdir)]
        if len(produced) != 1:
            raise Nn2mipError(f"writing {path}: the solver backend produced {sorted(map(os.path.basename, produced))}")
        src = produced[0]
        with (gzip.open if src.endswith(".gz") else open)(src, "rb") as fi:
            text = fi.read().decode("latin-1")
        maximize = model.sense == mip.MAXIMIZE
        text = _lp_with_portable_sections(text) if native == ".lp" else _mps_with_sense(text, maximize)
        ensure_parent(path)
        fd, staged = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=str(path.parent))
        os.chmod(staged, default_mode())  # mkstemp's 0600 is a temporary file's mode, not an output's
        with os.fdopen(fd, "wb") as fo:
            if fmt == ".mps.gz":
                with gzip.GzipFile(fileobj=fo, mode="wb") as gz:
                    gz.write(text.encode("latin-1"))
            else:
                fo.write(text.encode("latin-1"))
        os.replace(staged, path)
        staged = None
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
        if staged is not None and os.path.exists(staged):
            os.unlink(staged)
    return path


def _mps_with_sense(text: str, maximize: bool) -> str:
    """MPS text with an ``OBJSENSE MAX`` section before ``ROWS`` for a maximisation that lacks one."""
    lines = text.splitlines(keepends=True)
    if not maximize or any(ln.split()[:1] == ["OBJSENSE"] for ln in lines):
        return text
    at = next((i for i, ln in enumerate(lines) if ln.split()[:1] == ["ROWS"]), None)
    if at is None:
        raise Nn2mipError("the solver backend wrote an MPS file without a ROWS section")
    return "".join(lines[:at] + ["OBJSENSE\n", "    MAX\n"] + lines[at:])


_LP_SECTIONS = {"bin": "binaries", "gen": "generals", "semi": "semi-continuous"}


def _lp_with_portable_sections(text: str) -> str:
    """LP text whose integer sections every reader knows: ``bin``/``gen`` become
    ``binaries``/``generals``, and empty ones (and an empty ``semi``) are dropped."""
    lines = text.splitlines(keepends=True)
    heads = {i for i, ln in enumerate(lines) if ln.strip().lower() in _LP_SECTIONS and not ln[:1].isspace()}
    keywords = heads | {i for i, ln in enumerate(lines) if ln.strip().lower() == "end" and not ln[:1].isspace()}
    out = []
    for i, ln in enumerate(lines):
        if i in heads:
            nxt = i + 1
            if nxt >= len(lines) or nxt in keywords or not lines[nxt].strip():
                continue  # an empty section
            ln = _LP_SECTIONS[ln.strip().lower()] + "\n"
        out.append(ln)
    return "".join(out)
