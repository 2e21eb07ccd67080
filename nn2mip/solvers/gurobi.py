"""Gurobi through ``gurobipy`` directly, for models built on python-mip's CBC backend.

python-mip's own Gurobi backend refuses the licence that ships with the ``gurobipy`` pip
wheel (size-limited: at most 2000 variables and 2000 linear constraints) — that licence only
works through gurobipy itself. So ``solver="gurobi"`` builds the model with CBC as usual (the
fast bulk row path of :mod:`nn2mip.emit`) and, at solve time, copies it into gurobipy
(:func:`to_gurobipy`), solves it there, and returns values by column in the same
:class:`~nn2mip.solvers.SolveResult` CBC and HiGHS give.

The copy reads bounds, objective, integrality and rows through CBC's C API, in column order,
and restores the objective sense and constant. With scipy the rows go in as one sparse
matrix; without it, one ``LinExpr`` per row. Measured on the 768-ReLU MLP at horizon 10
(23k columns, 1.4M nonzeros, 2 shared cores): 1.0 s with scipy, 3.2 s without, 10.3 s through
an MPS file — the fallback for a model not on CBC; the child process of an isolated solve
reads the MPS file it is given (:func:`read`). Only the restricted licence's 2000-variable
models are solvable with the free licence, where each route takes milliseconds.
"""
from __future__ import annotations

import math
import os
import tempfile
import threading

import mip

from nn2mip.errors import SolverError
from nn2mip.solvers.base import SolveResult, no_cyclic_gc
from nn2mip.solvers.io import write_model

#: the restricted (pip wheel) licence's size limits, for the error message
RESTRICTED_LIMITS = {"variables": 2000, "constraints": 2000, "quadratic_variables": 200}

#: python-mip tolerance names -> Gurobi parameters
_TOLERANCES = {"integer_tol": "IntFeasTol", "infeas_tol": "FeasibilityTol", "opt_tol": "OptimalityTol",
               "max_mip_gap_abs": "MIPGapAbs"}

_ENV = None
_ENV_LOCK = threading.Lock()


def gurobipy_module():
    """The ``gurobipy`` module, or None when it is not installed."""
    try:
        import gurobipy
    except ImportError:
        return None
    return gurobipy


def env():
    """A started, quiet Gurobi environment shared by this process (the licence is checked
    once); SolverError when gurobipy is missing or no licence starts."""
    global _ENV
    gp = gurobipy_module()
    if gp is None:
        raise SolverError("solver 'gurobi' needs the gurobipy package: pip install gurobipy "
                          "(or pip install 'nn2mip[gurobi]'); it brings a free size-limited licence")
    with _ENV_LOCK:
        if _ENV is None:
            try:
                e = gp.Env(empty=True)
                e.setParam("OutputFlag", 0)  # also keeps the licence banner off stdout
                e.start()
            except gp.GurobiError as exc:
                raise SolverError(f"gurobipy is installed but no Gurobi licence could be started ({exc}); "
                                  "install a licence (GRB_LICENSE_FILE) or use solver='cbc' or 'highs'") from exc
            _ENV = e
    return _ENV


_LIMITED = None


def size_limited() -> bool:
    """Whether the licence gurobipy found is size-limited (probed once: a model one variable
    over :data:`RESTRICTED_LIMITS` is refused or not)."""
    global _LIMITED
    if _LIMITED is None:
        gp = gurobipy_module()
        g = gp.Model(env=env())
        g.addVars(RESTRICTED_LIMITS["variables"] + 1)
        g.Params.TimeLimit = 0.0
        try:
            g.optimize()
            _LIMITED = False
        except gp.GurobiError as exc:
            if exc.errno != gp.GRB.ERROR_SIZE_LIMIT_EXCEEDED:
                raise SolverError(f"gurobipy failed on a trivial model ({exc})") from exc
            _LIMITED = True
    return _LIMITED


def check_fits(num_cols: int, num_rows: int, num_int: int = 0, quadratic: bool = False) -> None:
    """SolverError (the one a solve would raise) when a model of this size exceeds a
    size-limited licence; nothing with a full licence. Lets a planner fail at build time."""
    lim = RESTRICTED_LIMITS
    too_big = (num_cols > (lim["quadratic_variables"] if quadratic else lim["variables"])
               or num_rows > lim["constraints"])
    if too_big and size_limited():
        raise SolverError(_size_text(num_cols, num_int, num_rows, quadratic))


