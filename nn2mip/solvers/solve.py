"""Solve a python-mip model: :func:`solve_model`, with a time limit, a relative gap and a
warm start, in-process or — with ``isolate=True`` — in a child process (a fresh
interpreter), so a solver crash (CBC once died with SIGSEGV in its RINS heuristic on a
40-binary big-M model) becomes status ``"error"`` instead of killing the caller.

Backend options (``solve_model(..., options=)``, ``Program.solve(solver_options=)``) pass
through by each backend's own names; :mod:`nn2mip.solvers.options` checks and applies them.

Bounds: a reported ``best_bound`` is one that was proven. CBC, stopped by a limit inside its
root node (the root LP or the cut loop), reports the objective of an unfinished simplex
iterate as its bound — then clamped to the incumbent, so it claims a gap of 0 on a
suboptimal point. Its bound on a stopped search is therefore used only when branch and bound
had processed a node and the bound lies strictly on the right side of the incumbent;
otherwise the bound is the model's LP relaxation solved to optimality by HiGHS
(``bound_source`` ``"lp_relaxation"``), or none (NaN) when that LP does not solve.
"""

from __future__ import annotations

import math
import os
import tempfile
import time

import mip

from nn2mip.errors import SolverError
from nn2mip.solvers import cbc, gurobi
from nn2mip.solvers.backend import make_model, through_gurobipy
from nn2mip.solvers.base import STATUS, SolveResult, no_cyclic_gc
from nn2mip.solvers.io import write_model
from nn2mip.solvers.options import apply_solver_options, check_solver_options


