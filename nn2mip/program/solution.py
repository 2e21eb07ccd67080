"""What a solve returns: :class:`Solution`; the model sizes: :class:`Stats`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mip
import numpy as np


@dataclass
class Solution:
    """The outcome of ``Program.solve``; arrays are NaN when there is no solution.

    ``status`` is one of ``"optimal"`` (the solver proved the incumbent optimal within the
    relative ``gap`` asked for, python-mip's 1e-4 by default), ``"feasible"`` (a limit
    stopped the search with an incumbent), ``"infeasible"``, ``"no_solution"`` (stopped
    without an incumbent), ``"unbounded"``, ``"error"`` (``message`` says why).
    ``objective`` is the MIP objective of the incumbent; ``objective_exact`` the true cost of
    the plan (differs from ``objective`` only for the l2sq approximation); ``best_bound`` a
    proven bound of the optimum and ``bound_source`` where it comes from: ``"solver"`` (the
    solver's dual bound), ``"lp_relaxation"`` (the solver stopped before proving a bound —
    CBC inside its root node — so it is the LP relaxation's optimum), or ``""`` (none,
    ``best_bound`` NaN); ``gap`` the relative gap between ``objective`` and ``best_bound``.
    """

    status: str
    objective: float = math.nan
    best_bound: float = math.nan
    gap: float = math.nan
    seconds: float = 0.0
    solver: str = ""
    message: str = ""
    objective_exact: float = math.nan
    states: np.ndarray | None = None
    actions: np.ndarray | None = None
    inputs: np.ndarray | None = None
    outputs: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    bound_source: str = ""

    @property
    def ok(self) -> bool:
        """Whether there is a solution (optimal or feasible)."""
        return self.status in ("optimal", "feasible")


class Stats(dict):
    """A dict of model sizes; calling it returns itself (both ``prog.stats`` and ``prog.stats()`` read)."""

    def __call__(self) -> "Stats":
        return self


def values_of(exprs: np.ndarray, x) -> np.ndarray:
    """Values of an object array of Var / LinExpr / float given column values ``x``."""
    out = np.full(exprs.shape, np.nan)
    for idx, e in np.ndenumerate(exprs):
        if isinstance(e, mip.Var):
            out[idx] = np.nan if x is None else x[e.idx]
        elif isinstance(e, mip.LinExpr):
            out[idx] = np.nan if x is None else e.const + sum(c * x[v.idx] for v, c in e.expr.items())
        else:
            out[idx] = float(e)
    return out