def read(path, sense: str, const: float, num_cols: int, num_int: int, names=None):
    """Read an MPS file written from a python-mip model into a gurobipy model with the
    objective sense and constant restored; SolverError if the columns do not match."""
    gp = gurobipy_module()
    try:
        g = gp.read(str(path), env=env())
    except gp.GurobiError as exc:
        raise SolverError(f"gurobipy could not read the model file written for it ({exc})") from exc
    g.ModelSense = gp.GRB.MAXIMIZE if sense == mip.MAXIMIZE else gp.GRB.MINIMIZE
    g.ObjCon = float(const)
    g.update()
    got = (g.NumVars, g.NumIntVars)
    if got != (num_cols, num_int):
        raise SolverError(f"the model read by gurobipy has {got[0]} columns ({got[1]} integer), the python-mip model "
                          f"{num_cols} ({num_int} integer): variable names are probably not unique or not "
                          "MPS-safe (no spaces); use solver='cbc' or rename the variables")
    if names is not None:
        bad = next((i for i, (a, b) in enumerate(zip(g.getAttr("VarName", g.getVars()), names)) if a != b), None)
        if bad is not None:
            raise SolverError(f"column {bad} is {names[bad]!r} in the model but came back from the MPS file as "
                              f"{g.getVars()[bad].VarName!r}; use solver='cbc' or give the variables MPS-safe names")
    return g


def solve(model: mip.Model, *, time_limit=None, gap=None, start=None, tolerances=None, threads=None,
          quadratic=None, options=None):
    """Solve the python-mip ``model`` with gurobipy; ``start`` is a list of ``(Var, value)``,
    ``quadratic`` an exact objective replacing the model's (see :func:`quadratic_terms`),
    ``options`` Gurobi parameters by name (e.g. ``{"MIPFocus": 2}``)."""
    g = to_gurobipy(model)
    if quadratic:
        set_quadratic_objective(g, quadratic_terms(quadratic))
    cols = [(v.idx, float(val)) for v, val in (start or [])]
    return optimize(g, time_limit=time_limit, gap=gap, start=cols, tolerances=tolerances, threads=threads,
                    verbose=bool(model.verbose), rows=model.num_rows, options=options)


def quadratic_terms(terms) -> list:
    """``[(expr, target, weight), ...]`` (``expr`` a mip Var, LinExpr or number) as plain
    ``(columns, coefficients, constant - target, weight)`` tuples, picklable for a child process.

    The objective they stand for is ``minimize sum weight * (expr - target) ** 2``: with
    weights >= 0 a convex MIQP, e.g. the exact squared-L2 distance of predicted states to a goal.
    """
    out = []
    for expr, target, weight in terms:
        if isinstance(expr, mip.Var):
            cols, coeffs, const = [expr.idx], [1.0], 0.0
        elif isinstance(expr, mip.LinExpr):
            items = list(expr.expr.items())
            cols, coeffs, const = [v.idx for v, _ in items], [float(c) for _, c in items], float(expr.const)
        else:
            cols, coeffs, const = [], [], float(expr)
        out.append((cols, coeffs, const - float(target), float(weight)))
    return out


def set_quadratic_objective(g, terms) -> None:
    """Replace ``g``'s objective by ``minimize sum w * (a.x + c) ** 2`` over :func:`quadratic_terms`."""
    gp = gurobipy_module()
    x = g.getVars()
    obj = gp.QuadExpr()
    for cols, coeffs, const, weight in terms:
        if weight:
            lin = gp.LinExpr(coeffs, [x[j] for j in cols]) + const
            obj.add(lin * lin, weight)
    g.setObjective(obj, gp.GRB.MINIMIZE)
    g.update()


def to_gurobipy(model: mip.Model):
    """A gurobipy model with the columns of ``model`` in the same order.

    On python-mip's CBC backend the matrix is copied through CBC's C API (about 8x faster
    than MPS on a 1.4M-nonzero model, see the module docstring); otherwise, or for a row
    kind the copy does not know, through an MPS file.
    """
    with no_cyclic_gc():  # cffi calls: see there
        g = _from_cbc(model) if _cbc_internals(model) else None
        if g is None:
            g = _from_mps(model)
    gp = gurobipy_module()
    g.ModelSense = gp.GRB.MAXIMIZE if model.sense == mip.MAXIMIZE else gp.GRB.MINIMIZE
    g.ObjCon = float(model.objective_const)
    g.update()
    add_extras(g, getattr(model, "_nn2mip_extras", None))
    return g


def add_extras(g, extras) -> None:
    """Add what the python-mip model holds beyond rows (:func:`nn2mip.emit.model_extras`): the
    SOS1 pairs ``{y, s}`` (the copy reads rows only) and the ``y = max_(x, 0)`` general constraints."""
    if not extras or not (extras.get("sos1") or extras.get("max0") or extras.get("maxn")):
        return
    gp = gurobipy_module()
    x = g.getVars()
    for y, s in extras.get("sos1", ()):
        g.addSOS(gp.GRB.SOS_TYPE1, [x[y], x[s]], [1.0, 2.0])
    for y, v in extras.get("max0", ()):
        g.addGenConstrMax(x[y], [x[v]], constant=0.0)
    for y, vs, const in extras.get("maxn", ()):  # max pooling windows
        if const is None:
            g.addGenConstrMax(x[y], [x[v] for v in vs])
        else:
            g.addGenConstrMax(x[y], [x[v] for v in vs], constant=const)
    g.update()


