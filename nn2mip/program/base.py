"""What both programs share: building and rebuilding the model (with the constraint
builders and objective that survive a rebuild), solve, write, warm starts."""

from __future__ import annotations

from pathlib import Path

import mip
import numpy as np

from nn2mip.emit import EmitRecord
from nn2mip.errors import Nn2mipError, ShapeError
from nn2mip.formulations import get_formulation
from nn2mip.ir import Graph
from nn2mip.program.solution import Solution, Stats
from nn2mip.solvers import (
    SolveResult,
    backend,
    check_limits,
    no_cyclic_gc,
    solve_model,
    solver_info,
    write_model,
)


def bounds_pair(bounds, size: int, what: str):
    """``bounds = (lo, hi)`` (scalars or ``size`` entries) as two float arrays, ``(-inf, inf)`` for
    None; a ShapeError naming ``what`` when they do not fit or ``lo > hi`` somewhere."""
    if bounds is None:
        return np.full(size, -np.inf), np.full(size, np.inf)
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ShapeError(f"{what} must be a pair (lo, hi) of scalars or length-{size} arrays") from None
    try:
        lo = np.broadcast_to(np.asarray(lo, dtype=float), (size,)).copy()
        hi = np.broadcast_to(np.asarray(hi, dtype=float), (size,)).copy()
    except ValueError:
        raise ShapeError(f"{what}: lo and hi must be scalars or have {size} entries, got shapes "
                         f"{np.shape(lo)} and {np.shape(hi)}") from None
    for label, a in (("lower", lo), ("upper", hi)):
        if np.isnan(a).any():
            raise ShapeError(f"{what}: {label} bound of entry {int(np.argmax(np.isnan(a)))} is NaN; give numbers "
                             "(an unbounded side is -inf / inf)")
    if np.any(lo == np.inf) or np.any(hi == -np.inf):
        i = int(np.argmax((lo == np.inf) | (hi == -np.inf)))
        raise ShapeError(f"{what}: entry {i} has bounds [{lo[i]}, {hi[i]}], which no number lies in")
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise ShapeError(f"{what}: entry {i} has lower bound {lo[i]} above upper bound {hi[i]}")
    return lo, hi


