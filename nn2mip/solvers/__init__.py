"""Solver backends (see :mod:`nn2mip.solvers.solve`)."""

from nn2mip.solvers.options import CBC_OPTIONS, apply_solver_options, check_solver_options
from nn2mip.solvers.solve import (
    SOLVERS,
    SolveResult,
    SolverInfo,
    available,
    backend,
    check_fits,
    check_limits,
    lp_relaxation_bound,
    make_model,
    no_cyclic_gc,
    solve_model,
    solver_info,
)

__all__ = ["SOLVERS", "SolverInfo", "solver_info", "make_model", "backend", "available", "check_fits",
           "SolveResult", "no_cyclic_gc", "CBC_OPTIONS", "check_solver_options", "apply_solver_options",
           "check_limits", "lp_relaxation_bound", "solve_model"]
