"""Formulations without big-M constants: SOS1 complementarity and Gurobi's general constraints.

``"sos1"`` (:class:`Sos1`): an unstable ReLU ``y = max(0, x)`` becomes ``x = y - s`` with
``y, s >= 0`` and the special ordered set of type 1 ``{y, s}`` (at most one of the two is
nonzero), so ``y = x+`` and ``s = x-``. The solver branches on the set instead of on a binary,
and no bound enters the rows: a unit with an infinite pre-activation bound can be emitted
(finite bounds still become the variables' bounds, ``y <= u``, ``s <= -l``, which keep the LP
relaxation bounded). HiGHS has no SOS constraints: refused. CBC takes them (python-mip
``Model.add_sos``) with two limits, measured on random ReLU nets against big-M: with
``integer_tol`` 1e-9 its SOS branching returned "optimal" with a wrong bound (0.03-0.12 above
the optimum, 3 of 20 2-6-5-1 nets and senses; none of 20 at 3e-9 or 1e-8, none of 30 3-8-8-1
nets at the default 1e-6 or at 1e-8), so a solve with SOS sets on CBC refuses ``integer_tol``
below :data:`CBC_MIN_INTEGER_TOL`; and a set with an infinite bound made it answer
"infeasible" on a feasible model, so on CBC every unit needs finite bounds
(:meth:`Sos1.needs_bounds`). Gurobi (through gurobipy, which gets the sets copied with the
model) takes unbounded units.

``"gurobi-max"`` (:class:`GurobiMax`): ``y = max_(x, 0)`` as a Gurobi general constraint
(``Model.addGenConstrMax``), which Gurobi reformulates itself; only ``solver="gurobi"``
through gurobipy. The CBC-side model holds the variables only, so it cannot be solved or
written elsewhere: :meth:`check_solver` refuses other solvers, ``write`` refuses a file.

Max pooling windows follow the formulation too (:func:`nn2mip.emit._max_without_bigm`): under
``"sos1"`` ``y - x_j = s_j >= 0`` with weights ``lam_j`` summing to 1 and an SOS1 set
``{s_j, lam_j}`` per candidate; under ``"gurobi-max"`` Gurobi's ``y = max_(x_j)``.

Either leaves ``EmitRecord.binaries`` empty: the program has no big-M binaries to warm-start
or cut (the ideal cuts do not apply).
"""

from __future__ import annotations

from nn2mip.formulations.base import Formulation

#: the smallest ``integer_tol`` a CBC solve with SOS sets accepts (1e-9 gave wrong optima, above)
CBC_MIN_INTEGER_TOL = 1e-8


class Sos1(Formulation):
    """``x = y - s``, ``y, s >= 0``, SOS1 ``{y, s}`` per unstable ReLU: no big-M, no binary."""

    name = "sos1"
    encoding = "sos1"
    solvers = ("cbc", "gurobi")

    def needs_bounds(self, solver: str) -> bool:
        return str(solver).lower() != "gurobi"  # CBC: see the module docstring

    def solver_message(self, solver: str) -> str:
        if str(solver).lower() == "highs":
            return ("formulation 'sos1' needs SOS constraints, which HiGHS does not have; use solver='cbc' or "
                    "'gurobi', or formulation='bigm' with HiGHS")
        return super().solver_message(solver)


class GurobiMax(Formulation):
    """``y = max_(x, 0)`` per unstable ReLU as a Gurobi general constraint (gurobipy only)."""

    name = "gurobi-max"
    encoding = "max"
    solvers = ("gurobi",)

    def solver_message(self, solver: str) -> str:
        return (f"formulation 'gurobi-max' writes Gurobi general constraints (addGenConstrMax), which only "
                f"solver='gurobi' (through gurobipy) solves, not {solver!r}; use formulation='sos1' (CBC) or "
                "'bigm' (any solver)")
