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

import mip

from nn2mip.errors import SolverError
from nn2mip.solvers import gurobi, highs
from nn2mip.solvers.backend import backend, solver_info
from nn2mip.solvers.cbc import CBC_OPTIONS, probe_parameter, set_parameter

#: options set through solve()'s own arguments, per backend: refused as options so there is one way
_RESERVED = {
    "CBC": {"max_seconds": "time_limit=", "max_mip_gap": "gap=", "threads": "threads=", "verbose": "verbose="},
    "HIGHS": {"time_limit": "time_limit=", "mip_rel_gap": "gap=", "threads": "threads=", "output_flag": "verbose=",
              "solver": "the lp_method python-mip sets at every solve", "simplex_strategy": "the lp_method "
              "python-mip sets at every solve", "run_crossover": "the lp_method python-mip sets at every solve"},
    "GUROBI": {"TimeLimit": "time_limit=", "MIPGap": "gap=", "Threads": "threads=", "OutputFlag": "verbose="},
}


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
        probe_parameter(name, str(val), key)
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


def _gurobi_option(key: str, val):
    """Gurobi parameter names (case-insensitive, as in Gurobi); values are checked when set."""
    gp = gurobi.gurobipy_module()
    names = [n for n in dir(gp.GRB.Param) if not n.startswith("_")] if gp is not None else []
    if names and key.lower() not in {n.lower() for n in names}:
        raise SolverError(f"unknown solver option {key!r} for gurobi: not a Gurobi parameter{_close(key, names)}; "
                          "see Gurobi's parameter reference (e.g. MIPFocus, Heuristics, Cuts, Presolve)")
    return val


def _highs_option(key: str, val, model):
    kind = highs.option_kind(model, key)
    if kind is None:
        raise SolverError(f"unknown solver option {key!r} for highs: not a HiGHS option name (see HiGHS' option "
                          "list, e.g. mip_heuristic_effort, presolve, mip_detect_symmetry, random_seed)")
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
            highs.set_option(model, key, val)
        elif key.startswith("cbc:"):
            if on != "CBC":
                raise SolverError(f"solver option {key!r} is a raw CBC parameter; this model is on {on}")
            set_parameter(model, key[4:], val)
        else:
            setattr(model, key, val)
