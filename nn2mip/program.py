"""Programs: a network, or a dynamics model unrolled over a horizon, as a python-mip model.

``nn2mip.compile(net, input_bounds=(lo, hi))`` emits a plain network once
(:class:`NetworkProgram`: ``inputs``, ``outputs``, ``model``).

``nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, history=h, ...)`` unrolls a
dynamics model (:class:`Program`). **Contract of a dynamics model**: its input is the
concatenation of the history window, states oldest first, then actions oldest first::

    x_t = concat(y_{t-h+1}, ..., y_t, u_{t-h+1}, ..., u_t)      (h*n + h*m entries)

and its output is the next state ``y_{t+1}`` (``n`` entries). A residual model
(``y_{t+1} = y_t + f(x_t)``) is just a skip edge in the IR and compiles like any other.
The model may be anything :func:`nn2mip.lower` accepts (an ``nn.Sequential``, a
``torch.export`` program, an nn2mip model, an IR :class:`~nn2mip.ir.Graph`); a graph with
several input nodes takes the concatenated window split across them in order.

How the program is built:

1. the model is lowered once with the structural passes (``passes="default"``; ``None``
   is the naive build: no passes, and static bounds, see ``bounds_through_time``);
2. per step ``t`` a copy of that graph gets its input bounds from the window — fixed
   history values, the previous steps' propagated output bounds intersected with
   ``state_bounds``, and the action bounds — and is re-tightened before emission: interval
   bounds, then symbolic (DeepPoly/CROWN) bounds
   (:class:`nn2mip.passes.SymbolicBounds`), then stable ReLU removal. The symbolic pass
   sees the window as *linear forms* of the plan's free variables (the actions
   ``u_0..u_t``; the initial window too when it is not fixed) and returns the next state's
   bounds as forms in the same variables, so the states' correlations survive from step to
   step instead of being boxed (the wrapping effect of intervals; e.g. a task-trained
   CartPole model at H=10: 640 naive ReLU binaries, 484 with per-step intervals, 135 with
   forms — ``bench/compile.py --task-models``). ``step_passes=`` replaces this pipeline
   (``nn2mip.passes.bound_passes()`` is the interval-only one). From a fixed initial state
   the first steps are nearly fixed, so they get few binaries;
3. :mod:`nn2mip.emit` writes each step; predicted states carry their bounds as variable
   bounds (so ``state_bounds`` are state constraints of the plan).

Arrays: ``prog.states`` (H+1, n) — ``states[0]`` is the current state ``y_t``;
``prog.actions`` (H, m) — ``actions[k]`` is ``u_{t+k}``; with ``history > 1``
``prog.past_states`` (h-1, n) and ``prog.past_actions`` (h-1, m) hold the fixed part of
the first window. All are numpy object arrays of ``mip.Var`` (or floats / LinExpr where
a unit is constant), usable in any linear objective or constraint on ``prog.model``.
"""

from __future__ import annotations

import gzip
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import mip
import numpy as np

from nn2mip import costs as _costs
from nn2mip import sizing as _sizing
from nn2mip.emit import EmitRecord, check_emittable, emit, safe_name
from nn2mip.errors import MissingBoundsError, Nn2mipError, ShapeError
from nn2mip.fileio import check_writable, default_mode, ensure_parent
from nn2mip.ir import Graph
from nn2mip.solvers import (
    SolveResult,
    backend,
    check_limits,
    make_model,
    no_cyclic_gc,
    solve_model,
    solver_info,
)

WRITE_FORMATS = (".mps", ".lp", ".mps.gz")
DEFAULT_MAX_SIZE = _sizing.DEFAULT_MAX_SIZE


# ---------------------------------------------------------------------- writing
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
            conv = make_model("highs")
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


# ---------------------------------------------------------------------- solutions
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


def _values(exprs: np.ndarray, x) -> np.ndarray:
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


def _bounds_pair(bounds, size: int, what: str):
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


def _finite(values, what: str) -> np.ndarray:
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


def _inf(v: float) -> float:
    return float(v) if np.isfinite(v) else (mip.INF if v > 0 else -mip.INF)


class Stats(dict):
    """A dict of model sizes; calling it returns itself (both ``prog.stats`` and ``prog.stats()`` read)."""

    def __call__(self) -> "Stats":
        return self


