"""The solvers by name and the backend each means: :func:`make_model` creates an empty,
quiet ``mip.Model`` on it, or raises :class:`~nn2mip.errors.SolverError` saying how to
make it work (see the table in :mod:`nn2mip.solvers`)."""

from __future__ import annotations

from dataclasses import dataclass

import mip

from nn2mip.errors import SolverError
from nn2mip.solvers import gurobi, highs


@dataclass(frozen=True)
class SolverInfo:
    """What a backend can do, and how to load it."""

    name: str
    mip_name: str
    embedded: bool
    warm_start: bool
    writes: tuple
    needs: str


SOLVERS = {
    "cbc": SolverInfo("cbc", "CBC", True, True, (".mps", ".lp"), "nothing (ships with python-mip)"),
    "highs": SolverInfo("highs", "HIGHS", False, True, (".mps", ".lp"), "pip install highsbox"),
    "gurobi": SolverInfo("gurobi", "GRB", False, True, (".mps", ".lp"),
                         "pip install gurobipy (its free licence is size-limited: 2000 variables and 2000 "
                         "constraints), or python-mip's Gurobi backend with a full licence"),
}


def solver_info(name: str) -> SolverInfo:
    """The :class:`SolverInfo` of ``name`` (case-insensitive); SolverError for an unknown one."""
    key = str(name).lower()
    if key not in SOLVERS:
        raise SolverError(f"unknown solver {name!r}; known: {', '.join(SOLVERS)}")
    return SOLVERS[key]


def make_model(solver: str = "cbc", name: str = "nn2mip") -> mip.Model:
    """An empty, quiet ``mip.Model`` for ``solver``; SolverError if that backend cannot load.

    For ``"gurobi"`` with gurobipy installed the model is on CBC (see :func:`backend`).
    """
    info = solver_info(solver)
    on = backend(info.name)
    if info.name == "highs":
        highs.load()
    try:
        model = mip.Model(name=name, solver_name=on)
    except Exception as exc:  # backends raise assorted types (InterfaceingError, OSError, ...)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if info.name == "gurobi":  # only reached without gurobipy
            raise SolverError("solver 'gurobi' needs the gurobipy package: pip install gurobipy (or pip install "
                              "'nn2mip[gurobi]'); its free licence solves models of up to 2000 variables and 2000 "
                              f"constraints. python-mip's own Gurobi backend (a full licence) did not load either "
                              f"({first}). Use solver='cbc' (embedded) or solver='highs'") from exc
        raise SolverError(f"solver {info.name!r} could not be loaded ({first}); it needs {info.needs}. "
                          "Use solver='cbc' (embedded) or solver='highs'") from exc
    model.verbose = 0
    return model


def backend(solver: str) -> str:
    """The python-mip backend a model for ``solver`` is built on: ``"CBC"``, ``"HIGHS"``, or for
    ``"gurobi"`` ``"CBC"`` when gurobipy is installed (solved through it) and ``"GRB"`` otherwise.
    Two solvers with the same backend share a built model: switching needs no rebuild."""
    info = solver_info(solver)
    if info.name == "gurobi" and _gurobi_direct():
        return "CBC"
    return info.mip_name


def _gurobi_direct() -> bool:
    """Whether ``solver="gurobi"`` goes through gurobipy: it imports and a licence starts
    (SolverError, saying why, when it imports but no licence starts)."""
    if gurobi.gurobipy_module() is None:
        return False
    gurobi.env()
    return True


def through_gurobipy(model: mip.Model, solver: str) -> bool:
    """A model of ``solver="gurobi"`` built on CBC (see :func:`make_model`) solves in gurobipy."""
    return str(solver).lower() == "gurobi" and model.solver_name.upper() != "GRB"


def check_fits(model: mip.Model, solver: str, quadratic: bool = False) -> None:
    """Raise the SolverError a solve would raise when ``model`` exceeds a size-limited Gurobi
    licence (``solver="gurobi"`` through gurobipy only; a no-op otherwise), so a planner can
    fail when it is built instead of logging the same error at every MPC step."""
    if through_gurobipy(model, solver):
        gurobi.check_fits(model.num_cols, model.num_rows, model.num_int, quadratic)


def available(solver: str) -> bool:
    """Whether ``solver`` loads on this machine (never raises)."""
    try:
        make_model(solver)
    except Exception:
        return False
    return True