def _cbc_internals(model) -> bool:
    return model.solver_name.upper() == "CBC" and hasattr(model.solver, "_model")


_GRB_SENSE = {b"L": "<", b"G": ">", b"E": "="}


def _from_cbc(model):
    """Copy bounds, objective, integrality and rows out of CBC; None for a ranged row."""
    import numpy as np
    from mip.cbc import cbclib, ffi

    gp = gurobipy_module()
    mp = model.solver._model
    n, m = cbclib.Cbc_getNumCols(mp), cbclib.Cbc_getNumRows(mp)

    def array(ptr, k, dtype=np.float64):
        return np.frombuffer(ffi.buffer(ptr, k * np.dtype(dtype).itemsize), dtype).copy() if k else np.zeros(0, dtype)

    lb, ub = array(cbclib.Cbc_getColLower(mp), n), array(cbclib.Cbc_getColUpper(mp), n)
    lb[lb <= -1e30], ub[ub >= 1e30] = -np.inf, np.inf  # CBC's infinity is DBL_MAX
    obj = array(cbclib.Cbc_getObjCoefficients(mp), n)
    vtype = ["I" if cbclib.Cbc_isInteger(mp, j) else "C" for j in range(n)]
    idx, val, sense, rhs = [], [], [], np.empty(m)
    for r in range(m):
        k = cbclib.Cbc_getRowNz(mp, r)
        idx.append(array(cbclib.Cbc_getRowIndices(mp, r), k, np.int32))
        val.append(array(cbclib.Cbc_getRowCoeffs(mp, r), k))
        s = _GRB_SENSE.get(bytes(cbclib.Cbc_getRowSense(mp, r)).upper())
        if s is None:
            return None
        sense.append(s)
        rhs[r] = cbclib.Cbc_getRowRHS(mp, r)
    g = gp.Model(model.name, env=env())
    try:
        import scipy.sparse as sparse
    except ImportError:  # gurobipy's matrix API needs scipy; one LinExpr per row instead (about 3x slower)
        sparse = None
    if sparse is not None:
        x = g.addMVar(n, lb=lb, ub=ub, obj=obj, vtype=np.array(vtype))
        indptr = np.concatenate([[0], np.cumsum([len(i) for i in idx])])
        A = sparse.csr_matrix((np.concatenate(val or [np.zeros(0)]), np.concatenate(idx or [np.zeros(0, np.int32)]),
                               indptr), shape=(m, n))
        g.addMConstr(A, x, np.array(sense, dtype="U1"), rhs)
    else:
        xs = g.addVars(n, lb=lb.tolist(), ub=ub.tolist(), obj=obj.tolist(), vtype=vtype)
        xs = [xs[j] for j in range(n)]
        for r in range(m):
            g.addLConstr(gp.LinExpr(val[r].tolist(), [xs[j] for j in idx[r].tolist()]), sense[r], float(rhs[r]))
    return g


def _from_mps(model):
    with tempfile.TemporaryDirectory(prefix="nn2mip-gurobi-") as tmp:
        path = os.path.join(tmp, "model.mps")
        write_model(model, path)
        return read(path, model.sense, model.objective_const, model.num_cols, model.num_int,
                    names=[v.name for v in model.vars])


def optimize(g, *, time_limit=None, gap=None, start=None, tolerances=None, threads=None, verbose=False,
             rows=None, options=None):
    """Solve the gurobipy model ``g``; ``start`` is a list of ``(column, value)``, ``options``
    Gurobi parameters by name.

    Returns a :class:`~nn2mip.solvers.SolveResult`. A size-limited licence that the model
    exceeds, or a parameter Gurobi refuses (unknown name or bad value), raises SolverError;
    everything else the solver does becomes a status.
    """
    gp = gurobipy_module()
    GRB = gp.GRB
    _set_params(g, time_limit, gap, tolerances, threads, verbose)
    _set_options(g, options)
    if start:
        xs = g.getVars()
        for col, val in start:
            xs[col].Start = val
    try:
        g.optimize()
        if g.Status == GRB.INF_OR_UNBD:  # presolve could not tell which: ask again without dual reductions
            g.Params.DualReductions = 0
            if time_limit is not None:
                g.Params.TimeLimit = max(float(time_limit) - g.Runtime, 0.0)
            g.optimize()
    except gp.GurobiError as exc:
        if exc.errno == GRB.ERROR_SIZE_LIMIT_EXCEEDED:
            raise SolverError(_size_message(g, rows)) from exc
        return SolveResult("error", message=f"Gurobi error {exc.errno}: {exc}")
    return _collect(g)


