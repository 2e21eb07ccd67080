"""``nn2mip.compile``: :func:`compile_program` lowers a model and builds a
:class:`~nn2mip.program.network.NetworkProgram` (no horizon) or a
:class:`~nn2mip.program.horizon.Program`."""

from __future__ import annotations

import numpy as np

from nn2mip import sizing
from nn2mip.emit import check_emittable
from nn2mip.errors import MissingBoundsError, ShapeError
from nn2mip.formulations import get_formulation
from nn2mip.lowering import lower
from nn2mip.program.base import bounds_pair
from nn2mip.program.horizon import Program
from nn2mip.program.milp_bounds import add_milp_record, check_method, check_milp_time, milp_tighten
from nn2mip.program.network import NetworkProgram
from nn2mip.program.step_bounds import BoundReport, check_budget, check_scope, lp_tighten


def compile_program(model, horizon: int | None = None, *, input_bounds=None, state_dim: int | None = None,
                    action_dim: int | None = None, history: int = 1, state_bounds=None, action_bounds=None,
                    action_values=None, initial=None, passes="default", bounds_through_time: bool | None = None,
                    frontend: str | None = None, solver: str = "cbc", debug: bool = False, name: str | None = None,
                    step_passes=None, max_size: int | None = sizing.DEFAULT_MAX_SIZE, progress: bool = False,
                    formulation="bigm", bound_budget=None, bound_solver: str = "highspy",
                    bound_scope: str = "horizon", bound_method: str = "lp", bound_milp_time=None,
                    **lower_options):
    """Compile ``model`` into a :class:`NetworkProgram` (no ``horizon``) or a :class:`Program`.

    Args:
        model: anything :func:`nn2mip.lower` accepts, or an IR Graph.
        horizon: steps to unroll; ``None`` emits the network once with ``input_bounds``.
        input_bounds: ``(lo, hi)`` of the network input (plain networks).
        state_dim, action_dim, history: the dynamics contract (module docstring).
        state_bounds: ``(lo, hi)`` box of every state: bounds of the initial state until
            :meth:`Program.set_initial` fixes it, and constraints on predicted states.
        action_bounds: ``(lo, hi)`` of every action.
        action_values: discrete actions: one list of allowed values (all dims) or one per
            dim; each action becomes a choice among them through binaries.
        initial: ``(states_hist, actions_hist)`` (or just the current state for history 1),
            as in :meth:`Program.set_initial`.
        passes: ``"default"``, a list of passes, or ``None`` — the naive build (no passes;
            with a horizon also static per-step bounds, unless ``bounds_through_time``).
        bounds_through_time: propagate per-step bounds from the initial window (default:
            True, False when ``passes is None``; False needs finite ``state_bounds``).
        step_passes: the passes re-run on every step's graph copy once its input bounds are
            set (default: interval + symbolic bounds with forms through time + stable ReLU,
            ``nn2mip.passes.step_passes()``, see the module doc; ``step_passes(symbolic=False)``
            is the interval-only pipeline; add e.g. ``LpBounds()`` after a ``SymbolicBounds()`` here). A leading
            ``IntervalBounds(reset=True)`` runs once, the rest to a fixpoint; a
            ``SymbolicBounds`` in the list gets the window's linear forms.
        frontend, debug, lower_options: forwarded to :func:`nn2mip.lower`.
        solver: the backend the model is built on (``solve`` may switch; see there).
        max_size: refuse (:class:`~nn2mip.sizing.ProgramTooLargeError`, before building) a
            program whose estimated size (:func:`nn2mip.sizing.estimate`: MIP nonzeros plus the
            coefficients bound propagation carries, which grow with the horizon squared) is
            past this; ``None`` for no limit.
        progress: show a progress bar over the steps while building.
        formulation: how unstable ReLUs are written: ``"bigm"`` (the default) or ``"ideal"``
            (big-M plus the ideal-formulation cuts of Anderson et al. 2020, separated at the
            root before every solve), ``"sos1"`` (SOS1 complementarity, no big-M: CBC, Gurobi),
            ``"gurobi-max"`` (Gurobi's max_ general constraint, solver="gurobi"), or a :class:`nn2mip.formulations.Formulation` instance
            (``Ideal(rounds=5)``); see :mod:`nn2mip.formulations`. ``"partition"``: big-M plus the
            partition-based rows of Tsay et al. (2021), ``Partition(n=2)`` parts per unit.
        approximate (a lower option): ``{"tanh": 0.01, ...}`` compiles tanh / sigmoid / softplus /
            SiLU as piecewise-linear interpolants within that maximum error over each unit's
            pre-activation bounds (:mod:`nn2mip.smooth`); plain networks (``input_bounds=``) only.
        bound_budget: seconds of LP bound tightening (:class:`nn2mip.passes.LpBounds`) per build,
            after the default passes: on the network, or on every horizon step's graph once its
            window is set (again at every ``set_initial`` re-tightening); None or 0: none. What
            it did is ``prog.bound_report`` (:mod:`nn2mip.program.step_bounds`).
        bound_solver: the backend of those LPs, ``"highspy"`` (default) or ``"cbc"``.
        bound_scope: with a horizon, ``"horizon"`` (default): each step's units are tightened
            over one LP of the whole unroll before them (the plan's actions shared, the
            initial window fixed), so the states' correlations count; ``"step"``: over the step's
            window box alone (cheaper LPs, looser). See :class:`nn2mip.program.step_bounds.HorizonLP`.
        bound_method: ``"lp"`` (default) or ``"milp"``: after the LPs, what is left of each step's
            share of ``bound_budget`` goes to MIPs (MIPVerify's progressive tightening, layer by
            layer): each still-unstable unit, and each next-state unit, is maximised and minimised
            over the big-M MIP of the program so far (the unroll, or the step's box with
            ``bound_scope="step"``), taking only HiGHS' proven dual bound (highspy, whatever
            ``bound_solver``). :mod:`nn2mip.program.milp_bounds`.
        bound_milp_time: seconds per bound MIP with ``bound_method="milp"`` (default 0.5); a MIP
            stopped there still gives its proven dual bound.
    """
    formulation = get_formulation(formulation)  # an unknown name fails before any lowering
    budget = None if bound_budget is None else check_budget(bound_budget)
    check_scope(bound_scope)
    check_method(bound_method)
    milp_time = check_milp_time(bound_milp_time)
    if horizon is None:
        for key, val in (("state_dim", state_dim), ("action_dim", action_dim), ("state_bounds", state_bounds),
                         ("action_bounds", action_bounds), ("action_values", action_values), ("initial", initial)):
            if val is not None:
                raise ShapeError(f"{key}= needs horizon=; for a plain network pass input_bounds=(lo, hi)")
        graph = lower(model, input_bounds=input_bounds, frontend=frontend, passes=passes, debug=debug,
                      **lower_options)
        formulation.check_solver(solver)
        report = None
        if budget is not None:
            report = BoundReport(budget=budget, method=bound_method)
            graph, step = lp_tighten(graph, budget, solver=bound_solver)
            if bound_method == "milp":
                graph, mstats = milp_tighten(graph, max(budget - step["seconds"], 0.0), milp_time)
                add_milp_record(step, graph, mstats)
            report.add(step)
        # fail here, naming the node, not midway through emit
        check_emittable(graph, "bigm" if formulation.needs_bounds(solver) else formulation.encoding)
        prog = NetworkProgram(graph, solver=solver, name=name or "net", formulation=formulation)
        prog.bound_report = report
        return prog
    if input_bounds is not None:
        raise ShapeError("with horizon= give state_bounds= and action_bounds= instead of input_bounds=")
    if lower_options.get("approximate") is not None:
        from nn2mip.smooth import ApproximationError

        raise ApproximationError("approximate= compiles plain networks (input_bounds=(lo, hi), no horizon=): the "
                                 "interpolants are built over bounds known when the model is lowered, and the "
                                 "per-step bounds of a horizon program are not")
    if state_dim is None or action_dim is None:
        raise ShapeError("horizon= needs state_dim= and action_dim= (the dynamics input is "
                         "concat(history states, history actions))")
    # the base is lowered without bounds (structural passes only): interval arithmetic on
    # infinite bounds warns about inf - inf comparisons it handles correctly
    with np.errstate(invalid="ignore"):
        base = lower(model, input_bounds=None, frontend=frontend, passes=passes, debug=debug, **lower_options)
    btt = (passes is not None) if bounds_through_time is None else bool(bounds_through_time)
    if not btt:
        lo, hi = bounds_pair(state_bounds, int(state_dim), "state_bounds")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise MissingBoundsError("bounds_through_time=False (the naive build, passes=None) needs finite "
                                     "state_bounds=(lo, hi) for every step")
    if int(horizon) >= 1 and base.input_size == int(history) * (int(state_dim) + int(action_dim)):
        est = sizing.estimate(base, horizon, state_dim, action_dim, history, initial_fixed=initial is not None,
                              bounds_through_time=btt)
        sizing.check(est, max_size or None)
    return Program(base, horizon, state_dim, action_dim, history, state_bounds=state_bounds,
                   action_bounds=action_bounds, action_values=action_values, initial=initial,
                   bounds_through_time=btt, step_passes=step_passes, solver=solver, name=name or "plan",
                   progress=progress, formulation=formulation, bound_budget=budget,
                   bound_solver=bound_solver, bound_scope=bound_scope, bound_method=bound_method,
                   bound_milp_time=milp_time)
