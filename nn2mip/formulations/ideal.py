"""The ideal formulation of a ReLU over a box (Anderson, Huchette, Ma, Tjandraatmadja and
Vielma, "Strong mixed-integer programming formulations for trained neural networks",
Math. Programming 2020), added as cutting planes on top of big-M.

For ``y = max(0, w.x + b)`` with ``x`` in the box ``[L, U]`` and the binary ``z`` (1 where the
unit is active), orient the bounds by the weight's sign: ``L̆_i = L_i, Ŭ_i = U_i`` where
``w_i >= 0`` and swapped where ``w_i < 0``, so ``w_i L̆_i <= w_i x_i <= w_i Ŭ_i``. Then for
every subset ``I`` of the inputs

    y <= sum_{i in I} w_i (x_i - L̆_i (1 - z)) + (b + sum_{i not in I} w_i Ŭ_i) z

is valid (at ``z = 0`` the right side is ``sum_I w_i (x_i - L̆_i) >= 0 = y``; at ``z = 1`` it is
``w.x + b + sum_{not I} w_i (Ŭ_i - x_i) >= y``), and with the big-M rows these describe the
convex hull (the paper's Theorem 1). The right side is a sum of one term per input, so the most
violated inequality at a point ``(x*, y*, z*)`` takes ``i`` into ``I`` exactly where its term
there is the smaller one — ``w_i (x*_i - L̆_i (1 - z*)) < w_i Ŭ_i z*`` — linear time per unit
(the paper's Proposition 13). :func:`separate` does this for all units at once.

The box is read from the model's variable bounds at separation time, so cuts are valid for the
model as it stands; programs drop them before the next solve (the bounds may change).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mip
import numpy as np
import scipy.sparse as sp

from nn2mip.formulations.base import CutReport, Formulation


@dataclass
class ReluUnits:
    """The unstable ReLUs of one or more emitted graphs in CSR form: unit ``k`` has output column
    ``y[k]``, binary column ``z[k]``, bias ``b[k]`` and inputs ``cols[starts[k]:starts[k+1]]`` with
    weights ``w[starts[k]:starts[k+1]]`` (model column indices)."""

    y: np.ndarray
    z: np.ndarray
    b: np.ndarray
    starts: np.ndarray
    cols: np.ndarray
    w: np.ndarray

    @property
    def size(self) -> int:
        return int(self.y.size)


def relu_units(records) -> ReluUnits:
    """Collect the unstable ReLUs whose pre-activation is an emitted affine row (records made
    with ``keep_rows=True``); a ReLU fed straight by an input has one input, and big-M is
    already its convex hull."""
    ys, zs, bs, counts, cols, ws = [], [], [], [], [], []
    for rec in records:
        for act, (units, bins) in rec.binaries.items():
            parent = rec.parents.get(act)
            if parent not in rec.affine:
                continue
            live, colidx, rows, bias = rec.affine[parent]
            where = {int(j): r for r, j in enumerate(live)}
            V = rec.values[act][0]
            for j, a in zip(units, bins):
                r = where[int(j)]
                if sp.issparse(rows):  # a convolution's rows, CSR
                    nz = rows.indices[rows.indptr[r]:rows.indptr[r + 1]]
                    wr = rows.data[rows.indptr[r]:rows.indptr[r + 1]]
                else:
                    nz = np.flatnonzero(rows[r])
                    wr = rows[r, nz]
                ys.append(V[j].idx)
                zs.append(a.idx)
                bs.append(bias[r])
                counts.append(nz.size)
                cols.append(colidx[nz])
                ws.append(wr)
    starts = np.zeros(len(counts) + 1, dtype=np.int64)
    starts[1:] = np.cumsum(counts)
    return ReluUnits(np.asarray(ys, np.int64), np.asarray(zs, np.int64), np.asarray(bs, float), starts,
                     _concat(cols, np.int64), _concat(ws, float))


def _concat(parts, dtype):
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


def oriented_bounds(w, lo, hi):
    """``(L̆, Ŭ)``: the input bounds oriented by the weights' signs (``w L̆ <= w x <= w Ŭ``)."""
    neg = w < 0
    return np.where(neg, hi, lo), np.where(neg, lo, hi)