class _Base:
    """Shared machinery: model (re)building, constraint builders, solve, write."""

    solver: str
    model: mip.Model

    def _init_base(self, solver: str):
        solver_info(solver)  # an unknown name fails here, before anything is built
        self.solver = solver.lower()
        self._builders: list = []
        self._counts = (0, 0)
        self._objective_spec = None
        self.cost_info = None
        #: backend options applied at every solve, so they survive rebuilds (``set_initial``
        #: re-tightening): e.g. ``{"cuts": 0}`` for CBC; see :meth:`solve`
        self.solver_options: dict = {}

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

    def _after_build(self):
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
                (:func:`nn2mip.solver_options.check_solver_options`). Options stay set on the current
                backend model.
        """
        check_limits(time_limit, gap)  # before any rebuild
        if solver is not None and solver.lower() != self.solver:
            solver_info(solver)
            if backend(solver) == backend(self.solver):  # e.g. cbc and gurobi (via gurobipy) share a model
                self.solver = solver.lower()
            else:
                self._check_untouched(f"solve(solver={solver!r})")
                self.solver = solver.lower()
                self._rebuild()
        start = self._start(warm_start) if warm_start is not None else None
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
        return write_model(self.model, path, force=force)


# ---------------------------------------------------------------------- a plain network
class NetworkProgram(_Base):
    """A network emitted once: ``inputs`` and ``outputs`` are object arrays of Var/LinExpr."""

    def __init__(self, graph: Graph, solver: str = "cbc", name: str = "net"):
        self._init_base(solver)
        self.graph = graph
        self.name = name
        self._fixed_inputs = None
        with no_cyclic_gc():
            self._build()
        self._record_counts()

    def _build(self):
        g = self.graph
        self.model = make_model(self.solver, self.name)
        lb, ub = g.input_bounds()
        self.inputs = np.array([self.model.add_var(name=f"in_{i}", lb=_inf(lb[i]), ub=_inf(ub[i]))
                                for i in range(g.input_size)], dtype=object)
        parts, start = [], 0
        for n in g.inputs:
            s = g.node(n)["size"]
            parts.append(self.inputs[start:start + s])
            start += s
        self.record = EmitRecord()
        self.outputs = emit(g, self.model, parts, prefix="", record=self.record)
        self._apply_fixed_inputs()  # fix_inputs survives a rebuild (a solve on another backend)

    def fix_inputs(self, x) -> None:
        """Fix the input variables to ``x`` (must lie inside the compiled input bounds)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != self.inputs.shape:
            raise ShapeError(f"the network takes {self.inputs.size} inputs, got {x.size}")
        lb, ub = self.graph.input_bounds()
        if np.any(x < lb) or np.any(x > ub):
            i = int(np.argmax((x < lb) | (x > ub)))
            raise ShapeError(f"input {i} = {x[i]} lies outside the compiled bounds [{lb[i]}, {ub[i]}]: "
                             "the big-M constants would be unsound; recompile with wider input_bounds")
        self._fixed_inputs = x
        self._apply_fixed_inputs()

    def _apply_fixed_inputs(self):
        for v, val in zip(self.inputs, self._fixed_inputs if self._fixed_inputs is not None else ()):
            Program._fix(v, val)

    def _start(self, warm_start):
        x = np.asarray(warm_start, dtype=float).reshape(-1)
        if x.size != self.inputs.size:
            raise ShapeError(f"warm_start for a network needs {self.inputs.size} input values, got {x.size}")
        pairs = {v.idx: (v, float(val)) for v, val in zip(self.inputs, x)}
        _record_start(self.graph, self.record, x, pairs)
        return list(pairs.values())

    def _solution(self, res: SolveResult) -> Solution:
        sol = self._common(res)
        sol.inputs = _values(self.inputs, res.x)
        sol.outputs = _values(self.outputs, res.x)
        sol.objective_exact = sol.objective
        return sol


def _record_start(graph: Graph, rec: EmitRecord, x, pairs: dict) -> None:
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


