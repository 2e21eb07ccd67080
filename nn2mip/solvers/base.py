"""What every solve shares: the answer (:class:`SolveResult`), python-mip's status names,
and :func:`no_cyclic_gc` around python-mip's cffi calls."""

from __future__ import annotations

import contextlib
import gc
import math
from dataclasses import dataclass, field

import mip

#: python-mip's status -> the status names of a SolveResult
STATUS = {
    mip.OptimizationStatus.OPTIMAL: "optimal",
    mip.OptimizationStatus.FEASIBLE: "feasible",
    mip.OptimizationStatus.INFEASIBLE: "infeasible",
    mip.OptimizationStatus.INT_INFEASIBLE: "infeasible",
    mip.OptimizationStatus.NO_SOLUTION_FOUND: "no_solution",
    mip.OptimizationStatus.UNBOUNDED: "unbounded",
    mip.OptimizationStatus.ERROR: "error",
    mip.OptimizationStatus.CUTOFF: "no_solution",
}


@dataclass
class SolveResult:
    """Raw outcome of :func:`solve_model`: status, values by column index, objective, bound."""

    status: str
    x: list | None = None
    objective: float = math.nan
    best_bound: float = math.nan
    seconds: float = 0.0
    message: str = ""
    extra: dict = field(default_factory=dict)
    #: where ``best_bound`` comes from: ``"solver"`` (the solver's proven bound),
    #: ``"lp_relaxation"`` (the solver stopped before proving one: the LP relaxation's
    #: optimum), or ``""`` (no bound)
    bound_source: str = ""

    @property
    def gap(self) -> float:
        """Relative gap ``|objective - bound| / max(|objective|, 1e-10)`` (NaN without both)."""
        if not (math.isfinite(self.objective) and math.isfinite(self.best_bound)):
            return math.nan
        return abs(self.objective - self.best_bound) / max(abs(self.objective), 1e-10)


@contextlib.contextmanager
def no_cyclic_gc():
    """Keep Python's cyclic garbage collector from running inside python-mip's cffi calls.

    cffi parses C type strings under a non-reentrant lock (``ffi.callback``/``ffi.new``). If
    the collector runs there and finalises an old ``mip.Model`` (they sit in reference
    cycles), ``SolverCbc.__del__`` needs the same lock and the process deadlocks — seen here
    in a closed MPC loop that rebuilds programs. The collector runs again right after.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
