"""Distance costs written linearly into a ``mip.Model``: the one MIP cost model.

Both ``Program.minimize_distance`` and the planners' :class:`nn2mip.control.costs.Cost`
(:class:`~nn2mip.control.mip.MIPPlanner`) write their objective with these functions.
python-mip is linear, so:

* **L1** ``sum_t w_t sum_i c_i |s_ti - g_ti|`` is exact: one auxiliary ``e >= |s - g|`` per
  term (two rows).
* **L-infinity** ``sum_t w_t max_i c_i |s_ti - g_ti|`` is exact: one auxiliary per step.
* **squared L2** ``sum_t w_t sum_i c_i (s_ti - g_ti)^2`` is an *outer approximation*: each
  square ``d^2`` (``d = s - g`` in ``[dl, du]``) is replaced by ``q >= 2 b d - b^2`` for
  ``breakpoints`` evenly spaced points ``b`` in ``[dl, du]`` (one tangent plane each;
  :data:`DEFAULT_BREAKPOINTS` unless told). Tangents of a convex function lie below it, so
  the MIP objective is a lower bound of the true cost, exact when every ``d`` sits on a
  breakpoint; between two breakpoints ``Delta`` apart the error is at most ``(Delta / 2)^2``
  per term. :class:`CostInfo` reports that worst case, and ``Solution.objective_exact`` the
  true cost of the plan.

The goal ``g`` is numbers, or ``mip.Var`` s whose bounds hold it (so a new goal only moves
those bounds, no rebuild). The range ``[dl, du]`` of ``d`` comes from the bounds ``lo, hi``
of ``s`` (numeric goal: ``[lo - g, hi - g]``) or is given as ``diff_bounds``.

Weights: ``w_t`` per step (``step_weights``), ``c_i`` per state dimension (``dim_weights``).
:func:`exact_cost` is the true cost of numeric values, the same function the torch cost of
the samplers (:meth:`nn2mip.control.costs.Cost.torch`) computes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mip
import numpy as np

from nn2mip.errors import MissingBoundsError, ShapeError

NORMS = ("l1", "linf", "l2sq")

#: tangent planes per squared term of the l2sq cost, unless a caller asks for another number;
#: odd, so a symmetric range ``[-w, w]`` of ``s - g`` has a breakpoint (an exact cost) at 0
DEFAULT_BREAKPOINTS = 17


@dataclass
class CostInfo:
    """What a cost added: its norm, auxiliary variables, and the l2sq approximation."""

    norm: str
    aux: list = field(default_factory=list)
    breakpoints: np.ndarray | None = None  # (T, d, breakpoints) where the l2sq tangents touch (NaN: none)
    max_error: float = 0.0  # worst-case (true - MIP) objective gap of the l2sq approximation


def _is_expr(e) -> bool:
    return isinstance(e, (mip.Var, mip.LinExpr))


def _expr(e):
    return e if _is_expr(e) else float(e)


def _goal_array(goal, T: int, d: int) -> np.ndarray:
    """``goal`` as a ``(T, d)`` array: floats, or an object array where it holds variables."""
    arr = np.asarray(goal, dtype=object)
    if not any(_is_expr(g) for g in arr.ravel()):
        arr = np.asarray(goal, dtype=float)
    if arr.shape == (d,):
        arr = np.broadcast_to(arr, (T, d))
    if arr.shape != (T, d):
        raise ShapeError(f"goal must have shape ({d},) or ({T}, {d}), got {arr.shape}")
    return arr


def _check(exprs, goal, step_w, dim_w):
    exprs = np.asarray(exprs, dtype=object)
    if exprs.ndim != 2:
        raise ShapeError(f"cost expressions must be (steps, dims), got shape {exprs.shape}")
    T, d = exprs.shape
    goal = _goal_array(goal, T, d)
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


def _diff(s, g):
    """``s - g``: a float when both are numbers, else a linear expression."""
    if _is_expr(s) or _is_expr(g):
        return _expr(s) - _expr(g)
    return float(s) - float(g)


def l1_cost(model: mip.Model, exprs, goal, step_weights=1.0, dim_weights=None, prefix="cost_"):
    """Exact weighted L1 distance; returns ``(LinExpr, CostInfo)``."""
    exprs, goal, sw, dw = _check(exprs, goal, step_weights, dim_weights)
    info = CostInfo("l1")
    variables, coeffs, const = [], [], 0.0
    for t, i in np.ndindex(exprs.shape):
        w = sw[t] * dw[i]
        if w == 0:
            continue
        diff = _diff(exprs[t, i], goal[t, i])
        if isinstance(diff, float):
            const += w * abs(diff)
            continue
        e = model.add_var(name=f"{prefix}l1_{t}_{i}", lb=0.0)
        model.add_constr(e - diff >= 0)
        model.add_constr(e + diff >= 0)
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
            diff = _diff(exprs[t, i], goal[t, i])
            model.add_constr(m - dw[i] * diff >= 0)
            model.add_constr(m + dw[i] * diff >= 0)
        info.aux.append(m)
        variables.append(m)
        coeffs.append(sw[t])
    return mip.LinExpr(variables=variables, coeffs=coeffs), info


def l2sq_breakpoints(lo: float, hi: float, breakpoints: int = DEFAULT_BREAKPOINTS) -> np.ndarray:
    """``breakpoints`` evenly spaced points of ``d`` in ``[lo, hi]`` (one point when ``lo == hi``)."""
    if hi - lo <= 0:
        return np.array([lo])
    return np.linspace(lo, hi, max(int(breakpoints), 2))


def _diff_range(lo, hi, goal, diff_bounds, T: int, d: int):
    """The ``(T, d)`` range of ``s - g`` the tangent planes span."""
    if diff_bounds is not None:
        dlo, dhi = diff_bounds
        return (np.broadcast_to(np.asarray(dlo, dtype=float), (T, d)),
                np.broadcast_to(np.asarray(dhi, dtype=float), (T, d)))
    if lo is None or hi is None:
        raise MissingBoundsError("the l2sq cost places its tangent planes on the range of s - goal: pass the "
                                 "bounds lo=, hi= of the states, or diff_bounds=(lo, hi) of s - goal")
    if goal.dtype == object:
        raise MissingBoundsError("with goal variables the l2sq cost needs diff_bounds=(lo, hi), the range of "
                                 "s - goal (the goal's value is not known when the rows are written)")
    lo = np.broadcast_to(np.asarray(lo, dtype=float), (T, d))
    hi = np.broadcast_to(np.asarray(hi, dtype=float), (T, d))
    return lo - goal, hi - goal


def l2sq_cost(model: mip.Model, exprs, goal, lo=None, hi=None, step_weights=1.0, dim_weights=None,
              breakpoints: int = DEFAULT_BREAKPOINTS, prefix="cost_", diff_bounds=None):
    """Squared L2 by tangent planes (a lower bound, exact at breakpoints).

    ``lo``/``hi`` (same shape as ``exprs``, or broadcastable) bound each expression, or
    ``diff_bounds = (lo, hi)`` bounds ``exprs - goal`` directly (needed when the goal is
    variables); they must be finite. Returns ``(LinExpr, CostInfo)`` with the breakpoints
    and the worst-case error.
    """
    exprs, goal, sw, dw = _check(exprs, goal, step_weights, dim_weights)
    T, d = exprs.shape
    dlo, dhi = _diff_range(lo, hi, goal, diff_bounds, T, d)
    info = CostInfo("l2sq")
    bps = np.full((T, d, max(int(breakpoints), 2)), np.nan)
    variables, coeffs, const = [], [], 0.0
    for t, i in np.ndindex(T, d):
        w = sw[t] * dw[i]
        if w == 0:
            continue
        diff = _diff(exprs[t, i], goal[t, i])
        if isinstance(diff, float):
            const += w * diff ** 2
            continue
        if not (np.isfinite(dlo[t, i]) and np.isfinite(dhi[t, i])):
            raise MissingBoundsError(f"l2sq cost: state {t}, dimension {i} has an infinite bound; the tangent "
                                     "approximation needs finite state bounds (pass state_bounds=)")
        b = l2sq_breakpoints(dlo[t, i], dhi[t, i], breakpoints)
        bps[t, i, :b.size] = b
        q = model.add_var(name=f"{prefix}l2_{t}_{i}", lb=0.0)
        for bk in b:
            # q >= 2 b d - b^2: the tangent of d^2 at b
            model.add_constr(q - 2.0 * bk * diff + bk * bk >= 0)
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


def add_cost(model, exprs, goal, norm, lo=None, hi=None, step_weights=1.0, dim_weights=None,
             breakpoints: int = DEFAULT_BREAKPOINTS, prefix="cost_", diff_bounds=None):
    """Dispatch on ``norm``; returns ``(LinExpr, CostInfo)``. ``lo``, ``hi``, ``diff_bounds``
    and ``breakpoints`` matter for ``"l2sq"`` only (see :func:`l2sq_cost`)."""
    if norm == "l1":
        return l1_cost(model, exprs, goal, step_weights, dim_weights, prefix)
    if norm == "linf":
        return linf_cost(model, exprs, goal, step_weights, dim_weights, prefix)
    if norm == "l2sq":
        return l2sq_cost(model, exprs, goal, lo, hi, step_weights, dim_weights, breakpoints, prefix, diff_bounds)
    raise ShapeError(f"unknown norm {norm!r}; use one of {NORMS}")