# ---------------------------------------------------------------------- horizon programs
class Program(_Base):
    """A dynamics model unrolled over ``horizon`` steps; see the module docstring.

    Build it with :func:`nn2mip.compile`. Attributes: ``model`` (mip.Model), ``states``,
    ``actions``, ``past_states``, ``past_actions``, ``graphs`` (the per-step IR copies
    after re-tightening), ``state_bounds_per_step`` ((H+1, n) lower and upper bounds of
    the states as built), ``binaries_per_step``, ``stats``.
    """

    def __init__(self, base: Graph, horizon: int, state_dim: int, action_dim: int, history: int = 1,
                 state_bounds=None, action_bounds=None, action_values=None, initial=None,
                 bounds_through_time: bool = True, retighten_passes=None, solver: str = "cbc",
                 name: str = "plan", progress: bool = False):
        self._init_base(solver)
        self.progress = bool(progress)  # a progress bar over the steps of each build
        if int(horizon) < 1:
            raise ShapeError(f"horizon must be >= 1, got {horizon}")
        if int(history) < 1:
            raise ShapeError(f"history must be >= 1, got {history}")
        self.H, self.n, self.m, self.h = int(horizon), int(state_dim), int(action_dim), int(history)
        want = self.h * (self.n + self.m)
        if base.input_size != want:
            raise ShapeError(f"the dynamics model takes {base.input_size} inputs, but history={self.h} x "
                             f"(state_dim={self.n} + action_dim={self.m}) = {want}: the input must be "
                             "concat(states of the window oldest first, actions oldest first)")
        if base.output_size != self.n:
            raise ShapeError(f"the dynamics model returns {base.output_size} values, expected state_dim={self.n}")
        self.base = base
        self.name = name
        self.slo, self.shi = _bounds_pair(state_bounds, self.n, "state_bounds")
        self.action_values = self._parse_action_values(action_values)
        if self.action_values is not None:
            vlo = np.array([min(v) for v in self.action_values])
            vhi = np.array([max(v) for v in self.action_values])
            self.alo, self.ahi = vlo, vhi
            if action_bounds is not None:
                alo, ahi = _bounds_pair(action_bounds, self.m, "action_bounds")
                if np.any(vlo < alo) or np.any(vhi > ahi):
                    raise ShapeError("action_values lie outside action_bounds")
        else:
            self.alo, self.ahi = _bounds_pair(action_bounds, self.m, "action_bounds")
        self.bounds_through_time = bool(bounds_through_time)
        self.retighten_passes = retighten_passes
        #: ``{t: (lo, hi)}``: tighter action boxes for some steps, read at every (re)build. Only
        #: for boxes that constraints the caller adds already imply (e.g. a push trust region
        #: around the object at step 0): they tighten the big-M bounds without changing the optimum.
        self.action_bounds_at: dict = {}
        self.initial = None if initial is None else self._parse_initial(*_pair(initial))
        with no_cyclic_gc():
            self._build()
        self._record_counts()

    # -- argument parsing
    def _parse_action_values(self, values):
        if values is None:
            return None
        vals = list(values)
        if vals and all(np.ndim(v) == 0 for v in vals):
            vals = [vals] * self.m
        if len(vals) != self.m or any(len(v) < 1 for v in vals):
            raise ShapeError(f"action_values must be one list of values for all {self.m} action dims, "
                             "or one non-empty list per action dim")
        out = [np.asarray(sorted(set(float(x) for x in v))) for v in vals]
        for i, v in enumerate(out):
            _finite(v, f"action_values of action dimension {i}")
        return out

    def _parse_initial(self, states_hist, actions_hist=None):
        s = np.asarray(states_hist, dtype=float)
        if s.ndim == 1 and self.h == 1:
            s = s[None, :]
        if s.shape != (self.h, self.n):
            raise ShapeError(f"states_hist must have shape ({self.h}, {self.n}) (history x state_dim, oldest "
                             f"first){' or (' + str(self.n) + ',)' if self.h == 1 else ''}, got {s.shape}")
        if self.h == 1 and (actions_hist is None or np.size(actions_hist) == 0):
            a = np.zeros((0, self.m))
        else:
            if actions_hist is None:
                raise ShapeError(f"history={self.h} needs actions_hist of shape ({self.h - 1}, {self.m}): the "
                                 "actions u_{t-h+1} .. u_{t-1} of the window")
            a = np.asarray(actions_hist, dtype=float)
            if a.ndim == 1 and self.h == 2:
                a = a[None, :]
            if a.shape != (self.h - 1, self.m):
                raise ShapeError(f"actions_hist must have shape ({self.h - 1}, {self.m}), got {a.shape}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(a))):
            raise ShapeError("the initial states and actions must be finite")
        return s, a

    # -- building
    def _step_passes(self):
        """The passes re-run per step: ``step_passes`` when given, else the default pipeline
        (interval bounds reset to the window, symbolic bounds, stable ReLU removal) or, for
        static bounds (``bounds_through_time=False``), interval bounds only."""
        from nn2mip.passes import IntervalBounds, StableRelu, SymbolicBounds

        if self.retighten_passes is not None:
            return list(self.retighten_passes)
        if not self.bounds_through_time:
            return [IntervalBounds(reset=True)]
        return [IntervalBounds(reset=True), SymbolicBounds(), StableRelu()]

    def _free_variables(self, init):
        """The plan's free variables for symbolic bounds through time: the window entries
        that no initial window fixes, then the actions ``u_0..u_{H-1}``. Returns the
        :class:`~nn2mip.passes.symbolic_bounds.LinearForms` of the first window's states and
        of every action (past ones first), and the free box of the window entries."""
        from nn2mip.passes.symbolic_bounds import LinearForms

        H, n, m, h = self.H, self.n, self.m, self.h
        fixed = init is not None and self.bounds_through_time
        nf = (0 if fixed else h * n + (h - 1) * m) + H * m
        lo, hi, start = [], [], 0
        S_forms, A_forms = [], []
        for k in range(h):
            if fixed:
                S_forms.append(LinearForms.constant(init[0][k], nf))
            else:
                S_forms.append(LinearForms.free(start, n, nf))
                lo.append(self.slo)
                hi.append(self.shi)
                start += n
        for k in range(h - 1):
            if fixed:
                A_forms.append(LinearForms.constant(init[1][k], nf))
            else:
                A_forms.append(LinearForms.free(start, m, nf))
                lo.append(self.alo)
                hi.append(self.ahi)
                start += m
        for _t in range(H):
            A_forms.append(LinearForms.free(start, m, nf))
            start += m
        return S_forms, A_forms, lo, hi

    def _tighten_step(self, g: Graph, forms, free_box):
        """Re-tighten one step's graph copy (its input bounds set); returns ``(graph, forms)``.

        A leading ``IntervalBounds(reset=True)`` runs once (in the fixpoint loop it would
        undo later tightening), the rest to a fixpoint. A
        :class:`~nn2mip.passes.SymbolicBounds` among them gets the window as linear forms
        of the free variables, so the states' correlations survive from step to step; the
        outputs' forms it returns are the next state's.
        """
        import dataclasses

        from nn2mip.passes import IntervalBounds, SymbolicBounds
        from nn2mip.passes.interval_bounds import propagate
        from nn2mip.pipeline import PassManager

        passes = self._step_passes()
        if passes and isinstance(passes[0], IntervalBounds) and passes[0].reset:
            propagate(g, reset=True)
            passes = passes[1:]
        sym = None
        for i, p in enumerate(passes):
            if isinstance(p, SymbolicBounds) and forms is not None and self.bounds_through_time:
                sym = passes[i] = dataclasses.replace(p, input_forms=forms, free_bounds=free_box,
                                                      output_forms=True)
        if self.retighten_passes is None:
            for p in passes:  # the default pipeline: one round is a fixpoint
                g, _ = p.run(g)
        elif passes:
            g, _ = PassManager(passes).run(g)
        return g, None if sym is None else sym.result_forms

    def _build(self):
        from nn2mip.passes.symbolic_bounds import LinearForms

        H, n, m, h = self.H, self.n, self.m, self.h
        model = self.model = make_model(self.solver, self.name)
        init = self.initial
        # the window entries known before step 0: fixed by the initial window, else in the box
        fixed = init is not None and self.bounds_through_time
        S_lo, S_hi, S_vars = self._window_vars("s", init[0] if fixed else None, (self.slo, self.shi), h)
        A_lo, A_hi, A_vars = self._window_vars("u", init[1] if fixed else None, (self.alo, self.ahi), h - 1)
        self._choice = []  # per decision step: list of (action var, binaries, values)
        tight = self.action_bounds_at
        for t in range(H):
            lo_t, hi_t = self.alo.copy(), self.ahi.copy()
            if t in tight:  # the caller guarantees (by constraints) that u_t stays in this box
                lo_t = np.minimum(np.maximum(lo_t, tight[t][0]), hi_t)
                hi_t = np.maximum(np.minimum(hi_t, tight[t][1]), lo_t)
            A_lo.append(lo_t)
            A_hi.append(hi_t)
            A_vars.append(self._action_vars(t))
            if t in tight and self.action_values is None:
                for v, a, b in zip(A_vars[-1], lo_t, hi_t):
                    v.lb, v.ub = float(a), float(b)
        if init is not None and not self.bounds_through_time:
            self._fix_vars(S_vars, A_vars[:h - 1], init)
        S_forms, A_forms, f_lo, f_hi = self._free_variables(init)
        free_box = (np.concatenate(f_lo + A_lo[h - 1:]), np.concatenate(f_hi + A_hi[h - 1:]))
        self.graphs, self.records, self.binaries_per_step = [], [], []
        self.bounds_empty = []
        steps = range(H)
        if getattr(self, "progress", False):
            from tqdm.auto import tqdm
            steps = tqdm(steps, desc="building steps", unit="step", leave=False)
        for t in steps:
            lo = np.concatenate(S_lo[t:t + h] + A_lo[t:t + h])
            hi = np.concatenate(S_hi[t:t + h] + A_hi[t:t + h])
            g = self.base.copy()
            g.name = f"{self.base.name}@t{t}"
            g.set_input_bounds(lo, hi)
            window_forms = S_forms[t:t + h] + A_forms[t:t + h]
            forms = None if any(f is None for f in window_forms) else LinearForms.concat(window_forms)
            with np.errstate(invalid="ignore"):
                g, next_forms = self._tighten_step(g, forms, free_box)
            window = np.concatenate(S_vars[t:t + h] + A_vars[t:t + h])
            parts, start = [], 0
            for node in g.inputs:
                s = g.node(node)["size"]
                parts.append(window[start:start + s])
                start += s
            olo, ohi = g.output_bounds()
            nlo, nhi = np.maximum(olo, self.slo), np.minimum(ohi, self.shi)
            if not self.bounds_through_time:
                nlo, nhi = self.slo.copy(), self.shi.copy()
            self._constrain_outputs(g, nlo, nhi)
            rec = EmitRecord()
            out = emit(g, model, parts, prefix=f"t{t}_", record=rec)
            svars = self._state_vars(t + 1, out, nlo, nhi)
            empty = nlo > nhi
            if empty.any():
                # state_bounds cannot be met: keep the IR sound with the raw output bounds;
                # the rows added in _state_vars make the MIP infeasible
                self.bounds_empty.append((t + 1, np.flatnonzero(empty).tolist()))
                nlo, nhi = np.where(empty, olo, nlo), np.where(empty, ohi, nhi)
            S_lo.append(nlo)
            S_hi.append(nhi)
            S_forms.append(next_forms)
            S_vars.append(svars)
            self.graphs.append(g)
            self.records.append(rec)
            self.binaries_per_step.append(rec.n_binaries)
        self._S, self._A = S_vars, A_vars
        self._S_lo, self._S_hi = S_lo, S_hi
        self._A_lo, self._A_hi = A_lo, A_hi
        self.states = np.stack(S_vars[h - 1:])
        self.actions = np.stack(A_vars[h - 1:]) if H else np.empty((0, m), dtype=object)
        self.past_states = np.stack(S_vars[:h - 1]) if h > 1 else np.empty((0, n), dtype=object)
        self.past_actions = np.stack(A_vars[:h - 1]) if h > 1 else np.empty((0, m), dtype=object)
        self.state_bounds_per_step = (np.stack(S_lo[h - 1:]), np.stack(S_hi[h - 1:]))

    def _window_vars(self, letter: str, values, box, count: int):
        """Bounds and variables of the ``count`` past window entries (``s`` states or ``u``
        actions, named ``s0_i``, ``sm1_i``, ...): each fixed to its row of ``values``, or
        inside ``box`` when ``values`` is None. Returns lists ``(lo, hi, vars)``."""
        los, his, vars_ = [], [], []
        for k in range(count):
            lo, hi = (values[k], values[k]) if values is not None else box
            los.append(np.array(lo, float))
            his.append(np.array(hi, float))
            tag = f"{letter}{k - self.h + 1}".replace("-", "m")
            vars_.append(np.array([self.model.add_var(name=f"{tag}_{i}", lb=_inf(lo[i]), ub=_inf(hi[i]))
                                   for i in range(len(lo))], dtype=object))
        return los, his, vars_

    @staticmethod
    def _constrain_outputs(g: Graph, lo, hi) -> None:
        """Give affine output nodes the state bounds up front, so their variables are created
        with them (setting a CBC column bound afterwards costs about a millisecond each)."""
        start = 0
        for node in g.outputs:
            d = g.node(node)
            s = d["size"]
            if d["op"] == "affine" and not g.children(node):
                nlo, nhi = lo[start:start + s], hi[start:start + s]
                ok = nlo <= nhi
                d["lb"] = np.where(ok, np.maximum(d["lb"], nlo), d["lb"])
                d["ub"] = np.where(ok, np.minimum(d["ub"], nhi), d["ub"])
            start += s

    def _action_vars(self, t: int) -> np.ndarray:
        m, model = self.m, self.model
        vars_ = np.array([model.add_var(name=f"u{t}_{i}", lb=_inf(self.alo[i]), ub=_inf(self.ahi[i]))
                          for i in range(m)], dtype=object)
        choices = []
        if self.action_values is not None:
            for i, vals in enumerate(self.action_values):
                z = [model.add_var(name=f"u{t}_{i}_is{k}", var_type=mip.BINARY) for k in range(vals.size)]
                model.add_constr(mip.LinExpr(variables=z, coeffs=[1.0] * len(z), sense=mip.EQUAL, const=-1.0),
                                 name=f"u{t}_{i}_one")
                model.add_constr(mip.LinExpr(variables=[vars_[i], *z], coeffs=[1.0, *(-vals).tolist()],
                                             sense=mip.EQUAL), name=f"u{t}_{i}_val")
                choices.append((vars_[i], z, vals))
        self._choice.append(choices)
        return vars_

    def _state_vars(self, k: int, out: np.ndarray, lo, hi) -> np.ndarray:
        """Predicted state ``k`` as variables bounded by ``[lo, hi]`` (state constraints)."""
        model = self.model
        res = np.empty(self.n, dtype=object)
        for i, e in enumerate(out):
            if lo[i] > hi[i]:
                v = e if isinstance(e, mip.Var) else model.add_var(name=f"s{k}_{i}", lb=-mip.INF)
                if v is not e:
                    model.add_constr(v - e == 0, name=f"s{k}_{i}_def")
                model.add_constr(v >= float(lo[i]), name=f"s{k}_{i}_lo")
                model.add_constr(v <= float(hi[i]), name=f"s{k}_{i}_hi")
            elif isinstance(e, mip.Var):
                v = e
                if _inf(lo[i]) > v.lb:
                    v.lb = _inf(lo[i])
                if _inf(hi[i]) < v.ub:
                    v.ub = _inf(hi[i])
            else:
                v = model.add_var(name=f"s{k}_{i}", lb=_inf(lo[i]), ub=_inf(hi[i]))
                model.add_constr(v - e == 0, name=f"s{k}_{i}_def")
            res[i] = v
        return res

    @staticmethod
    def _fix(v: mip.Var, val: float):
        val = float(val)
        if val > v.ub:  # keep lb <= ub at every step
            v.ub = val
            v.lb = val
        else:
            v.lb = val
            v.ub = val

    def _fix_vars(self, S_vars, A_vars, init):
        for k, row in enumerate(init[0]):
            for v, val in zip(S_vars[k], row):
                self._fix(v, val)
        for k, row in enumerate(init[1]):
            for v, val in zip(A_vars[k], row):
                self._fix(v, val)

    def fix_actions(self, actions) -> None:
        """Constrain the plan to ``actions`` ``(H, m)`` (kept through rebuilds): the MIP then
        only evaluates the model along that plan, e.g. to check it against the torch rollout."""
        acts = np.asarray(actions, dtype=float)
        if acts.size != self.H * self.m or not np.all(np.isfinite(acts)):
            raise ShapeError(f"fix_actions needs {self.H} x {self.m} finite actions, got shape {acts.shape}")
        acts = acts.reshape(self.H, self.m)

        def builder(prog):
            for v, a in zip(prog.actions.ravel(), acts.ravel()):
                prog.model.add_constr(v == float(a))
        self.add_constraint_builder(builder)

    # -- the initial window
    def set_initial(self, states_hist, actions_hist=None, retighten: bool = True) -> None:
        """Fix the history window: states ``y_{t-h+1..t}`` ``(h, n)`` and actions ``u_{t-h+1..t-1}`` ``(h-1, n)``.

        With ``retighten`` (default) the model is rebuilt with bounds propagated through
        time from these exact values (fewer binaries, tighter big-M); the objective set
        by :meth:`minimize_distance` and every constraint builder are re-applied.
        ``retighten=False`` only fixes the initial variables' bounds (cheap, for MPC
        loops over a program compiled with box ``state_bounds``); the values must lie
        inside the bounds the program was built with. ``set_initial(None)`` frees the
        initial state again (rebuild).
        """
        if states_hist is None:
            self._check_untouched("set_initial")
            self.initial = None
            self._rebuild()
            return
        init = self._parse_initial(states_hist, actions_hist)
        if retighten:
            self._check_untouched("set_initial")
            self.initial = init
            self._rebuild()
            return
        h = self.h
        for k in range(h):
            self._inside(init[0][k], self._S_lo[k], self._S_hi[k], f"initial state {k - h + 1}")
        for k in range(h - 1):
            self._inside(init[1][k], self._A_lo[k], self._A_hi[k], f"initial action {k - h + 1}")
        self._fix_vars(self._S, self._A[:h - 1], init)
        self.initial = init

    @staticmethod
    def _inside(val, lo, hi, what):
        bad = (val < lo) | (val > hi)
        if bad.any():
            i = int(np.argmax(bad))
            raise ShapeError(f"{what}, dimension {i}: {val[i]} lies outside [{lo[i]}, {hi[i]}], the bounds the "
                             "program was built with; set_initial(..., retighten=True) rebuilds it soundly")

    # -- costs
    def minimize_distance(self, goal, norm: str = "l1", step_weights=1.0, terminal_weight=1.0,
                          dim_weights=None, pieces: int = 16, exact: bool = False) -> None:
        """Set the objective: the weighted distance of the predicted states to ``goal``.

        ``cost = sum_{k=1}^{H-1} step_weights[k-1] d(states[k], goal_k) + terminal_weight d(states[H], goal_H)``
        with ``d`` the ``norm`` (``"l1"``, ``"linf"`` exact; ``"l2sq"`` a tangent-plane lower
        bound with ``pieces`` breakpoints per dimension — see :mod:`nn2mip.costs`; its
        worst-case error is ``prog.cost_info.max_error``). ``goal`` is ``(n,)`` or ``(H, n)``
        (one goal per predicted state); ``step_weights`` a scalar or ``H - 1`` values;
        ``dim_weights`` a scalar or ``n`` values. The spec is recorded and re-applied after
        rebuilds.

        ``exact=True`` (``"l2sq"`` only) makes the objective the true squared distance, a
        MIQP that only ``solver="gurobi"`` solves here (the free licence allows 200 variables
        with a quadratic objective); other solvers refuse it with a SolverError at solve time.
        """
        if norm not in _costs.NORMS:
            raise ShapeError(f"unknown norm {norm!r}; use one of {_costs.NORMS}")
        if exact and norm != "l2sq":
            raise ShapeError(f"exact=True is for norm='l2sq'; {norm!r} is already exact as a linear program")
        goal = _finite(goal, "goal")
        if goal.shape not in ((self.n,), (self.H, self.n)):
            raise ShapeError(f"goal must have shape ({self.n},) or ({self.H}, {self.n}), got {goal.shape}")
        sw = _finite(step_weights, "step_weights")
        if sw.shape not in ((), (self.H - 1,)):
            raise ShapeError(f"step_weights must be a scalar or have H-1 = {self.H - 1} entries, got {sw.shape}")
        terminal_weight = float(_finite(terminal_weight, "terminal_weight"))
        if dim_weights is not None:
            dim_weights = _finite(dim_weights, "dim_weights")
            if dim_weights.shape not in ((), (self.n,)):
                raise ShapeError(f"dim_weights must be a scalar or have state_dim = {self.n} entries, got "
                                 f"{dim_weights.shape}")
        if np.any(sw < 0) or terminal_weight < 0 or (dim_weights is not None and np.any(dim_weights < 0)):
            raise ShapeError("cost weights must be non-negative (a negative weight makes the cost non-convex)")
        if int(pieces) < 1:
            raise ShapeError(f"pieces must be at least 1, got {pieces}")
        weights = np.append(np.broadcast_to(sw, (self.H - 1,)), terminal_weight)
        replacing = self._objective_spec is not None
        if replacing:
            self._check_untouched("minimize_distance (replacing the objective)")
        self._objective_spec = dict(goal=goal, norm=norm, weights=weights, dim_weights=dim_weights, pieces=pieces,
                                    exact=bool(exact))
        if replacing:
            self._rebuild()  # drop the old cost's auxiliary rows
        else:
            self._apply_objective()
            self._record_counts()

    def _apply_objective(self):
        spec = self._objective_spec
        if spec["exact"]:  # the quadratic objective goes to the solver at solve time (_quadratic)
            self.model.objective = mip.minimize(mip.LinExpr())
            self.cost_info = _costs.CostInfo(norm="l2sq")
            return
        lo, hi = self.state_bounds_per_step
        expr, info = _costs.add_cost(self.model, self.states[1:], spec["goal"], spec["norm"], lo[1:], hi[1:],
                                     spec["weights"], spec["dim_weights"], spec["pieces"])
        self.model.objective = mip.minimize(expr)
        self.cost_info = info

    def _quadratic(self):
        """``[(state var, target, weight), ...]`` of an exact l2sq objective, else None."""
        spec = self._objective_spec
        if spec is None or not spec["exact"]:
            return None
        goal = np.broadcast_to(spec["goal"], (self.H, self.n))
        dw = np.broadcast_to(1.0 if spec["dim_weights"] is None else np.asarray(spec["dim_weights"], float), (self.n,))
        return [(self.states[k + 1][i], float(goal[k, i]), float(spec["weights"][k] * dw[i]))
                for k in range(self.H) for i in range(self.n) if spec["weights"][k] * dw[i] != 0]

    # -- solving
    def _start(self, warm_start):
        acts = np.asarray(warm_start, dtype=float)
        if acts.shape != (self.H, self.m):
            raise ShapeError(f"warm_start must be an action sequence of shape ({self.H}, {self.m}), got {acts.shape}")
        acts = np.clip(acts, self.alo, self.ahi)
        pairs = {}
        for t in range(self.H):
            for i, v in enumerate(self.actions[t]):
                pairs[v.idx] = (v, float(acts[t, i]))
            for var, z, vals in self._choice[t]:
                k = int(np.argmin(np.abs(vals - acts[t, list(self.actions[t]).index(var)])))
                acts[t, list(self.actions[t]).index(var)] = vals[k]
                pairs[var.idx] = (var, float(vals[k]))
                for kk, zv in enumerate(z):
                    pairs[zv.idx] = (zv, 1.0 if kk == k else 0.0)
        if self.initial is None:
            return list(pairs.values())  # without an initial state only the actions are known
        # roll the IR forward from the initial window: a complete start for every emitted variable
        S = list(self.initial[0])
        A = list(self.initial[1]) + list(acts)
        for t in range(self.H):
            x = np.concatenate(S[t:t + self.h] + A[t:t + self.h])
            _record_start(self.graphs[t], self.records[t], x, pairs)
            S.append(self.graphs[t].evaluate(x))
        return list(pairs.values())

    def _solution(self, res: SolveResult) -> Solution:
        sol = self._common(res)
        sol.states = _values(self.states, res.x)
        sol.actions = _values(self.actions, res.x)
        spec = self._objective_spec
        if spec is not None and sol.ok:
            sol.objective_exact = _costs.exact_cost(sol.states[1:], spec["goal"], spec["norm"], spec["weights"],
                                                    spec["dim_weights"])
        else:
            sol.objective_exact = sol.objective
        return sol

    def rollout(self, actions, initial=None) -> np.ndarray:
        """States ``(H+1, n)`` of the IR model (numpy) from the initial window under ``actions``."""
        init = self.initial if initial is None else self._parse_initial(*_pair(initial))
        if init is None:
            raise ShapeError("rollout needs an initial window: set_initial(...) or initial=")
        acts = np.asarray(actions, dtype=float).reshape(self.H, self.m)
        S, A = list(init[0]), list(init[1]) + list(acts)
        for t in range(self.H):
            S.append(self.base.evaluate(np.concatenate(S[t:t + self.h] + A[t:t + self.h])))
        return np.stack(S[self.h - 1:])


def _pair(initial):
    if isinstance(initial, tuple) and len(initial) == 2:
        return initial
    return (initial, None)


def compile_program(model, horizon: int | None = None, *, input_bounds=None, state_dim: int | None = None,
                    action_dim: int | None = None, history: int = 1, state_bounds=None, action_bounds=None,
                    action_values=None, initial=None, passes="default", bounds_through_time: bool | None = None,
                    frontend: str | None = None, solver: str = "cbc", debug: bool = False, name: str | None = None,
                    step_passes=None, max_size: int | None = DEFAULT_MAX_SIZE, progress: bool = False,
                    **lower_options):
    """Compile ``model`` into a :class:`NetworkProgram` (no ``horizon``) or a :class:`Program`.

    Args:
        model: anything :func:`nn2mip.lower` accepts, or an IR Graph.
        horizon: steps to unroll; ``None`` emits the network once with ``input_bounds``.
        input_bounds: ``(lo, hi)`` of the network input (plain networks).
        state_dim, action_dim, history: the dynamics contract (module docstring).
        state_bounds: ``(lo, hi)`` box of every state: bounds of the initial state until
            :meth:`Program.set_initial` fixes it, and constraints on predicted states.
        action_bounds: ``(lo, hi)`` of every action.
        action_values: discrete actions: one list of allowed values (all dims) or one per
            dim; each action becomes a choice among them through binaries.
        initial: ``(states_hist, actions_hist)`` (or just the current state for history 1),
            as in :meth:`Program.set_initial`.
        passes: ``"default"``, a list of passes, or ``None`` — the naive build (no passes;
            with a horizon also static per-step bounds, unless ``bounds_through_time``).
        bounds_through_time: propagate per-step bounds from the initial window (default:
            True, False when ``passes is None``; False needs finite ``state_bounds``).
        step_passes: the passes re-run on every step's graph copy once its input bounds are
            set (default: interval + symbolic bounds with forms through time + stable ReLU,
            see the module doc; ``nn2mip.passes.bound_passes()`` is the interval-only
            pipeline; add e.g. ``LpBounds()`` after a ``SymbolicBounds()`` here). A leading
            ``IntervalBounds(reset=True)`` runs once, the rest to a fixpoint; a
            ``SymbolicBounds`` in the list gets the window's linear forms.
        frontend, debug, lower_options: forwarded to :func:`nn2mip.lower`.
        solver: the backend the model is built on (``solve`` may switch; see there).
        max_size: refuse (:class:`~nn2mip.sizing.ProgramTooLargeError`, before building) a
            program whose estimated size (:func:`nn2mip.sizing.estimate`: MIP nonzeros plus the
            coefficients bound propagation carries, which grow with the horizon squared) is
            past this; ``None`` for no limit.
        progress: show a progress bar over the steps while building.
    """
    from nn2mip.lowering import lower

    if horizon is None:
        for key, val in (("state_dim", state_dim), ("action_dim", action_dim), ("state_bounds", state_bounds),
                         ("action_bounds", action_bounds), ("action_values", action_values), ("initial", initial)):
            if val is not None:
                raise ShapeError(f"{key}= needs horizon=; for a plain network pass input_bounds=(lo, hi)")
        graph = lower(model, input_bounds=input_bounds, frontend=frontend, passes=passes, debug=debug,
                      **lower_options)
        check_emittable(graph)  # fail here, naming the node, not midway through emit
        return NetworkProgram(graph, solver=solver, name=name or "net")
    if input_bounds is not None:
        raise ShapeError("with horizon= give state_bounds= and action_bounds= instead of input_bounds=")
    if state_dim is None or action_dim is None:
        raise ShapeError("horizon= needs state_dim= and action_dim= (the dynamics input is "
                         "concat(history states, history actions))")
    # the base is lowered without bounds (structural passes only): interval arithmetic on
    # infinite bounds warns about inf - inf comparisons it handles correctly
    with np.errstate(invalid="ignore"):
        base = lower(model, input_bounds=None, frontend=frontend, passes=passes, debug=debug, **lower_options)
    btt = (passes is not None) if bounds_through_time is None else bool(bounds_through_time)
    if not btt:
        lo, hi = _bounds_pair(state_bounds, int(state_dim), "state_bounds")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise MissingBoundsError("bounds_through_time=False (the naive build, passes=None) needs finite "
                                     "state_bounds=(lo, hi) for every step")
    if int(horizon) >= 1 and base.input_size == int(history) * (int(state_dim) + int(action_dim)):
        est = _sizing.estimate(base, horizon, state_dim, action_dim, history, initial_fixed=initial is not None,
                               bounds_through_time=btt)
        _sizing.check(est, max_size or None)
    return Program(base, horizon, state_dim, action_dim, history, state_bounds=state_bounds,
                   action_bounds=action_bounds, action_values=action_values, initial=initial,
                   bounds_through_time=btt, retighten_passes=step_passes, solver=solver, name=name or "plan",
                   progress=progress)


__all__ = ["compile_program", "Program", "NetworkProgram", "Solution", "write_model", "safe_name"]