def _set_params(g, time_limit, gap, tolerances, threads, verbose):
    gp = gurobipy_module()
    params = {"OutputFlag": 1 if verbose else 0}
    if time_limit is not None:
        params["TimeLimit"] = float(time_limit)
    if gap is not None:
        params["MIPGap"] = float(gap)
    if threads is not None:
        params["Threads"] = int(threads)
    for key, val in (tolerances or {}).items():
        if key not in _TOLERANCES:
            raise SolverError(f"unknown tolerance {key!r}; use {', '.join(_TOLERANCES)}")
        params[_TOLERANCES[key]] = float(val)
    for name, val in params.items():
        try:
            g.setParam(name, val)
        except gp.GurobiError as exc:  # e.g. IntFeasTol below Gurobi's minimum of 1e-9
            raise SolverError(f"Gurobi refused {name}={val} ({exc}); Gurobi's tolerances lie in [1e-9, 1e-2] "
                              "(IntFeasTol up to 0.1)") from exc


def _set_options(g, options) -> None:
    """Gurobi parameters by name; an unknown name or a refused value is a SolverError naming it."""
    if not options:
        return
    gp = gurobipy_module()
    for name, val in options.items():
        try:
            g.setParam(name, val)
        except gp.GurobiError as exc:
            if exc.errno == gp.GRB.ERROR_UNKNOWN_PARAMETER or "unknown parameter" in str(exc).lower():
                import difflib

                names = [n for n in dir(gp.GRB.Param) if not n.startswith("_")]
                near = difflib.get_close_matches(name, names, n=3, cutoff=0.6)
                hint = f" (did you mean {', '.join(map(repr, near))}?)" if near else ""
                raise SolverError(f"unknown solver option {name!r} for gurobi: not a Gurobi parameter{hint}; "
                                  "see Gurobi's parameter reference (e.g. MIPFocus, Heuristics, Cuts, Presolve)") \
                    from exc
            raise SolverError(f"Gurobi refused option {name}={val!r} ({exc})") from exc


def _size_message(g, rows) -> str:
    return _size_text(g.NumVars, g.NumIntVars, g.NumConstrs if rows is None else rows, bool(g.IsQP or g.IsQCP))


def _size_text(n_vars, n_int, n_rows, quadratic) -> str:
    lim = RESTRICTED_LIMITS
    quad = (f", or {lim['quadratic_variables']} variables with a quadratic objective (this one is quadratic)"
            if quadratic else "")
    return (f"this model has {n_vars} variables ({n_int} integer) and {n_rows} constraints, more than the "
            f"size-limited Gurobi licence allows (the gurobipy pip wheel's: at most {lim['variables']} variables "
            f"and {lim['constraints']} constraints{quad}). Install a full Gurobi licence (e.g. a free academic one, "
            "found through GRB_LICENSE_FILE), shrink the model (shorter horizon, sparser network), or use "
            "solver='cbc' (embedded) or solver='highs'")


def _collect(g) -> SolveResult:
    GRB = gurobipy_module().GRB
    st, has_x = g.Status, g.SolCount > 0
    if st == GRB.OPTIMAL:
        status = "optimal"
    elif st in (GRB.INFEASIBLE, GRB.INF_OR_UNBD):
        status = "infeasible"
    elif st == GRB.UNBOUNDED:
        status = "unbounded"
    elif st == GRB.NUMERIC:
        status = "error"
    else:  # time, node, solution, work or memory limit; interrupted; suboptimal; cutoff
        status = "feasible" if has_x else "no_solution"
    res = SolveResult(status=status, message="" if st == GRB.OPTIMAL else f"Gurobi status {_status_name(st)}")
    if status in ("optimal", "feasible") and has_x:
        res.x = g.getAttr("X", g.getVars())
        res.objective = float(g.ObjVal)
    if status in ("optimal", "feasible", "no_solution"):
        try:
            res.best_bound = float(g.ObjBound) if g.IsMIP else (res.objective if status == "optimal" else math.nan)
        except (AttributeError, gurobipy_module().GurobiError):
            res.best_bound = math.nan
        if abs(res.best_bound) >= GRB.INFINITY:  # Gurobi's "no bound"
            res.best_bound = math.nan
        if not math.isfinite(res.best_bound) and status == "optimal":
            res.best_bound = res.objective
    if math.isfinite(res.best_bound):
        res.bound_source = "solver"  # Gurobi's ObjBound comes from completed relaxations
    return res


def _status_name(code: int) -> str:
    names = gurobipy_module().GRB.Status
    return next((n for n in dir(names) if n.isupper() and getattr(names, n) == code), str(code))
