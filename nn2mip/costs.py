"""Distance costs for the planner's objective, written linearly into a ``mip.Model``.

python-mip is linear, so:

* **L1** ``sum_t w_t sum_i c_i |s_ti - g_ti|`` is exact: one auxiliary ``e >= |s - g|`` per
  term (two rows).
* **L-infinity** ``sum_t w_t max_i c_i |s_ti - g_ti|`` is exact: one auxiliary per step.
* **squared L2** ``sum_t w_t sum_i c_i (s_ti - g_ti)^2`` is an *outer approximation*: each
  square ``d^2`` (``d = s - g`` in ``[dl, du]`` from the state's bounds) is replaced by
  ``q >= 2 b d - b^2`` for ``pieces`` evenly spaced breakpoints ``b`` in ``[dl, du]``.
  Tangents of a convex function lie below it, so the MIP objective is a lower bound of
  the true cost, exact when every ``d`` sits on a breakpoint; between two breakpoints
  ``Delta`` apart the error is at most ``(Delta / 2)^2`` per term. :class:`CostInfo`
  reports that worst case, and ``Solution.objective_exact`` the true cost of the plan.

Weights: ``w_t`` per step (``step_weights``), ``c_i`` per state dimension (``dim_weights``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mip
import numpy as np

from nn2mip.errors import MissingBoundsError, ShapeError

NORMS = ("l1", "linf", "l2sq")


@dataclass
class CostInfo:
    """What a cost added: its norm, auxiliary variables, and the l2sq approximation."""

    norm: str
    aux: list = field(default_factory=list)
    breakpoints: np.ndarray | None = None  # (T, d, pieces) for l2sq
    max_error: float = 0.0  # worst-case (true - MIP) objective gap of the l2sq approximation


def _expr(e):
    return e if isinstance(e, (mip.Var, mip.LinExpr)) else float(e)


def _check(exprs, goal, step_w, dim_w):
    exprs = np.asarray(exprs, dtype=object)
    if exprs.ndim != 2:
        raise ShapeError(f"cost expressions must be (steps, dims), got shape {exprs.shape}")
    T, d = exprs.shape
    goal = np.asarray(goal, dtype=float)
    if goal.shape == (d,):
        goal = np.broadcast_to(goal, (T, d))
    if goal.shape != (T, d):
        raise ShapeError(f"goal must have shape ({d},) or ({T}, {d}), got {goal.shape}")
    step_w = np.asarray(step_w, dtype=float)
    if step_w.shape not in ((), (T,)):
        raise ShapeError(f"step weights must be a scalar or have {T} entries, got shape {step_w.shape}")
    step_w = np.broadcast_to(step_w, (T,))
    dim_w = np.ones(d) if dim_w is None else np.asarray(dim_w, dtype=float)
    if dim_w.shape not in ((d,), ()):
        raise ShapeError(f"dim_weights must be a scalar or have {d} entries, got shape {dim_w.shape}")
    dim_w = np.broadcast_to(dim_w, (d,))
    if np.any(step_w < 0) or np.any(dim_w < 0):
        raise ShapeError("cost weights must be non-negative (a negative weight makes the cost non-convex)")
    return exprs, goal, step_w, dim_w


def l1_cost(model: mip.Model, exprs, goal, step_weights=1.0, dim_weights=None, prefix="cost_"):
    """Exact weighted L1 distance; returns ``(LinExpr, CostInfo)``."""
    exprs, goal, sw, dw = _check(exprs, goal, step_weights, dim_weights)
    info = CostInfo("l1")
    variables, coeffs, const = [], [], 0.0
    for t, i in np.ndindex(exprs.shape):
        w = sw[t] * dw[i]
        if w == 0:
            continue
        s = _expr(exprs[t, i])
        if isinstance(s, float):
            const += w * abs(s - goal[t, i])
            continue
        e = model.add_var(name=f"{prefix}l1_{t}_{i}", lb=0.0)
        model.add_constr(e - s >= -goal[t, i])
        model.add_constr(e + s >= goal[t, i])
        info.aux.append(e)
        variables.append(e)
        coeffs.append(w)
    return mip.LinExpr(variables=variables, coeffs=coeffs, const=const), info


def linf_cost(model: mip.Model, exprs, goal, step_weights=1.0, dim_weights=None, prefix="cost_"):
    """Exact weighted L-infinity distance summed over steps; returns ``(LinExpr, CostInfo)``."""
    exprs, goal, sw, dw = _check(exprs, goal, step_weights, dim_weights)
    info = CostInfo("linf")
    variables, coeffs = [], []
    for t in range(exprs.shape[0]):
        if sw[t] == 0:
            continue
        m = model.add_var(name=f"{prefix}linf_{t}", lb=0.0)
        for i in range(exprs.shape[1]):
            if dw[i] == 0:
                continue
            s = _expr(exprs[t, i])
            model.add_constr(m - dw[i] * (s - goal[t, i]) >= 0)
            model.add_constr(m + dw[i] * (s - goal[t, i]) >= 0)
        info.aux.append(m)
        variables.append(m)
        coeffs.append(sw[t])
    return mip.LinExpr(variables=variables, coeffs=coeffs), info


def l2sq_breakpoints(lo: float, hi: float, pieces: int) -> np.ndarray:
    """Evenly spaced breakpoints of ``d`` in ``[lo, hi]`` (one point when ``lo == hi``)."""
    if hi - lo <= 0:
        return np.array([lo])
    return np.linspace(lo, hi, max(int(pieces), 2))


def l2sq_cost(model: mip.Model, exprs, goal, lo, hi, step_weights=1.0, dim_weights=None, pieces: int = 8,
              prefix="cost_"):
    """Squared L2 by tangent planes (a lower bound, exact at breakpoints).

    ``lo``/``hi`` (same shape as ``exprs``) bound each expression; they must be finite.
    Returns ``(LinExpr, CostInfo)`` with the breakpoints and the worst-case error.
    """
    exprs, goal, sw, dw = _check(exprs, goal, step_weights, dim_weights)
    T, d = exprs.shape
    lo = np.broadcast_to(np.asarray(lo, dtype=float), (T, d))
    hi = np.broadcast_to(np.asarray(hi, dtype=float), (T, d))
    info = CostInfo("l2sq")
    bps = np.full((T, d, max(int(pieces), 2)), np.nan)
    variables, coeffs, const = [], [], 0.0
    for t, i in np.ndindex(T, d):
        w = sw[t] * dw[i]
        if w == 0:
            continue
        s = _expr(exprs[t, i])
        if isinstance(s, float):
            const += w * (s - goal[t, i]) ** 2
            continue
        if not (np.isfinite(lo[t, i]) and np.isfinite(hi[t, i])):
            raise MissingBoundsError(f"l2sq cost: state {t}, dimension {i} has an infinite bound; the tangent "
                                     "approximation needs finite state bounds (pass state_bounds=)")
        b = l2sq_breakpoints(lo[t, i] - goal[t, i], hi[t, i] - goal[t, i], pieces)
        bps[t, i, :b.size] = b
        q = model.add_var(name=f"{prefix}l2_{t}_{i}", lb=0.0)
        for bk in b:
            # q >= 2 b (s - g) - b^2
            model.add_constr(q - 2.0 * bk * s >= -2.0 * bk * goal[t, i] - bk * bk)
        if b.size > 1:
            info.max_error += w * ((b[1] - b[0]) / 2.0) ** 2
        info.aux.append(q)
        variables.append(q)
        coeffs.append(w)
    info.breakpoints = bps
    return mip.LinExpr(variables=variables, coeffs=coeffs, const=const), info


def exact_cost(values, goal, norm: str, step_weights=1.0, dim_weights=None) -> float:
    """The true cost of state values ``(T, d)`` (numpy), for any of :data:`NORMS`."""
    values = np.asarray(values, dtype=float)
    _, goal, sw, dw = _check(np.empty(values.shape, dtype=object), goal, step_weights, dim_weights)
    diff = np.abs(values - goal) * dw
    if norm == "l1":
        per = diff.sum(1)
    elif norm == "linf":
        per = diff.max(1) if diff.shape[1] else np.zeros(diff.shape[0])
    elif norm == "l2sq":
        per = (dw * (values - goal) ** 2).sum(1)
    else:
        raise ShapeError(f"unknown norm {norm!r}; use one of {NORMS}")
    return float((sw * per).sum())


def add_cost(model, exprs, goal, norm, lo=None, hi=None, step_weights=1.0, dim_weights=None, pieces=8):
    """Dispatch on ``norm``; returns ``(LinExpr, CostInfo)``."""
    if norm == "l1":
        return l1_cost(model, exprs, goal, step_weights, dim_weights)
    if norm == "linf":
        return linf_cost(model, exprs, goal, step_weights, dim_weights)
    if norm == "l2sq":
        return l2sq_cost(model, exprs, goal, lo, hi, step_weights, dim_weights, pieces)
    raise ShapeError(f"unknown norm {norm!r}; use one of {NORMS}")
