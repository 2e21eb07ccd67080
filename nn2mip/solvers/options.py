"""Backend options for a solve, by each backend's own names, checked before anything runs.

``solve_model(..., options=)`` and ``Program.solve(solver_options=)`` / ``prog.solver_options``
take them: for CBC the python-mip ``Model`` attributes (:data:`CBC_OPTIONS`) and raw CBC
parameters as ``"cbc:NAME"``; for HiGHS its option names; for Gurobi its parameter names.
A typo is a SolverError naming the valid names, not a solver that silently exits: CBC stops
without solving on a raw parameter it does not know, so those are probed once.

On the push models, ``{"cuts": 0, "cbc:heur": "off"}`` with a warm start cut CBC's time to
optimality at horizon 1 by 3.8-8.6x: root cut passes and root heuristics took most of the
time (``bench/push_steps.py``, results/push/steps_bench_cpu.json).
"""
from __future__ import annotations

import contextlib
import os

import mip

from nn2mip.errors import SolverError
from nn2mip.solvers.solve import backend, make_model, no_cyclic_gc, solver_info

#: CBC options: python-mip ``Model`` attributes (value type, meaning). Raw CBC command-line
#: parameters go as ``"cbc:NAME"`` (e.g. ``{"cbc:heur": "off"}``), see :func:`check_solver_options`.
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
#: options set through solve()'s own arguments, per backend: refused as options so there is one way
_RESERVED = {
    "CBC": {"max_seconds": "time_limit=", "max_mip_gap": "gap=", "threads": "threads=", "verbose": "verbose="},
    "HIGHS": {"time_limit": "time_limit=", "mip_rel_gap": "gap=", "threads": "threads=", "output_flag": "verbose=",
              "solver": "the lp_method python-mip sets at every solve", "simplex_strategy": "the lp_method "
              "python-mip sets at every solve", "run_crossover": "the lp_method python-mip sets at every solve"},
    "GUROBI": {"TimeLimit": "time_limit=", "MIPGap": "gap=", "Threads": "threads=", "OutputFlag": "verbose="},
}
_CBC_PARAMS_OK: set = set()  # raw CBC parameter names CBC accepted (probed once each)


def check_solver_options(solver: str, options: dict | None, model: mip.Model | None = None) -> dict:
    """Validate ``options`` for ``solver`` and return them with converted values.

    Names per backend (all case-sensitive):

    * ``cbc``: the python-mip ``Model`` attributes of :data:`CBC_OPTIONS` (``cuts``,
      ``cut_passes``, ``clique``, ``preprocess``, ``emphasis``, ``max_nodes``, ``seed``,
      ``opt_tol``, ...), and raw CBC parameters as ``"cbc:NAME"`` (``"cbc:heur": "off"``,
      ``"cbc:rins": "off"``, ``"cbc:strong": 5``; CBC's own names, the ones its command line
      takes). An unknown raw name is found by a probe solve on a one-variable model; CBC does
      not check the *values* of raw parameters (a bad one is ignored).
    * ``highs``: HiGHS option names (``mip_heuristic_effort``, ``presolve``, ...), checked by
      HiGHS itself; values are converted to the option's type.
    * ``gurobi`` (through gurobipy): Gurobi parameter names (``MIPFocus``, ``Heuristics``,
      ``Cuts``, ...), checked by Gurobi when set.

    Time limit, gap, threads and verbosity have their own ``solve`` arguments and are refused
    here. Raises :class:`~nn2mip.errors.SolverError` naming the option, the backend and the
    valid names (or the closest ones).
    """
    if not options:
        return {}
    if not isinstance(options, dict):
        raise SolverError(f"solver options must be a dict of name -> value, got {type(options).__name__}")
    info = solver_info(solver)
    on = backend(info.name)
    if info.name == "gurobi" and on == "CBC":  # built on CBC, solved through gurobipy
        on = "GUROBI"
    elif on == "GRB":  # python-mip's own Gurobi backend: python-mip attributes, as on CBC
        on = "CBC"
    out = {}
    for key, val in options.items():
        if not isinstance(key, str):
            raise SolverError(f"solver option names must be strings, got {key!r}")
        if key in _RESERVED[on]:
            raise SolverError(f"solver option {key!r} ({info.name}): set it with solve's {_RESERVED[on][key]} "
                              "instead" if _RESERVED[on][key].endswith("=") else
                              f"solver option {key!r} ({info.name}) cannot be set: it is {_RESERVED[on][key]}")
        if on == "CBC":
            out[key] = _cbc_option(key, val, info.name)
        elif on == "HIGHS":
            out[key] = _highs_option(key, val, model)
        else:
            out[key] = _gurobi_option(key, val)
    return out


def _close(key: str, names) -> str:
    import difflib

    near = difflib.get_close_matches(key, list(names), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(map(repr, near))}?)" if near else ""


