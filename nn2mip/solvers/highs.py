"""What is particular to HiGHS: loading it (python-mip finds libhighs through the
``highsbox`` package; it cannot use ``highspy``'s module, which hides the C API) and its
options, whose types are read and values set through that C API."""

from __future__ import annotations

import logging
import sys

import mip

from nn2mip.errors import SolverError

#: HiGHS' option type codes
_TYPES = {0: "bool", 1: "int", 2: "double", 3: "string"}


def load() -> None:
    """Make libhighs findable for python-mip; SolverError saying how when highsbox is missing."""
    try:
        import highsbox  # noqa: F401 - python-mip finds libhighs through it
    except ImportError as exc:
        raise SolverError("solver 'highs' needs the highsbox package: pip install highsbox") from exc
    _import_mip_highs()


class _HighsFallbackNote(logging.Filter):
    """Drops python-mip's note that highspy's library has no C API and highsbox is used instead:
    nn2mip asks for highsbox on purpose. Its other messages (the fallback failing too) pass."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("HiGHS C API not accessible")


def _import_mip_highs() -> None:
    """Import ``mip.highs`` (which logs the note at import) with the note filtered out."""
    if "mip.highs" in sys.modules:
        return
    note = _HighsFallbackNote()
    highs_log = logging.getLogger("mip.highs")
    highs_log.addFilter(note)
    try:
        import mip.highs  # noqa: F401
    except Exception:  # python-mip's own error surfaces when the model is made
        pass
    finally:
        highs_log.removeFilter(note)


def new_model(name: str = "nn2mip") -> mip.Model:
    """An empty, quiet ``mip.Model`` on HiGHS; SolverError when HiGHS does not load."""
    load()
    try:
        model = mip.Model(name=name, solver_name="HIGHS")
    except Exception as exc:  # python-mip raises assorted types when the library does not load
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SolverError(f"solver 'highs' could not be loaded ({first}); it needs pip install highsbox. "
                          "Use solver='cbc' (embedded)") from exc
    model.verbose = 0
    return model


def option_kind(model: mip.Model | None, key: str) -> str | None:
    """The type of HiGHS option ``key`` (``"bool"``, ``"int"``, ``"double"`` or ``"string"``),
    or None when HiGHS has no option of that name; ``model``: a HiGHS model to ask, or None."""
    from mip import highs as mhighs

    if model is None or model.solver_name.upper() != "HIGHS":
        model = new_model()
    solver = model.solver
    t = mhighs.ffi.new("int*")
    if solver._lib.Highs_getOptionType(solver._model, key.encode("utf-8"), t) != 0:
        return None
    return _TYPES.get(int(t[0]), "string")


def set_option(model: mip.Model, key: str, val) -> None:
    """Set HiGHS option ``key`` on a HiGHS ``model``; SolverError when HiGHS refuses the value."""
    solver = model.solver
    setter = {bool: solver._set_bool_option_value, int: solver._set_int_option_value,
              float: solver._set_double_option_value}.get(type(val), solver._set_string_option_value)
    try:
        setter(key, int(val) if isinstance(val, bool) else val)
    except Exception as exc:
        raise SolverError(f"HiGHS refused option {key}={val!r} ({exc})") from exc


def highspy_threads_option(threads: int = 1) -> dict:
    """``{"threads": threads}`` for a highspy-based solve (appsi's HiGHS, a raw ``highspy.Highs``),
    or ``{}`` when this process's HiGHS scheduler already runs another thread count: the
    scheduler is process-wide and fixed by the first run, and HiGHS then refuses every run that
    asks for a different count (appsi reports ``TerminationCondition.unknown``)."""
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", int(threads))
    h.addVar(0.0, 1.0)
    return {"threads": int(threads)} if h.run() != highspy.HighsStatus.kError else {}