def check_limits(time_limit, gap) -> tuple[float | None, float | None]:
    """``(time_limit, gap)`` as floats, or SolverError naming a bad value and the valid range:
    ``time_limit`` is None or seconds ``> 0`` (finite), ``gap`` None or a relative gap ``>= 0``
    (finite; e.g. 0.01 stops within 1 % of the optimum)."""
    def number(value, what):
        if isinstance(value, (bool, str, bytes)):
            raise SolverError(f"{what} must be a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError) as exc:
            raise SolverError(f"{what} must be a number, got {value!r}") from exc

    if time_limit is not None:
        time_limit = number(time_limit, "time_limit")
        if not (math.isfinite(time_limit) and time_limit > 0):
            raise SolverError(f"time_limit={time_limit!r} is not a valid time limit: give seconds > 0 (finite), "
                              "or None for no limit")
    if gap is not None:
        gap = number(gap, "gap")
        if not (math.isfinite(gap) and gap >= 0):
            raise SolverError(f"gap={gap!r} is not a valid relative MIP gap: give a finite number >= 0 "
                              "(0.01 stops within 1 %), or None for the solver's default")
    return time_limit, gap


def _set_params(model: mip.Model, time_limit, gap, tolerances, threads, options=None):
    if gap is not None:
        model.max_mip_gap = float(gap)
    for key, val in (tolerances or {}).items():
        if key not in ("integer_tol", "infeas_tol", "opt_tol", "max_mip_gap_abs"):
            raise SolverError(f"unknown tolerance {key!r}; use integer_tol, infeas_tol, opt_tol, max_mip_gap_abs")
        setattr(model, key, float(val))
    if threads is not None:
        model.threads = int(threads)
    if model.solver_name.upper() == "CBC" and "cbc:increment" not in (options or {}):
        # CBC prunes every node that cannot beat the incumbent by its cutoff increment, and its
        # default one made a gap-0 "optimal" 2e-5 worse than the optimum (a random 3-2-1 net,
        # found by the ideal-vs-big-M property test); the increment is the absolute gap asked
        # for instead, so "optimal" means what the gaps say
        cbc.set_parameter(model, "increment", repr(float(model.max_mip_gap_abs)))
    if options:
        apply_solver_options(model, options)


def _optimize(model: mip.Model, time_limit) -> tuple[str, str]:
    kw = {} if time_limit is None else {"max_seconds": float(time_limit)}
    try:
        with no_cyclic_gc():
            st = model.optimize(**kw)
    except Exception as exc:  # the solver's own exceptions become a status, never propagate
        return "error", f"{type(exc).__name__}: {exc}"
    return STATUS.get(st, "error"), ("" if st in STATUS else f"solver returned {st}")


def _collect(model: mip.Model, status: str, time_limit=None) -> SolveResult:
    has_x = status in ("optimal", "feasible") and model.num_solutions > 0
    if status in ("optimal", "feasible") and not has_x:
        status = "no_solution"
    res = SolveResult(status=status)
    if has_x:
        res.x = [v.x for v in model.vars]
        res.objective = float(model.objective_value) if model.objective_value is not None else math.nan
    bound = model.objective_bound
    res.best_bound = float(bound) if bound is not None and status in ("optimal", "feasible", "no_solution") else math.nan
    if abs(res.best_bound) >= 1e30:  # a backend's "no bound" (CBC: -/+1.8e308)
        res.best_bound = math.nan
    if status == "optimal" and has_x and not math.isfinite(res.best_bound):
        res.best_bound = res.objective
    if status == "optimal" and has_x and model.num_int == 0 and math.isfinite(res.objective):
        # an LP solved to optimality is its own bound; HiGHS reports its MIP dual bound, 0.0 on a
        # model without integers (a network whose ReLUs are all stable: the optimum 24.7, "bound" 0)
        res.best_bound = res.objective
    if math.isfinite(res.best_bound):
        res.bound_source = "solver"
    if status in ("feasible", "no_solution") and not _stopped_bound_proven(model, res):
        res.best_bound = lp_relaxation_bound(model, time_limit)
        res.bound_source = "lp_relaxation" if math.isfinite(res.best_bound) else ""
    return res


def _stopped_bound_proven(model: mip.Model, res: SolveResult) -> bool:
    """Whether the bound of a search stopped by a limit (status feasible / no_solution) was
    proven. Any bound on the wrong side of the incumbent is not. HiGHS and Gurobi report the
    bound of completed relaxations; CBC's is trusted only after branch and bound processed a
    node (inside the root it may be an unfinished simplex iterate) and only when it leaves a
    gap (a stopped search claiming gap 0 is CBC clamping such a bound to the incumbent)."""
    bound, obj = res.best_bound, res.objective
    if not math.isfinite(bound):
        return False
    maximize = model.sense == mip.MAXIMIZE
    scale = max(1.0, abs(obj)) if math.isfinite(obj) else 1.0
    if math.isfinite(obj) and (bound < obj - 1e-6 * scale if maximize else bound > obj + 1e-6 * scale):
        return False
    if model.solver_name.upper() != "CBC":
        return True
    nodes = cbc.node_count(model)
    if nodes is None or nodes < 1:
        return False
    return not (math.isfinite(obj) and abs(bound - obj) <= 1e-9 * scale)


def lp_relaxation_bound(model: mip.Model, time_limit=None) -> float:
    """The optimum of ``model``'s LP relaxation (integrality dropped), solved by HiGHS on the
    model as written to MPS — a valid bound of the MIP's optimum; NaN when HiGHS does not
    solve the LP to optimality within ``max(1, time_limit)`` seconds."""
    try:
        import highspy

        with tempfile.TemporaryDirectory(prefix="nn2mip-relax-") as tmp:
            path = os.path.join(tmp, "model.mps")
            write_model(model, path)
            h = highspy.Highs()
            h.setOptionValue("output_flag", False)
            if h.readModel(path) != highspy.HighsStatus.kOk:
                return math.nan
        h.setOptionValue("solve_relaxation", True)
        h.setOptionValue("time_limit", max(1.0, float(time_limit or 0.0)))
        maximize = model.sense == mip.MAXIMIZE
        h.changeObjectiveSense(highspy.ObjSense.kMaximize if maximize else highspy.ObjSense.kMinimize)
        h.changeObjectiveOffset(0.0)  # writers differ on the constant: add the model's own
        with no_cyclic_gc():
            h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return math.nan
        return float(h.getInfo().objective_function_value) + float(model.objective_const)
    except Exception:  # a bound is optional; its absence is reported as NaN, never raised
        return math.nan


def solve_model(model: mip.Model, *, time_limit=None, gap=None, start=None, tolerances=None,
                threads=None, isolate: bool = False, solver: str = "cbc", quadratic=None,
                options: dict | None = None) -> SolveResult:
    """Solve ``model`` and return a :class:`SolveResult`; never raises on solver failure.

    Args:
        time_limit: seconds; on hitting it the incumbent (status ``"feasible"``) is returned.
        gap: relative MIP gap at which to stop (python-mip's ``max_mip_gap``).
        start: a warm start, a list of ``(Var, value)`` (python-mip ``Model.start``).
        tolerances: e.g. ``{"integer_tol": 1e-9, "infeas_tol": 1e-9}``.
        isolate: solve in a child process (a fresh interpreter; the model travels as an MPS
            file); if the child dies, status is ``"error"`` with the exit code in ``message``.
        solver: the backend name: ``"gurobi"`` on a model built on CBC solves through gurobipy
            (:mod:`nn2mip.solvers.gurobi`); the child process rebuilds the model on it.
        quadratic: an exact objective replacing the model's, ``minimize sum w * (expr - target)**2``
            over ``[(expr, target, w), ...]`` (e.g. squared L2 to a goal); gurobipy only.
        options: backend options (:func:`nn2mip.solvers.check_solver_options` lists the names per backend),
            e.g. ``{"cuts": 0, "cbc:heur": "off"}`` for CBC; checked before anything is solved.

    Raises SolverError (not a status) for what a retry cannot fix: a refused warm start,
    tolerance or option, or a model larger than a size-limited Gurobi licence allows.
    """
    t0 = time.perf_counter()

    time_limit, gap = check_limits(time_limit, gap)

    options = check_solver_options(solver, options, model)
    if quadratic and not through_gurobipy(model, solver):
        raise SolverError(f"a quadratic objective needs solver='gurobi' through gurobipy (pip install gurobipy); "
                          f"{solver!r} solves linear models here: use the tangent-plane l2sq cost instead")
    extras = getattr(model, "_nn2mip_extras", None) or {}
    if extras.get("max0") and not through_gurobipy(model, solver):
        raise SolverError(f"the model holds Gurobi max_ general constraints (formulation 'gurobi-max'), which "
                          f"only solver='gurobi' through gurobipy solves, not {solver!r}")
    if extras.get("sos1") and not through_gurobipy(model, solver) and _unbounded_sos(model, extras["sos1"]):
        raise SolverError("an SOS1 pair (formulation 'sos1') has a variable with an infinite bound, and CBC's SOS "
                          "branching returns 'infeasible' on such models; give input_bounds=(lo, hi) so every "
                          "ReLU has finite bounds, or solve with solver='gurobi', which takes unbounded SOS sets")
    if extras.get("sos1") and not through_gurobipy(model, solver) and model.solver_name.upper() == "CBC":
        from nn2mip.formulations.sos1 import CBC_MIN_INTEGER_TOL

        itol = (tolerances or {}).get("integer_tol")
        if itol is not None and float(itol) < CBC_MIN_INTEGER_TOL:
            raise SolverError(f"integer_tol={itol:g} with SOS sets (formulation 'sos1') on CBC: below "
                              f"{CBC_MIN_INTEGER_TOL:g} its SOS branching returned wrong optima "
                              "(nn2mip.formulations.sos1); use integer_tol >= 1e-8, solver='gurobi', or 'bigm'")
    if isolate and (extras.get("max0") or extras.get("sos1")):
        raise SolverError("isolate=True sends the model to the child process as an MPS file, which does not "
                          "carry its SOS / general constraints (formulations 'sos1', 'gurobi-max'); solve "
                          "without isolate, or with formulation='bigm'")
    if isolate:
        res = _solve_isolated(model, time_limit, gap, start, tolerances, threads, solver, quadratic, options)
    elif through_gurobipy(model, solver):
        res = gurobi.solve(model, time_limit=time_limit, gap=gap, start=start, tolerances=tolerances,
                                   threads=threads, quadratic=quadratic, options=options)
    else:
        _set_params(model, time_limit, gap, tolerances, threads, options)
        if start:
            try:
                model.start = list(start)
            except Exception as exc:
                raise SolverError(f"the warm start was refused by the solver: {exc}") from exc
        status, msg = _optimize(model, time_limit)
        res = _collect(model, status, time_limit) if status != "error" else SolveResult("error", message=msg)
        res.message = res.message or msg
    res.seconds = time.perf_counter() - t0
    return res


def _unbounded_sos(model: mip.Model, pairs) -> bool:
    cols = model.vars
    return any(cols[j].ub >= mip.INF for pair in pairs for j in pair)


def _child_main(job_path: str) -> None:
    """Entry point of the solver child process: read the job, solve, pickle the result."""
    import pickle

    with open(job_path, "rb") as f:
        job = pickle.load(f)
    if os.environ.get("NN2MIP_TEST_CRASH_SOLVER") == "1":  # lets the tests prove a crash is survived
        import signal
        os.kill(os.getpid(), signal.SIGSEGV)
    try:
        m = make_model(job["solver"])
        if through_gurobipy(m, job["solver"]):
            g = gurobi.read(job["model"], job["sense"], job["const"], job["num_cols"], job["num_int"])
            if job["quadratic"]:
                gurobi.set_quadratic_objective(g, job["quadratic"])
            res = gurobi.optimize(g, time_limit=job["time_limit"], gap=job["gap"], start=job["start"],
                                          tolerances=job["tolerances"], threads=job["threads"], rows=job["num_rows"],
                                          options=job["options"])
            msg = res.message
        else:
            m.read(job["model"])
            m.sense = job["sense"]  # MPS carries no objective sense: a maximisation would be minimised
            _set_params(m, job["time_limit"], job["gap"], job["tolerances"], job["threads"], job["options"])
            if job["start"]:
                vars_ = m.vars
                m.start = [(vars_[i], v) for i, v in job["start"]]
            status, msg = _optimize(m, job["time_limit"])
            res = _collect(m, status, job["time_limit"]) if status != "error" else SolveResult("error", message=msg)
        out = ("ok", res.status, res.x, res.objective, res.best_bound, msg, res.bound_source)
    except SolverError as exc:  # not a crash: the parent raises it again
        out = ("solver_error", str(exc))
    except Exception as exc:  # reported; the parent turns it into status "error"
        out = ("exc", f"{type(exc).__name__}: {exc}")
    with open(job["result"] + ".tmp", "wb") as f:
        pickle.dump(out, f)
    os.replace(job["result"] + ".tmp", job["result"])


def _quadratic_terms(quadratic):
    if not quadratic:
        return None

    return gurobi.quadratic_terms(quadratic)


def _solve_isolated(model, time_limit, gap, start, tolerances, threads, solver, quadratic=None,
                    options=None) -> SolveResult:
    """Solve in a fresh interpreter (not a fork: the solver's state stays out of it, and a
    script without an ``if __name__ == "__main__"`` guard is not re-run as with spawn)."""
    import pickle
    import subprocess
    import sys

    with tempfile.TemporaryDirectory(prefix="nn2mip-solve-") as tmp:
        path = os.path.join(tmp, "model.mps")
        write_model(model, path)
        index = {v.idx: i for i, v in enumerate(model.vars)}
        # MPS keeps neither the objective sense nor its constant: they travel in the job
        job = {"model": path, "solver": solver, "sense": model.sense, "const": model.objective_const,
               "num_cols": model.num_cols, "num_int": model.num_int, "num_rows": model.num_rows,
               "time_limit": time_limit, "gap": gap, "tolerances": tolerances, "threads": threads,
               "options": options or {},
               "start": [(index[v.idx], float(val)) for v, val in (start or [])],
               "quadratic": _quadratic_terms(quadratic), "result": os.path.join(tmp, "result.pkl")}
        job_path = os.path.join(tmp, "job.pkl")
        with open(job_path, "wb") as f:
            pickle.dump(job, f)
        wait = None if time_limit is None else float(time_limit) * 2 + 60
        code = "import sys; from nn2mip.solvers.solve import _child_main; _child_main(sys.argv[1])"
        try:
            proc = subprocess.run([sys.executable, "-c", code, job_path], capture_output=True, text=True,
                                  timeout=wait)
        except subprocess.TimeoutExpired:
            return SolveResult("error", message=f"the solver process did not return within {wait:.0f} s and was killed")
        if not os.path.exists(job["result"]):
            tail = (proc.stderr or "").strip().splitlines()[-1:] or [""]
            return SolveResult("error", message=f"the solver process died (exit code {proc.returncode}) "
                                                f"{tail[0]}".strip())
        with open(job["result"], "rb") as f:
            msg = pickle.load(f)
    if msg[0] == "exc":
        return SolveResult("error", message=msg[1])
    if msg[0] == "solver_error":
        raise SolverError(msg[1])
    _, status, x, obj, bound, text, source = msg
    res = SolveResult(status, x=x, objective=obj, best_bound=bound, message=text, bound_source=source)
    if x is not None and len(x) != model.num_cols:
        return SolveResult("error", message=f"the solver process returned {len(x)} values for "
                                            f"{model.num_cols} columns")
    if x is not None and not quadratic:  # (a quadratic objective is not the model's: nothing to correct)
        # writers differ on the objective constant (CBC drops it, HiGHS keeps it): recompute
        # the objective from the values and shift the bound by the same offset
        objective = model.objective
        true_obj = objective.const + sum(c * x[v.idx] for v, c in objective.expr.items())
        res.best_bound = bound + (true_obj - obj) if math.isfinite(bound) else bound
        res.objective = true_obj
    return res