def finite(values, what: str) -> np.ndarray:
    """``values`` as a float array, or ShapeError naming the first NaN / infinite entry."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{what} must be numbers, got {type(values).__name__}") from None
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f" at index {idx[0] if len(idx) == 1 else idx}" if idx else ""
        raise ShapeError(f"{what} must be finite, got {arr[idx] if idx else float(arr)}{where}")
    return arr


def mip_bound(v: float) -> float:
    """A bound as python-mip takes it: an infinite one becomes ``+-mip.INF``."""
    return float(v) if np.isfinite(v) else (mip.INF if v > 0 else -mip.INF)


def record_start(graph: Graph, rec: EmitRecord, x, pairs: dict) -> None:
    """Add the values of every emitted variable of one graph copy evaluated at ``x``."""
    vals = graph.evaluate_all(x)
    for n, (V, _c) in rec.values.items():
        for j, v in enumerate(V):
            if v is not None and v.idx not in pairs:
                pairs[v.idx] = (v, float(vals[n][0, j]))
    for n, (units, bins) in rec.binaries.items():
        (p,) = graph.parents(n)
        pre = vals[p][0]
        for j, a in zip(units, bins):
            pairs[a.idx] = (a, 1.0 if pre[j] > 0 else 0.0)
    for n, (units, slacks) in rec.slacks.items():  # the "sos1" encoding: s = x-
        (p,) = graph.parents(n)
        pre = vals[p][0]
        for j, s in zip(units, slacks):
            pairs[s.idx] = (s, max(-float(pre[j]), 0.0))
    for n, (_wins, cands, bins) in getattr(rec, "maxes", {}).items():  # max pooling: the argmax's binary
        (p,) = graph.parents(n)
        pre = vals[p][0]
        for js, zs in zip(cands, bins):
            best = int(np.argmax(pre[js]))
            for k, z in enumerate(zs):
                pairs[z.idx] = (z, 1.0 if k == best else 0.0)


class ProgramBase:
    """Shared machinery: model (re)building, constraint builders, solve, write."""

    solver: str
    model: mip.Model

    def _init_base(self, solver: str, formulation="bigm"):
        solver_info(solver)  # an unknown name fails here, before anything is built
        self.solver = solver.lower()
        #: how unstable ReLUs are written (:mod:`nn2mip.formulations`)
        self.formulation = get_formulation(formulation)
        self.formulation.check_solver(self.solver)
        self._cuts: list = []
        #: the :class:`~nn2mip.formulations.CutReport` of the last cut loop (None: none ran)
        self.cut_report = None
        #: what LP bound tightening did (``compile(..., bound_budget=)``; None: none ran)
        self.bound_report = None
        self._builders: list = []
        self._counts = (0, 0)
        self._objective_spec = None
        self.cost_info = None
        #: backend options applied at every solve, so they survive rebuilds (``set_initial``
        #: re-tightening): e.g. ``{"cuts": 0}`` for CBC; see :meth:`solve`
        self.solver_options: dict = {}

    @staticmethod
    def _fix(v: mip.Var, val: float):
        val = float(val)
        if val > v.ub:  # keep lb <= ub at every step
            v.ub = val
            v.lb = val
        else:
            v.lb = val
            v.ub = val

    # -- building
    def _record_counts(self):
        self._counts = (self.model.num_rows, self.model.num_cols)

    def _check_untouched(self, why: str):
        if (self.model.num_rows, self.model.num_cols) != self._counts:
            raise Nn2mipError(
                f"{why} rebuilds the model, and constraints or variables were added to prog.model directly: "
                "they would be lost. Register them with prog.add_constraint_builder(fn) (fn(prog) is re-run "
                "after every rebuild)" + (", or use set_initial(..., retighten=False)" if "set_initial" in why else ""))

    def _rebuild(self):
        direct = self._direct_objective() if self._objective_spec is None else None
        with no_cyclic_gc():
            self._build()
        self._after_build()
        if direct is not None:
            self._restore_objective(*direct)

    def _direct_objective(self):
        """An objective written on ``prog.model`` directly, by variable name, to carry over a
        rebuild: ``(terms, constant, sense)`` or None when there is none."""
        obj = self.model.objective
        terms = {v.name: float(c) for v, c in obj.expr.items()}
        if not terms and obj.const == 0:
            return None
        return terms, float(obj.const), self.model.sense

    def _restore_objective(self, terms, const, sense):
        by_name = {v.name: v for v in self.model.vars}
        missing = [n for n in terms if n not in by_name]
        if missing:  # only variables of this program's own build can be carried over
            raise Nn2mipError(f"the objective set on prog.model uses variables a rebuild does not recreate "
                              f"({', '.join(missing[:3])}); register it with prog.add_constraint_builder(fn)")
        self.model.objective = mip.xsum(c * by_name[n] for n, c in terms.items()) + const
        self.model.sense = sense

    def _new_record(self) -> EmitRecord:
        return EmitRecord(keep_rows=self.formulation.keeps_rows, encoding=self.formulation.encoding)

    def _emit_records(self) -> list:  # pragma: no cover - overridden
        return []

    def strengthen(self, time_limit: float | None = None):
        """Add the formulation's valid inequalities for the model as it stands (its objective
        and variable bounds); returns the :class:`~nn2mip.formulations.CutReport`, None for
        big-M. :meth:`solve` calls it; cuts from an earlier call are dropped first, since the
        bounds they were derived from may have changed."""
        self._drop_cuts()
        cuts, report = self.formulation.strengthen(self.model, self._emit_records(), time_limit=time_limit)
        self._cuts = cuts
        self._counts = (self._counts[0] + len(cuts), self._counts[1])
        self.cut_report = report
        return report

    def _drop_cuts(self):
        if self._cuts:
            if all(c.idx >= 0 for c in self._cuts):
                self.model.remove(self._cuts)
            self._counts = (self._counts[0] - len(self._cuts), self._counts[1])
            self._cuts = []

    def _after_build(self):
        self._cuts, self.cut_report = [], None  # a rebuilt model has none
        if self._objective_spec is not None:
            self._apply_objective()
        for fn in self._builders:
            fn(self)
        self._record_counts()

    def add_constraint_builder(self, fn) -> None:
        """Register ``fn(prog)``, which adds constraints (or objective terms) to ``prog.model``.

        It runs now and again after every rebuild (``set_initial`` re-tightening, or a
        solve on another solver), so the constraints survive.
        """
        fn(self)
        self._builders.append(fn)
        self._record_counts()

    def _apply_objective(self):  # pragma: no cover - overridden
        pass

    @property
    def stats(self) -> "Stats":
        """Size of the model: ``{"vars", "binaries", "rows", "nonzeros"}`` (``prog.stats()`` works too)."""
        m = self.model
        return Stats(vars=m.num_cols, binaries=m.num_int, rows=m.num_rows, nonzeros=m.num_nz)

    # -- solving
    def _start(self, warm_start):
        return None

    def _quadratic(self):
        return None

    def solve(self, solver: str | None = None, time_limit: float | None = None, gap: float | None = None,
              warm_start=None, isolate: bool = False, tolerances: dict | None = None,
              threads: int | None = None, verbose: bool = False, solver_options: dict | None = None) -> Solution:
        """Solve and return a :class:`Solution`; solver failures become a status, not an exception.

        Args:
            solver: ``"cbc"``, ``"highs"`` or ``"gurobi"`` (default: the one the program was
                compiled for). Another solver rebuilds the model on that backend.
            time_limit: seconds (> 0, finite; None: no limit); on hitting it the incumbent
                comes back with a proven bound and its gap (see :class:`Solution`).
            gap: relative MIP gap (>= 0, finite) at which the search stops.
            warm_start: an action sequence ``(H, action_dim)`` (Program) or an input vector
                (NetworkProgram); it is rolled through the IR to a complete start.
            isolate: solve in a child process (a fresh interpreter); a crash gives status "error".
            tolerances: solver tolerances, e.g. ``{"integer_tol": 1e-9, "infeas_tol": 1e-9}``.
            threads: solver threads.
            solver_options: backend options for this solve, over ``prog.solver_options`` (which
                every solve applies, so they outlive rebuilds). CBC: python-mip ``Model``
                attributes (``cuts``, ``cut_passes``, ``clique``, ``preprocess``, ``emphasis``,
                ``max_nodes``, ``seed``, ``opt_tol``, ...) and raw CBC parameters as
                ``"cbc:NAME"`` (``{"cbc:heur": "off"}``); HiGHS: its option names; Gurobi: its
                parameter names. An unknown name raises SolverError naming the valid ones
                (:func:`nn2mip.solvers.check_solver_options`). Options stay set on the current
                backend model.
        """
        check_limits(time_limit, gap)  # before any rebuild
        self._drop_cuts()
        if solver is not None and solver.lower() != self.solver:
            solver_info(solver)
            self.formulation.check_solver(solver)
            if backend(solver) == backend(self.solver):  # e.g. cbc and gurobi (via gurobipy) share a model
                self.solver = solver.lower()
            else:
                self._check_untouched(f"solve(solver={solver!r})")
                self.solver = solver.lower()
                self._rebuild()
        start = self._start(warm_start) if warm_start is not None else None
        if start:  # the formulation's own variables (partition's parts) get values too
            pairs = {v.idx: (v, val) for v, val in start}
            self.formulation.complete_start(self._emit_records(), pairs)
            start = list(pairs.values())
        report = self.strengthen(time_limit) if self.formulation.keeps_rows else None
        if report is not None and time_limit is not None:  # the cut loop spends the solve's time
            time_limit = max(time_limit - report.seconds, 0.01)
        self.model.verbose = 1 if verbose else 0
        options = {**(self.solver_options or {}), **(solver_options or {})}
        res = solve_model(self.model, time_limit=time_limit, gap=gap, start=start, tolerances=tolerances,
                          threads=threads, isolate=isolate, solver=self.solver, quadratic=self._quadratic(),
                          options=options)
        return self._solution(res)

    def _solution(self, res: SolveResult) -> Solution:  # pragma: no cover - overridden
        raise NotImplementedError

    def _common(self, res: SolveResult) -> Solution:
        return Solution(status=res.status, objective=res.objective, best_bound=res.best_bound, gap=res.gap,
                        seconds=res.seconds, solver=self.solver, message=res.message,
                        bound_source=res.bound_source)

    def write(self, path, force: bool = False) -> Path:
        """Write the model to exactly ``path`` (.mps, .lp or .mps.gz); never overwrites without ``force``."""
        if self.formulation.encoding != "bigm":
            from nn2mip.formulations import FormulationError

            raise FormulationError(f"formulation {self.formulation.name!r} has SOS / general constraints, which "
                                   "the MPS/LP writers of python-mip's backends drop (the file would be a "
                                   "different problem); write with formulation='bigm' or 'ideal'")
        return write_model(self.model, path, force=force)