def _cbc_option(key: str, val, solver: str):
    if key.startswith("cbc:"):
        name = key[4:]
        if not name or not name.replace("_", "").replace("-", "").isalnum():
            raise SolverError(f"solver option {key!r} ({solver}): a raw CBC parameter needs a plain name, e.g. "
                              "'cbc:heur'")
        if isinstance(val, bool):
            val = "on" if val else "off"
        _probe_cbc_parameter(name, str(val), key)
        return str(val)
    if key not in CBC_OPTIONS:
        raise SolverError(f"unknown solver option {key!r} for {solver} (CBC through python-mip){_close(key, CBC_OPTIONS)}; "
                          f"valid: {', '.join(CBC_OPTIONS)}, or a raw CBC parameter as 'cbc:NAME' "
                          "(e.g. 'cbc:heur': 'off')")
    kind, what = CBC_OPTIONS[key]
    try:
        if kind in (mip.SearchEmphasis, mip.LP_Method):
            if isinstance(val, kind):
                return val
            if isinstance(val, str) and not val.strip().lstrip("-").isdigit():
                return kind[val.strip().upper()]
            return kind(int(val))
        return _as_type(kind, val)
    except (ValueError, KeyError, TypeError):
        raise SolverError(f"solver option {key!r} ({solver}): {val!r} is not a valid value; {key} is the {what}") \
            from None


def _as_type(kind, val):
    """``val`` as ``kind`` (bool, int, float or str), strings included ("off", "2", "1e-3");
    ValueError when it is not one (an int must be whole; a bool a yes/no word or 0/1)."""
    if kind is bool:
        if isinstance(val, str):
            low = val.strip().lower()
            if low not in ("1", "0", "true", "false", "on", "off", "yes", "no"):
                raise ValueError(val)
            return low in ("1", "true", "on", "yes")
        return bool(val)
    if kind is int:
        f = float(val)
        if f != int(f):
            raise ValueError(val)
        return int(f)
    return kind(val)


def _probe_cbc_parameter(name: str, value: str, key: str) -> None:
    """CBC stops without solving on a parameter name it does not know ("Unrecognized
    parameter"): try the name once on a one-variable model so a typo fails here, clearly."""
    if name in _CBC_PARAMS_OK:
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
    _CBC_PARAMS_OK.add(name)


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


def _gurobi_option(key: str, val):
    """Gurobi parameter names (case-insensitive, as in Gurobi); values are checked when set."""
    from nn2mip.solvers import gurobi as solvers_gurobi

    gp = solvers_gurobi.gurobipy_module()
    names = [n for n in dir(gp.GRB.Param) if not n.startswith("_")] if gp is not None else []
    if names and key.lower() not in {n.lower() for n in names}:
        raise SolverError(f"unknown solver option {key!r} for gurobi: not a Gurobi parameter{_close(key, names)}; "
                          "see Gurobi's parameter reference (e.g. MIPFocus, Heuristics, Cuts, Presolve)")
    return val


_HIGHS_TYPES = {0: "bool", 1: "int", 2: "double", 3: "string"}


def _highs_option(key: str, val, model):
    from mip import highs as mhighs

    if model is None or model.solver_name.upper() != "HIGHS":
        model = make_model("highs")
    solver = model.solver
    t = mhighs.ffi.new("int*")
    if solver._lib.Highs_getOptionType(solver._model, key.encode("utf-8"), t) != 0:
        raise SolverError(f"unknown solver option {key!r} for highs: not a HiGHS option name (see HiGHS' option "
                          "list, e.g. mip_heuristic_effort, presolve, mip_detect_symmetry, random_seed)")
    kind = _HIGHS_TYPES.get(int(t[0]), "string")
    try:
        return _as_type({"bool": bool, "int": int, "double": float}.get(kind, str), val)
    except (ValueError, TypeError):
        raise SolverError(f"solver option {key!r} (highs): {val!r} is not a valid {kind}") from None


def apply_solver_options(model: mip.Model, options: dict) -> None:
    """Set validated options (:func:`check_solver_options`) on a python-mip ``model``: python-mip
    attributes with ``setattr``, raw ``cbc:`` parameters with CBC's parameter call, HiGHS
    options through its C API (a value HiGHS refuses raises SolverError). They stay set on
    this model; a rebuilt model needs them again (``Program.solver_options`` does that)."""
    on = model.solver_name.upper()
    for key, val in options.items():
        if on == "HIGHS":
            solver = model.solver
            setter = {bool: solver._set_bool_option_value, int: solver._set_int_option_value,
                      float: solver._set_double_option_value}.get(type(val), solver._set_string_option_value)
            try:
                setter(key, int(val) if isinstance(val, bool) else val)
            except Exception as exc:
                raise SolverError(f"HiGHS refused option {key}={val!r} ({exc})") from exc
        elif key.startswith("cbc:"):
            if on != "CBC":
                raise SolverError(f"solver option {key!r} is a raw CBC parameter; this model is on {on}")
            from mip.cbc import cbc_set_parameter

            cbc_set_parameter(model.solver, key[4:], str(val))
        else:
            setattr(model, key, val)
