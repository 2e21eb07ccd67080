"""What is particular to CBC, python-mip's embedded backend: the python-mip attributes that
set its search (:data:`CBC_OPTIONS`) and its raw command-line parameters, probed by name
because CBC stops without solving on one it does not know."""

from __future__ import annotations

import contextlib
import os

import mip

from nn2mip.errors import SolverError
from nn2mip.solvers.base import no_cyclic_gc

#: CBC options: python-mip ``Model`` attributes (value type, meaning). Raw CBC command-line
#: parameters go as ``"cbc:NAME"`` (e.g. ``{"cbc:heur": "off"}``), see :func:`nn2mip.solvers.options.check_solver_options`.
CBC_OPTIONS = {
    "cuts": (int, "cut level: -1 automatic, 0 off, 1 normal, 2 aggressive, 3 very aggressive"),
    "cut_passes": (int, "cut passes at the root (-1: CBC's choice)"),
    "clique": (int, "clique cuts: -1 automatic, 0 off, 1 forced on"),
    "preprocess": (int, "preprocessing: -1 automatic, 0 off, 1 on"),
    "emphasis": (mip.SearchEmphasis, "search emphasis: 0/default, 1/feasibility, 2/optimality"),
    "lp_method": (mip.LP_Method, "LP algorithm: 0/auto, 1/dual, 2/primal, 3/barrier, ..."),
    "max_nodes": (int, "node limit"),
    "max_solutions": (int, "stop after this many feasible solutions"),
    "max_iter": (int, "simplex iteration limit"),
    "seed": (int, "random seed"),
    "pump_passes": (int, "feasibility pump passes"),
    "sol_pool_size": (int, "solutions kept in the pool"),
    "round_int_vars": (bool, "round integer variables of the solution"),
    "cutoff": (float, "an upper bound on the objective (minimisation)"),
    "opt_tol": (float, "dual (optimality) tolerance"),
    "integer_tol": (float, "integrality tolerance"),
    "infeas_tol": (float, "primal feasibility tolerance"),
    "max_mip_gap_abs": (float, "absolute MIP gap"),
}
_PARAMS_OK: set = set()  # raw CBC parameter names CBC accepted (probed once each)


def probe_parameter(name: str, value: str, key: str) -> None:
    """CBC stops without solving on a parameter name it does not know ("Unrecognized
    parameter"): try the name once on a one-variable model so a typo fails here, clearly."""
    if name in _PARAMS_OK:
        return
    from mip.cbc import cbc_set_parameter

    m = mip.Model(solver_name="CBC")
    m.verbose = 0
    x = m.add_var(var_type=mip.BINARY)
    m.objective = mip.minimize(x)
    with no_cyclic_gc(), _quiet_stdout():
        cbc_set_parameter(m.solver, name, value)
        st = m.optimize(max_seconds=5)
    if st != mip.OptimizationStatus.OPTIMAL:
        raise SolverError(f"solver option {key!r}: CBC does not know the parameter {name!r}; raw CBC parameters "
                          "are CBC's command-line names (e.g. heur, rins, feaspump, strong, trust, passF), or use a "
                          f"python-mip option: {', '.join(CBC_OPTIONS)}")
    _PARAMS_OK.add(name)


def set_parameter(model: mip.Model, name: str, value) -> None:
    """Set the raw CBC parameter ``name`` (a name :func:`probe_parameter` accepted) on ``model``."""
    from mip.cbc import cbc_set_parameter

    cbc_set_parameter(model.solver, name, str(value))


@contextlib.contextmanager
def _quiet_stdout():
    """Silence the C library's stdout (CBC prints "Unrecognized parameter" even when quiet)."""
    import sys

    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (e.g. captured): nothing to hide
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


_NODE_COUNT = None  # Cbc_getNodeCount, declared on python-mip's cffi handle once


def node_count(model: mip.Model) -> int | None:
    """Branch-and-bound nodes CBC processed in the last solve of ``model``; None when the
    CBC library does not say (python-mip 2.0 does not expose the count itself)."""
    global _NODE_COUNT
    try:
        from mip import cbc

        with no_cyclic_gc():
            if _NODE_COUNT is None:
                try:
                    cbc.ffi.cdef("int Cbc_getNodeCount(Cbc_Model *model);")
                except Exception:  # declared before (by another copy of this module)
                    pass
                _NODE_COUNT = cbc.cbclib.Cbc_getNodeCount
            return int(_NODE_COUNT(model.solver._model))
    except Exception:
        return None
