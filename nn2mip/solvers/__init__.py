"""Solver backends: an empty model on a backend, a solve, model files. Import as ``nn2mip.solvers``.

=========  ================================  =============================================
name       backend                           needs
=========  ================================  =============================================
``cbc``    ``CBC`` (embedded, ``cbcbox``)    nothing: the default
``highs``  ``HIGHS``                         the ``highsbox`` package (python-mip cannot use
                                             ``highspy``'s module, which hides the C API)
``gurobi`` ``gurobipy`` directly (the model  ``pip install gurobipy`` (extra ``gurobi``); its
           is built on CBC and handed over   free licence is size-limited to 2000 variables
           at solve time, see                and 2000 constraints. Without gurobipy,
           :mod:`nn2mip.solvers.gurobi`)     python-mip's ``GRB`` backend with a full licence
=========  ================================  =============================================

Why gurobipy and not python-mip's ``GRB`` backend: the latter refuses the pip wheel's
size-limited licence ("Gurobi environment could not be loaded"), which works only through
gurobipy. When gurobipy is installed it is always the route (any licence it finds, full or
restricted); python-mip's backend is used only when gurobipy is missing.

One job a module, each importing only the ones above it in this list:

* :mod:`.base`: what every solve shares: :class:`SolveResult` (the answer by column
  index) and :func:`no_cyclic_gc` (python-mip's cffi calls and the garbage collector);
* :mod:`.cbc`, :mod:`.highs`: what is particular to each backend (CBC's raw parameters,
  HiGHS' loading and options through its C API);
* :mod:`.io`: :func:`write_model`, a model written to exactly the path asked for, atomically;
* :mod:`.gurobi`: the gurobipy route (a CBC-built model copied into gurobipy at solve time);
* :mod:`.backend`: the solvers by name (:data:`SOLVERS`), the backend a name means and
  :func:`make_model`, an empty model on it (or a SolverError saying how to get it);
* :mod:`.options`: backend options by each backend's own names, checked before anything runs;
* :mod:`.solve`: :func:`solve_model`, in process or in a child process (a solver crash
  becomes status ``"error"``).
"""

from nn2mip.solvers.backend import (
           SOLVERS,
           SolverInfo,
           available,
           backend,
           check_fits,
           make_model,
           solver_info,
)
from nn2mip.solvers.base import SolveResult, no_cyclic_gc
from nn2mip.solvers.io import WRITE_FORMATS, write_model
from nn2mip.solvers.options import CBC_OPTIONS, apply_solver_options, check_solver_options
from nn2mip.solvers.solve import check_limits, lp_relaxation_bound, solve_model

__all__ = ["SOLVERS", "SolverInfo", "solver_info", "make_model", "backend", "available", "check_fits",
           "SolveResult", "no_cyclic_gc", "WRITE_FORMATS", "write_model", "CBC_OPTIONS", "check_solver_options",
           "apply_solver_options", "check_limits", "lp_relaxation_bound", "solve_model"]
