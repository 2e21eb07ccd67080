"""Programs: a network, or a dynamics model unrolled over a horizon, as a python-mip model.

``nn2mip.compile(net, input_bounds=(lo, hi))`` emits a plain network once
(:class:`NetworkProgram`: ``inputs``, ``outputs``, ``model``);
``nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, history=h, ...)`` unrolls a
dynamics model (:class:`Program`, whose docstring states the dynamics contract). Both come
from :func:`compile_program`.

One job a module:

* :mod:`.compile`: :func:`compile_program`, lowering and the choice between the two;
* :mod:`.horizon`: :class:`Program`, the horizon unroll (per-step bounds and passes, emission);
* :mod:`.network`: :class:`NetworkProgram`;
* :mod:`.base`: what both share: rebuilds, constraint builders, solve, write, warm starts;
* :mod:`.costs`: the distance costs written as rows (``Program.minimize_distance`` and the
  planners' :class:`nn2mip.control.costs.Cost`);
* :mod:`.solution`: :class:`Solution` (what a solve returns) and :class:`Stats`.

Files are written by :func:`nn2mip.solvers.write_model` (re-exported here), solves run
through :mod:`nn2mip.solvers`.
"""

from nn2mip.emit import safe_name
from nn2mip.program.base import ProgramBase
from nn2mip.program.compile import compile_program
from nn2mip.program.horizon import Program
from nn2mip.program.network import NetworkProgram
from nn2mip.program.solution import Solution, Stats
from nn2mip.solvers.io import WRITE_FORMATS, write_model

__all__ = ["compile_program", "Program", "NetworkProgram", "ProgramBase", "Solution", "Stats", "write_model",
           "WRITE_FORMATS", "safe_name"]