def separate(units: ReluUnits, x: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """The most violated ideal inequality of every unit at the point ``x`` (all model columns),
    with the box ``[lo, hi]`` (per model column). Returns ``(violation, in_I)``: per unit
    ``y* - min_I rhs(I)``, and per nonzero whether its input is in the minimising ``I``."""
    w = units.w
    L, U = oriented_bounds(w, lo[units.cols], hi[units.cols])
    k_of = np.repeat(np.arange(units.size), np.diff(units.starts))
    zs = x[units.z][k_of]
    in_term = w * (x[units.cols] - L * (1.0 - zs))
    out_term = w * U * zs
    in_I = in_term < out_term
    per = np.where(in_I, in_term, out_term)
    rhs = np.zeros(units.size)
    np.add.at(rhs, k_of, per)
    rhs += units.b * x[units.z]
    return x[units.y] - rhs, in_I


def cut_row(units: ReluUnits, k: int, in_I: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Unit ``k``'s inequality for the subset ``in_I`` (per its nonzeros) as
    ``(columns, coefficients, rhs)`` of ``sum coef * var <= rhs``:
    ``y - sum_I w_i x_i - (b + sum_I w_i L̆_i + sum_{not I} w_i Ŭ_i) z <= -sum_I w_i L̆_i``."""
    s, e = units.starts[k], units.starts[k + 1]
    cols, w, inside = units.cols[s:e], units.w[s:e], in_I
    L, U = oriented_bounds(w, lo[cols], hi[cols])
    z_coef = -(units.b[k] + np.sum(w[inside] * L[inside]) + np.sum(w[~inside] * U[~inside]))
    columns = np.concatenate([[units.y[k]], cols[inside], [units.z[k]]])
    coefs = np.concatenate([[1.0], -w[inside], [z_coef]])
    return columns, coefs, float(-np.sum(w[inside] * L[inside]))


def _lp(model: mip.Model) -> mip.OptimizationStatus:
    if model.solver_name.upper() == "CBC":
        from nn2mip.solvers.cbc import _quiet_stdout  # CLP prints its log even when quiet

        with _quiet_stdout():
            return model.optimize(relax=True)
    return model.optimize(relax=True)


class Ideal(Formulation):
    """Big-M plus the ideal inequalities, separated at the root LP in rounds before a solve.

    Args:
        rounds: separation rounds at most (each one LP solve and one cut per violated unit).
        time_budget: seconds for the loop at most (also at most ``budget_share`` of a solve's
            time limit).
        tolerance: a cut is added where it cuts the LP point off by more than this.
        budget_share: the share of a solve's time limit the loop may take.
        prune: drop the cuts not binding at the last LP point (the root bound stays; the
            search's LPs get smaller: on random 4-32-32-1 nets this halved the CPU time of
            the search that followed).
    """

    name = "ideal"
    keeps_rows = True

    def __init__(self, rounds: int = 20, time_budget: float = 2.0, tolerance: float = 1e-6,
                 budget_share: float = 0.3, prune: bool = True):
        self.rounds, self.time_budget, self.tolerance = int(rounds), float(time_budget), float(tolerance)
        self.budget_share, self.prune = float(budget_share), bool(prune)

    def __repr__(self):
        return f"Ideal(rounds={self.rounds}, time_budget={self.time_budget}, tolerance={self.tolerance})"

    def strengthen(self, model, records, time_limit=None):
        units = relu_units(records)
        report = CutReport()
        if units.size == 0:
            return [], report
        budget = self.time_budget if time_limit is None else min(self.time_budget, self.budget_share * time_limit)
        t0 = time.perf_counter()
        mvars = model.vars
        lo = np.array([v.lb for v in mvars])
        hi = np.array([v.ub for v in mvars])
        # a cut needs a finite box on every input of its unit
        box_ok = np.isfinite(lo) & np.isfinite(hi) & (np.abs(lo) < mip.INF) & (np.abs(hi) < mip.INF)
        k_of = np.repeat(np.arange(units.size), np.diff(units.starts))
        usable = np.ones(units.size, dtype=bool)
        np.logical_and.at(usable, k_of, box_ok[units.cols])
        added = []
        for r in range(self.rounds + 1):
            status = _lp(model)
            report.lp_status = status.name
            if status != mip.OptimizationStatus.OPTIMAL:
                break
            report.bounds.append(float(model.objective_value))
            if r == self.rounds or time.perf_counter() - t0 > budget:
                break
            x = np.array([v.x for v in mvars], dtype=float)
            viol, in_I = separate(units, x, lo, hi)
            pick = np.flatnonzero(usable & (viol > self.tolerance))
            for k in pick.tolist():
                s, e = units.starts[k], units.starts[k + 1]
                cols, coefs, rhs = cut_row(units, k, in_I[s:e], lo, hi)
                expr = mip.LinExpr(variables=[mvars[int(c)] for c in cols], coeffs=coefs.tolist(),
                                   const=-rhs, sense=mip.LESS_OR_EQUAL)
                added.append(model.add_constr(expr, name=f"ideal_r{r}_{k}"))
            report.cuts_per_round.append(int(pick.size))
            if pick.size == 0:
                break
        if self.prune and added and report.lp_status == "OPTIMAL":
            # the loop ends on a solved LP with every cut in it: the slack ones do not make its bound
            slack = [c.slack for c in added]
            loose = [c for c, sl in zip(added, slack) if sl is not None and abs(sl) > self.tolerance]
            if loose:
                model.remove(loose)
                added = [c for c in added if c.idx >= 0]
        report.kept = len(added)
        report.seconds = time.perf_counter() - t0
        return added, report
