"""Formulations without big-M constants: SOS1 complementarity and Gurobi's general constraints.

``"sos1"`` (:class:`Sos1`): an unstable ReLU ``y = max(0, x)`` becomes ``x = y - s`` with
``y, s >= 0`` and the special ordered set of type 1 ``{y, s}`` (at most one of the two is
nonzero), so ``y = x+`` and ``s = x-``. The solver branches on the set instead of on a binary,
and no bound enters the rows: a unit with an infinite pre-activation bound can be emitted
(finite bounds still become the variables' bounds, ``y <= u``, ``s <= -l``, which keep the LP
relaxation bounded). Solved by Gurobi (through gurobipy, which gets the sets copied with the
model), unbounded units included. Refused on the other backends: HiGHS has no SOS constraints,
and CBC, which takes them (python-mip ``Model.add_sos``), proved wrong optima with them: on
random 2-6-5-1 nets over ``[-1, 1]^2`` it returned "optimal" with a bound 0.03-0.12 worse than
big-M's optimum (and Gurobi's, on the same rows and sets) in 3 of 8 seeds and senses, with
presolve, preprocessing, cuts and heuristics off alike; and with an infinite bound in a set it
answered "infeasible" on feasible models.

``"gurobi-max"`` (:class:`GurobiMax`): ``y = max_(x, 0)`` as a Gurobi general constraint
(``Model.addGenConstrMax``), which Gurobi reformulates itself; only ``solver="gurobi"``
through gurobipy. The CBC-side model holds the variables only, so it cannot be solved or
written elsewhere: :meth:`check_solver` refuses other solvers, ``write`` refuses a file.

Either leaves ``EmitRecord.binaries`` empty: the program has no big-M binaries to warm-start
or cut (the ideal cuts do not apply).
"""

from __future__ import annotations

from nn2mip.formulations.base import Formulation


class Sos1(Formulation):
    """``x = y - s``, ``y, s >= 0``, SOS1 ``{y, s}`` per unstable ReLU: no big-M, no binary (Gurobi)."""

    name = "sos1"
    encoding = "sos1"
    solvers = ("gurobi",)

    def solver_message(self, solver: str) -> str:
        if str(solver).lower() == "highs":
            return ("formulation 'sos1' needs SOS constraints, which HiGHS does not have; use solver='gurobi', or "
                    "formulation='bigm' with HiGHS")
        return (f"formulation 'sos1' solves with solver='gurobi' only: CBC's SOS branching proved wrong optima on "
                f"random ReLU nets (nn2mip.formulations.sos1); use formulation='bigm' or 'ideal' with {solver!r}")


class GurobiMax(Formulation):
    """``y = max_(x, 0)`` per unstable ReLU as a Gurobi general constraint (gurobipy only)."""

    name = "gurobi-max"
    encoding = "max"
    solvers = ("gurobi",)

    def solver_message(self, solver: str) -> str:
        return (f"formulation 'gurobi-max' writes Gurobi general constraints (addGenConstrMax), which only "
                f"solver='gurobi' (through gurobipy) solves, not {solver!r}; use formulation='sos1' (CBC) or "
                "'bigm' (any solver)")
