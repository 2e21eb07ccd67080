"""What every formulation provides: :class:`Formulation` and the :class:`CutReport` of a cut loop."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class CutReport:
    """What one root cut loop did: LP bounds per round (the first is the plain relaxation's),
    cuts added per round, how many stayed in the model (``kept``) and the seconds it took."""

    bounds: list = field(default_factory=list)
    cuts_per_round: list = field(default_factory=list)
    seconds: float = 0.0
    lp_status: str = ""
    kept: int = 0

    @property
    def cuts(self) -> int:
        """Cuts added in all."""
        return int(sum(self.cuts_per_round))

    @property
    def root_bound(self) -> float:
        """The LP bound after the last round (NaN when no LP solved)."""
        return self.bounds[-1] if self.bounds else float("nan")


class Formulation:
    """How unstable ReLUs are written. Emission always writes the big-M rows (``nn2mip.emit``);
    a formulation may add valid inequalities on top, before a solve, through :meth:`strengthen`.

    ``keeps_rows`` asks emit to record each affine node's rows (``EmitRecord.affine``), which
    inequalities over a ReLU's inputs need (dense arrays for dense layers, CSR arrays for
    sparse ones). Max (pooling) nodes are written exactly by emission in every formulation
    (``EmitRecord.maxes``); a formulation may strengthen them too.
    """

    name = ""
    keeps_rows = False
    #: how emit writes an unstable ReLU: ``"bigm"`` (rows and a binary), ``"sos1"`` (a slack and
    #: an SOS1 pair, :mod:`nn2mip.formulations.sos1`) or ``"max"`` (Gurobi's ``max_(x, 0)``)
    encoding = "bigm"
    #: the solvers it can be solved with (None: all)
    solvers: tuple | None = None

    def check_solver(self, solver: str) -> None:
        """Raise :class:`~nn2mip.formulations.FormulationError` when ``solver`` cannot take it."""
        if self.solvers is not None and str(solver).lower() not in self.solvers:
            from nn2mip.formulations import FormulationError

            raise FormulationError(self.solver_message(solver))

    def needs_bounds(self, solver: str) -> bool:
        """Whether unstable ReLUs need finite pre-activation bounds on ``solver`` (big-M does)."""
        return self.encoding == "bigm"

    def solver_message(self, solver: str) -> str:
        return (f"formulation {self.name!r} needs solver {' or '.join(repr(s) for s in self.solvers)}, not "
                f"{solver!r}; formulation='bigm' works with every solver")

    def strengthen(self, model, records, time_limit: float | None = None) -> tuple[list, CutReport | None]:
        """Add valid inequalities to ``model`` for the units in ``records`` (``EmitRecord`` s);
        return the added ``mip.Constr`` s and a report (None when the formulation adds nothing)."""
        return [], None

    def extend(self, model, graph, record, prefix: str = "") -> int:
        """Write the formulation's own variables and rows for one emitted graph copy (``graph``,
        its ``EmitRecord``), right after emission; returns the variables added (0: none)."""
        return 0

    def complete_start(self, records, pairs: dict) -> None:
        """Add start values of the variables :meth:`extend` wrote to ``pairs`` (model column
        index -> ``(var, value)``, the values of a warm start's emitted variables)."""

    def __repr__(self):
        return f"{type(self).__name__}()"
