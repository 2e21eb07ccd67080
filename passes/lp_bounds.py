"""LP-based bound tightening (opt-in): two LPs per still-unstable ReLU.

Nodes are visited in topological order while one LP is grown: every affine unit is a
column ``z`` bounded by its current ``[lb, ub]`` with the row ``z - sum W x = b``; every
unstable ReLU ``y = relu(z)`` gets the *triangle* relaxation (the convex hull of the ReLU
on ``[l, u]``, the LP relaxation of the paper's big-M with the binary eliminated):
``y >= 0, y >= z, y <= u (z - l) / (u - l)``. Stable units are exact: an ID unit is its
parent's column, a ZERO unit (or ``ub <= 0``) the constant 0. Before an affine node's
own columns and (dense) rows join the LP, each of its units that feeds an unstable ReLU
is maximised and minimised as ``W[i] @ x + b`` over the LP built so far (its parents'
columns), and the results (widened outward by ``tolerance`` to absorb the solver's
feasibility tolerance) are intersected with the unit's bounds; the node then joins the
LP with the tightened box. Each node first gets interval bounds from its (tightened)
parents, so later relaxations are tighter too. Units of an affine map of the inputs
alone need no LP: interval bounds of a box are exact there. Bounds only ever tighten.
Sparse edge matrices (convolutions) go into the LP as they are. A max unit ``y = max_j x_j``
joins as a column in its interval with the rows ``y >= x_j`` over its undominated
candidates (a sound relaxation; a window with one candidate is that candidate's column).

Backends: ``solver="highspy"`` (default; HiGHS through its Python API, warm-started primal
simplex after every objective change: 2.5-3x faster than python-mip here, which re-solves
from scratch) or ``"cbc"`` / ``"highs"``
through python-mip, rows built in bulk with ``mip.LinExpr(variables=, coeffs=)``.

Cost (measured on the shared 2-core machine): a dense 12-256-256-256-8 ReLU net on the box
+-1 needs 1024 LPs (layer 1 needs none), ~9 s for layer 2 and ~1 s per LP in layer 3
(dense 256x256 rows in the LP): ~500 s in all. Sparsified nets (tens of ReLUs) take well
under a second. Bound the work with ``time_limit`` / ``max_units``, or
``skip_proven_unstable=True`` when only the binary count matters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from nn2mip.errors import SolverError
from nn2mip.ir import ID, RELU, Graph, max_candidates
from nn2mip.passes.interval_bounds import node_interval, propagate
from nn2mip.pipeline import Pass

SOLVERS = ("highspy", "cbc", "highs")


class _HighspyLP:
    """The growing LP on highspy directly."""

    def __init__(self):
        try:
            import highspy
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise SolverError("lp_bounds with solver='highspy' needs the highspy package: "
                              "pip install highspy, or pass LpBounds(solver='cbc')") from exc
        self._hs = highspy
        self.h = highspy.Highs()
        self.h.setOptionValue("output_flag", False)
        # a new objective keeps the last basis primal feasible: primal simplex restarts from
        # it (measured 2.5x faster than HiGHS' default choice here)
        self.h.setOptionValue("simplex_strategy", 4)
        self.h.setOptionValue("presolve", "off")  # every solve restarts from the last basis
        # at the default 1e-7 tolerances the warm-started primal simplex once stopped at a point
        # 6 % past the true optimum (a looser bound than CBC's and HiGHS' own; tests/passes/
        # test_lp_bounds.py's backend agreement): tighter tolerances make it finish the job
        self.h.setOptionValue("primal_feasibility_tolerance", 1e-9)
        self.h.setOptionValue("dual_feasibility_tolerance", 1e-9)
        # one thread: simplex is serial here, and HiGHS' worker pool once hung (futex) in a
        # process that also loaded python-mip's HiGHS/CBC
        self.h.setOptionValue("threads", 1)
        self.n = 0
        self._last = None

    def add_cols(self, lb, ub) -> np.ndarray:
        k = len(lb)
        self.h.addCols(k, np.zeros(k), _inf(lb), _inf(ub), 0, np.zeros(k, np.int32),
                       np.zeros(0, np.int32), np.zeros(0))
        idx = np.arange(self.n, self.n + k)
        self.n += k
        return idx

    def add_rows(self, lo, hi, starts, cols, vals) -> None:
        self.h.addRows(len(lo), _inf(lo), _inf(hi), len(cols), np.asarray(starts, np.int32),
                       np.asarray(cols, np.int32), np.asarray(vals, float))

    def set_bounds(self, cols, lb, ub) -> None:
        """New bounds of existing columns (e.g. state constraints on a step's outputs)."""
        cols = np.asarray(cols, np.int32)
        self.h.changeColsBounds(len(cols), cols, _inf(lb), _inf(ub))

    def optimum(self, cols, coefs, sense: int, time_left: float) -> float | None:
        """min (sense=+1) or max (sense=-1) of ``coefs @ x[cols]``; None when not solved."""
        if self._last is not None:
            self.h.changeColsCost(len(self._last), self._last, np.zeros(len(self._last)))
        cols = np.asarray(cols, np.int32)
        self.h.changeColsCost(len(cols), cols, sense * np.asarray(coefs, float))
        self._last = cols
        self.h.setOptionValue("time_limit", max(float(time_left), 1e-3))
        if self.h.run() == self._hs.HighsStatus.kError and self.h.getModelStatus() == self._hs.HighsModelStatus.kNotset:
            # HiGHS refuses threads=1 once its process-wide scheduler was started with another
            # count (any earlier highspy solve in this process): every LP would fail and the
            # pass would silently tighten nothing. Take the scheduler as it is.
            self.h.setOptionValue("threads", 0)
            if self.h.run() == self._hs.HighsStatus.kError:
                raise SolverError("HiGHS (highspy) refused to solve the bound-tightening LP; "
                                  "use LpBounds(solver='cbc')")
        if self.h.getModelStatus() != self._hs.HighsModelStatus.kOptimal:
            return None
        return sense * self.h.getInfo().objective_function_value


class _MipLP:
    """The growing LP on python-mip (CBC or HiGHS)."""

    def __init__(self, solver: str):
        import mip

        self._mip = mip
        try:
            self.m = mip.Model(sense=mip.MINIMIZE, solver_name=mip.CBC if solver == "cbc" else mip.HIGHS)
        except Exception as exc:
            raise SolverError(f"python-mip could not load solver {solver!r}: {exc}. For HiGHS install "
                              "highsbox; or pass LpBounds(solver='highspy')") from exc
        self.m.verbose = 0
        self.m.threads = 1
        self.vars: list = []

    def add_cols(self, lb, ub) -> np.ndarray:
        start = len(self.vars)
        for lo, hi in zip(lb, ub):
            self.vars.append(self.m.add_var(lb=float(lo) if np.isfinite(lo) else -self._mip.INF,
                                            ub=float(hi) if np.isfinite(hi) else self._mip.INF))
        return np.arange(start, len(self.vars))

    def add_rows(self, lo, hi, starts, cols, vals) -> None:
        starts = list(starts) + [len(cols)]
        for r in range(len(lo)):
            s, e = starts[r], starts[r + 1]
            expr = self._mip.LinExpr(variables=[self.vars[j] for j in cols[s:e]], coeffs=list(vals[s:e]))
            if lo[r] == hi[r]:
                self.m.add_constr(expr == lo[r])
            else:
                if np.isfinite(lo[r]):
                    self.m.add_constr(expr >= lo[r])
                if np.isfinite(hi[r]):
                    self.m.add_constr(expr <= hi[r])

    def set_bounds(self, cols, lb, ub) -> None:
        for j, lo, hi in zip(cols, lb, ub):
            self.vars[j].lb = float(lo) if np.isfinite(lo) else -self._mip.INF
            self.vars[j].ub = float(hi) if np.isfinite(hi) else self._mip.INF

    def optimum(self, cols, coefs, sense: int, time_left: float) -> float | None:
        self.m.objective = self._mip.LinExpr(variables=[self.vars[j] for j in cols],
                                             coeffs=(sense * np.asarray(coefs, float)).tolist())
        status = self.m.optimize(max_seconds=max(float(time_left), 1e-3))
        if status != self._mip.OptimizationStatus.OPTIMAL:
            return None
        return sense * self.m.objective_value


def _inf(a) -> np.ndarray:
    return np.asarray(a, dtype=float)  # highspy takes +-inf as "no bound"


def _csr(blocks, size: int, lead_cols: np.ndarray, lead_val: float = 1.0):
    """Rows ``lead_val * z_i + sum_blocks W[i] @ x[cols]`` in CSR form (zero entries dropped)."""
    mats = [sp.csr_array(W) for W, _ in blocks] + [sp.eye_array(size, format="csr") * lead_val]
    cmap = np.concatenate([c for _, c in blocks] + [lead_cols]).astype(np.int64)
    M = sp.hstack(mats, format="coo")
    keep = M.data != 0
    r, j, v = M.row[keep].astype(np.int64), M.col[keep].astype(np.int64), M.data[keep]
    # an ID unit is its parent's column, so a node reading both gets one column twice: sum them
    r, c, v = _merge_duplicates(r, cmap[j], v)
    starts = np.searchsorted(r, np.arange(size))
    return starts, c, v


def _merge_duplicates(r, c, v):
    """Sum entries with the same (row, column); drop those that cancel to zero."""
    key = r.astype(np.int64) * (int(c.max(initial=0)) + 1) + c
    uniq, inv = np.unique(key, return_inverse=True)
    vals = np.bincount(inv, weights=v, minlength=uniq.size)
    keep = vals != 0
    width = int(c.max(initial=0)) + 1
    return (uniq // width)[keep], (uniq % width)[keep], vals[keep]


@dataclass
class LpBounds(Pass):
    """Tighten the pre-activation bounds of unstable ReLUs with two LPs each (see module doc).

    After a run, :attr:`stats` holds ``lps``, ``units`` (units optimised), ``tightened``
    (units whose bounds improved), ``stabilised`` (units whose pre-activation no longer
    straddles 0), ``seconds`` and ``stopped`` (``"time_limit"``, ``"max_units"`` or None).
    """

    name: ClassVar[str] = "lp_bounds"
    #: optimise at most this many units per run (in topological order); None: all
    max_units: int | None = None
    #: seconds for the whole run; units left when it runs out keep their bounds
    time_limit: float | None = None
    solver: str = "highspy"
    #: outward widening of every LP optimum, relative: v -/+ tolerance * (1 + |v|)
    tolerance: float = 1e-6
    #: a unit counts as tightened (``changed``) only when a bound moves by more than this
    #: fraction of its old width
    min_change: float = 1e-4
    #: tqdm progress over the units; None shows it on a terminal only
    progress: bool | None = None
    #: skip units that take both signs on ``samples`` random inputs (they cannot become
    #: stable): far fewer LPs, but their big-M bounds stay the interval ones
    skip_proven_unstable: bool = False
    samples: int = 256
    stats: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise SolverError(f"lp_bounds solver {self.solver!r} is unknown; choose one of {SOLVERS}")

    def new_lp(self):
        """An empty LP on this pass's backend (for :meth:`tighten_on`)."""
        return _HighspyLP() if self.solver == "highspy" else _MipLP(self.solver)

    def run(self, graph: Graph):
        graph, changed, _ = self.tighten_on(self.new_lp(), graph)
        return graph, changed

    def tighten_on(self, lp, graph: Graph, inputs: dict | None = None, outputs: bool = False):
        """Grow ``lp`` by ``graph`` (tightening its units on the way); returns ``(graph, changed,
        columns)`` with ``columns`` the LP column of every unit per node (-1: the constant 0).

        ``inputs`` maps input nodes to columns already in ``lp`` (e.g. an earlier horizon step's
        outputs and the plan's actions), so the LPs see the correlations of whatever built those
        columns instead of the input box alone; other input nodes join as fresh box columns.
        ``outputs=True`` also tightens every unit of the graph's affine outputs (e.g. the next
        state's bounds, which feed the next step).
        """
        from tqdm.auto import tqdm

        t0 = time.perf_counter()
        inputs = inputs or {}
        stats = dict(lps=0, units=0, tightened=0, stabilised=0, seconds=0.0, stopped=None)
        self.stats = stats
        changed = False
        col: dict[str, np.ndarray] = {}  # node -> LP column per unit, -1 = the constant 0
        box = set()  # input nodes that joined as a plain box
        total = sum(int(_unstable(graph, n).sum()) for n in graph.nx.nodes if graph.op(n) != "input")
        bar = tqdm(total=total, desc="lp_bounds", unit="unit", disable=(None if self.progress is None
                                                                          else not self.progress))
        stop = False
        seen = self._sample_signs(graph) if self.skip_proven_unstable else {}
        out_nodes = set(graph.outputs) if outputs else set()
        for n in graph.topo():
            d = graph.node(n)
            if d["op"] == "input":
                if n in inputs:
                    col[n] = np.asarray(inputs[n], dtype=np.int64)
                    if col[n].shape != (d["size"],):
                        raise ValueError(f"inputs[{n!r}] has {col[n].size} columns for {d['size']} units")
                else:
                    col[n] = lp.add_cols(d["lb"], d["ub"])
                    box.add(n)
                continue
            changed |= self._interval(graph, n)
            if d["op"] == "act":
                col[n] = self._add_act(lp, graph, n, col)
                continue
            if d["op"] == "max":
                col[n] = self._add_max(lp, graph, n, col)
                continue
            # the objective of unit i is W[i] @ parents + b: tighten before adding n's own rows,
            # so the LPs of this layer do not carry its (dense) rows
            terms = [(graph.weight(p, n)[:, col[p] >= 0], col[p][col[p] >= 0]) for p in graph.parents(n)]
            todo = _unstable(graph, n)
            if n in out_nodes:
                todo[:] = True
            if all(p in box for p in graph.parents(n)):
                todo[:] = False  # an affine map of a box: interval bounds are already exact
            if n in seen:
                todo &= ~seen[n]
            for i in np.flatnonzero(todo) if not stop else ():
                if self.max_units is not None and stats["units"] >= self.max_units:
                    stats["stopped"], stop = "max_units", True
                    break
                left = None if self.time_limit is None else self.time_limit - (time.perf_counter() - t0)
                if left is not None and left <= 0:
                    stats["stopped"], stop = "time_limit", True
                    break
                changed |= self._tighten(lp, d, i, terms, left, stats, both=n in out_nodes)
                bar.update(1)
            col[n] = lp.add_cols(d["lb"], d["ub"])
            starts, cols, vals = _csr([(-W, c) for W, c in terms], d["size"], col[n])
            lp.add_rows(d["bias"], d["bias"], starts, cols, vals)
        bar.close()
        changed |= propagate(graph)  # nodes after a stop, and act bounds, from the tightened ones
        stats["seconds"] = time.perf_counter() - t0
        return graph, changed, col

    def _interval(self, graph: Graph, n: str) -> bool:
        """Intersect ``n``'s bounds with the interval bounds of its (tightened) parents."""
        lo, hi = node_interval(graph, n)
        return _intersect(graph.node(n), lo, hi)

    def _add_act(self, lp, graph: Graph, n: str, col: dict) -> np.ndarray:
        d = graph.node(n)
        (p,) = graph.parents(n)
        pc = col[p]
        lo_, u = graph.node(p)["lb"], graph.node(p)["ub"]
        k = d["kinds"]
        out = np.full(d["size"], -1, dtype=np.int64)
        alias = (k == ID) | ((k == RELU) & (lo_ >= 0))
        out[alias] = pc[alias]
        relu = (k == RELU) & (lo_ < 0) & (u > 0) & (pc >= 0)  # a ReLU of the constant 0 stays -1
        idx = np.flatnonzero(relu)
        if idx.size == 0:
            return out
        y = lp.add_cols(np.zeros(idx.size), u[idx])
        out[idx] = y
        starts, cols, vals, lo, hi = [], [], [], [], []
        for j, i in enumerate(idx):
            starts.append(len(cols))  # y - z >= 0
            cols += [int(y[j]), int(pc[i])]
            vals += [1.0, -1.0]
            lo.append(0.0)
            hi.append(np.inf)
            if np.isfinite(lo_[i]) and np.isfinite(u[i]):  # (u - lo_) y - u z <= -u lo_
                starts.append(len(cols))
                cols += [int(y[j]), int(pc[i])]
                vals += [float(u[i] - lo_[i]), float(-u[i])]
                lo.append(-np.inf)
                hi.append(float(-u[i] * lo_[i]))
        lp.add_rows(np.asarray(lo), np.asarray(hi), starts, np.asarray(cols), np.asarray(vals))
        return out

    def _add_max(self, lp, graph: Graph, n: str, col: dict) -> np.ndarray:
        d = graph.node(n)
        (p,) = graph.parents(n)
        pc = col[p]
        ptr, idx = d["ptr"], d["idx"]
        cand = max_candidates(graph.node(p)["lb"], graph.node(p)["ub"], ptr, idx)
        count = np.add.reduceat(cand.astype(np.int64), ptr[:-1])
        out = np.full(d["size"], -1, dtype=np.int64)
        for w in np.flatnonzero(count == 1):
            (j,) = idx[ptr[w]:ptr[w + 1]][cand[ptr[w]:ptr[w + 1]]]
            out[w] = pc[j]
        multi = np.flatnonzero(count >= 2)
        if multi.size == 0:
            return out
        ys = lp.add_cols(d["lb"][multi], d["ub"][multi])
        out[multi] = ys
        starts, cols, vals = [], [], []
        for y, w in zip(ys.tolist(), multi.tolist()):
            for j in idx[ptr[w]:ptr[w + 1]][cand[ptr[w]:ptr[w + 1]]].tolist():
                if pc[j] < 0:  # the constant 0: y >= 0 is in y's interval already
                    continue
                starts.append(len(cols))  # y - x_j >= 0
                cols += [int(y), int(pc[j])]
                vals += [1.0, -1.0]
        if starts:
            k = len(starts)
            lp.add_rows(np.zeros(k), np.full(k, np.inf), starts, np.asarray(cols), np.asarray(vals))
        return out

    def _tighten(self, lp, d: dict, i: int, terms, left, stats, both: bool = False) -> bool:
        """Max then min of unit ``i`` (``terms``: its weights on LP columns); intersect. The min
        is skipped when the max is <= 0 (the ReLU is then off) unless ``both``."""
        stats["units"] += 1
        left = np.inf if left is None else left
        cols = np.concatenate([c for _, c in terms])
        coefs = np.concatenate([_row(W, i) for W, _ in terms])
        _, cols, coefs = _merge_duplicates(np.zeros(cols.size, np.int64), cols, coefs)
        b = d["bias"][i]
        lb0, ub0 = d["lb"][i], d["ub"][i]
        hi = lp.optimum(cols, coefs, -1, left)
        stats["lps"] += 1
        if hi is not None:
            hi += b
            d["ub"][i] = min(ub0, hi + self.tolerance * (1 + abs(hi)))
        if d["ub"][i] > 0 or both:
            lo = lp.optimum(cols, coefs, +1, left)
            stats["lps"] += 1
            if lo is not None:
                lo += b
                d["lb"][i] = max(lb0, lo - self.tolerance * (1 + abs(lo)))
        if d["lb"][i] > d["ub"][i]:  # tolerance noise on a (nearly) fixed unit
            d["lb"][i] = d["ub"][i] = 0.5 * (d["lb"][i] + d["ub"][i])
        # a change below min_change of the old width does not count: re-running to a fixpoint
        # would otherwise chase ever smaller gains through ever more LPs
        width = ub0 - lb0 if np.isfinite(ub0 - lb0) else np.inf
        step = self.min_change * width if np.isfinite(width) else 0.0
        better = bool(d["lb"][i] > lb0 + step or d["ub"][i] < ub0 - step)
        stats["tightened"] += int(better)
        stats["stabilised"] += int(not both and (d["lb"][i] >= 0 or d["ub"][i] <= 0))
        return bool(better)

    def _sample_signs(self, graph: Graph) -> dict:
        """Units whose pre-activation takes both signs on sampled inputs: provably unstable."""
        from nn2mip.pipeline import random_points

        vals = graph.evaluate_all(random_points(graph, n=self.samples, seed=0))
        return {n: (v > 0).any(0) & (v < 0).any(0) for n, v in vals.items()}


def _row(W, i: int) -> np.ndarray:
    """Row ``i`` of an edge matrix, dense."""
    return W[[i]].toarray().ravel() if sp.issparse(W) else W[i]


def _unstable(graph: Graph, n: str) -> np.ndarray:
    """Units of ``n`` that feed an unstable ReLU of one of its activation children."""
    d = graph.node(n)
    mask = np.zeros(d["size"], bool)
    for c in graph.children(n):
        if graph.op(c) == "act":
            mask |= graph.node(c)["kinds"] == RELU
    mask &= (d["lb"] < 0) & (d["ub"] > 0)
    for c in graph.children(n):
        if graph.op(c) == "max":  # the candidates of windows that still need binaries
            cd = graph.node(c)
            ptr, idx = cd["ptr"], cd["idx"]
            cand = max_candidates(d["lb"], d["ub"], ptr, idx)
            multi = np.repeat(np.add.reduceat(cand.astype(np.int64), ptr[:-1]) >= 2, np.diff(ptr))
            mask[idx[cand & multi]] = True
    return mask


def _intersect(d: dict, lo, hi) -> bool:
    new_lb, new_ub = np.maximum(lo, d["lb"]), np.minimum(hi, d["ub"])
    tol = 1e-9 * (1 + np.abs(new_lb))
    changed = bool(np.any(new_lb > d["lb"] + tol) or np.any(new_ub < d["ub"] - tol))
    d["lb"], d["ub"] = new_lb, new_ub
    return changed


__all__ = ["LpBounds", "SOLVERS"]
