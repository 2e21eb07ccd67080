"""MIP model-predictive planning (paper §3.5): the sparsified ReLU model as a MIP.

:class:`MIPPlanner` compiles the model once per horizon with :func:`nn2mip.compile`,
writes the cost of :mod:`nn2mip.control.costs` on it (the goal lives in fixed
variables, so a new goal only moves bounds), and at each step fixes the history window
(``Program.set_initial``; ``retighten=True`` re-propagates bounds from the new initial
state, ``False`` only fixes it), warm-starts from the shifted previous plan (optionally
from an MPPI plan: the cheaper under the model of those that meet the program's constraints,
else the cheaper), and solves with a per-step time limit and relative gap. When time runs out the solver's incumbent is returned
and its gap recorded. Optional constraints:

* ``trust_region=(lo, hi)``: predicted states 1..H stay in the box (e.g. the data's
  per-dimension min/max) so the optimiser cannot exploit the model where no data
  supports it (§3.5; Mitrano et al. 2021).
* ``action_region=region``: an action trust region for pushing
  (:class:`nn2mip.control.region.PushRegion`): each push starts near the object's
  (predicted) centre and has a bounded length, as in the data (linear rows); the MPPI
  warm-start planner samples inside the same region.
* ``terminal_tolerance=tol``: a hard goal constraint ``|y_H - goal| <= tol`` entrywise;
  a goal the model cannot reach then raises :class:`InfeasiblePlanError`.
* the cost's ``constraints`` (e.g. obstacles, :mod:`nn2mip.control.obstacles`): hard rows,
  big-M from the re-tightened per-step state bounds; ``last_stats["constraint_binaries"]``.

The plan returned is the solver's incumbent; when the solver has none when time runs
out (or a worse one — CBC may not have processed the start yet), it is the warm start,
provided the warm start meets the program's constraints under the torch model. The
choice is recorded in ``last_stats["plan_source"]`` (``"solver"`` or ``"warm_start"``).

``last_stats`` after each plan: seconds (wall, set_initial + solve), solve_seconds,
status (the solver's), objective (MIP), model_objective (the cost of the returned plan by
a torch rollout: equal to the MIP's for l1/linf, the true squared distance for l2sq),
best_bound, gap, binaries, relu_binaries, warm_start (its source), warm_objective (the warm
start's cost under the model: how much the solver improved on it), warm_feasible (whether it
meets the constraints), plan_source.
"""

from __future__ import annotations

import time

import numpy as np

from nn2mip.control.base import InfeasiblePlanError, Planner, PlanningError
from nn2mip.control.rollout import evaluate, predict
from nn2mip.solvers import check_fits, check_solver_options


class MIPPlanner(Planner):
    """Plan by solving the horizon-unrolled MIP of ``model``; see the module doc.

    Args:
        model: a torch module with the flat-window contract (anything ``nn2mip.compile`` takes).
        state_bounds: ``(lo, hi)`` box of the states, needed for big-M bounds through time
            (and for ``l2sq``'s tangent planes). Use the data ranges with a margin.
        time_limit: seconds per solve (default 1.0); gap: relative MIP gap (default 1e-4).
        solver: ``"cbc"`` (embedded), ``"highs"`` or ``"gurobi"``.
        retighten: re-tighten bounds from each new initial state (default True).
        warm_start: ``"mppi"`` (default: also run a small MPPI planner, ``warm_planner``, a few
            ms, and give the solver the cheaper of its plan and the shifted previous plan, so
            there is an incumbent even at the first step), ``"shift"`` (the shifted previous
            plan only) or None.
        isolate: solve in a child process (survives solver crashes; slower).
        solver_options: backend options for every solve, e.g. ``{"cuts": 0, "cbc:heur": "off"}``
            for CBC (names per backend: :func:`nn2mip.solvers.check_solver_options`); checked
            here, once, so a typo fails when the planner is built; they survive the per-step
            re-tightening rebuilds (``Program.solver_options``).
        formulation: how unstable ReLUs are written: ``"bigm"`` (default) or ``"ideal"`` (big-M
            plus root cuts, :mod:`nn2mip.formulations`); the cut loop's time counts against
            ``time_limit``; ``"sos1"`` (CBC, Gurobi; not with ``isolate=True``) and ``"gurobi-max"`` (Gurobi) need no big-M.
            ``"partition"``: big-M plus the partition-based rows (Tsay et al. 2021).
        bound_budget: seconds of LP bound tightening per build, on every step's graph (each MPC
            step's re-tightening included; ``nn2mip.compile(..., bound_budget=)``, its LPs on CBC,
            see :mod:`nn2mip.program.step_bounds`), taken off the solve's limit; None (default):
            none. Off by default: with 1 s steps a share of the step buys CBC 2-5 LPs, too few to
            tighten anything (the gains of ``bench/bounds_per_step.py`` took 48-120 LPs).
            ``compile_options={"bound_scope": "step"}`` tightens each step over its window box
            instead of one LP over the unroll (``nn2mip.compile``'s ``bound_scope``);
            ``{"bound_method": "milp"}`` adds MIPs after the LPs (their bounds proven by highspy's
            HiGHS whatever ``bound_solver``; :mod:`nn2mip.program.milp_bounds`).
        compile_options: extra keyword arguments for ``nn2mip.compile`` (e.g. ``n_objects``).
        action_region: a :class:`~nn2mip.control.region.PushRegion` (or any object with its
            ``add_to_mip`` / ``violation`` / ``project_plan`` methods) constraining the actions.
        compile_model: the model to compile when ``model`` is a wrapper of it for rollouts
            (e.g. a GNN with its node features bound, :class:`nn2mip.control.factory.WithFeatures`).
    """

    name = "mip"

    def __init__(self, model, *, state_bounds, time_limit: float = 1.0, gap: float = 1e-4,
                 solver: str = "cbc", retighten: bool = True, warm_start: str | None = "mppi",
                 warm_planner=None, trust_region=None, terminal_tolerance: float | None = None,
                 action_region=None, solver_options: dict | None = None,
                 isolate: bool = False, compile_options: dict | None = None, compile_model=None,
                 formulation="bigm", bound_budget=None, **kw):
        super().__init__(model, **kw)
        if warm_start not in (None, "shift", "mppi"):
            raise ValueError(f"warm_start must be None, 'shift' or 'mppi'; got {warm_start!r}")
        lo, hi = state_bounds
        self.state_low = np.broadcast_to(np.asarray(lo, float), (self.state_dim,)).copy()
        self.state_high = np.broadcast_to(np.asarray(hi, float), (self.state_dim,)).copy()
        if not (np.all(np.isfinite(self.state_low)) and np.all(np.isfinite(self.state_high))):
            raise ValueError("state_bounds must be finite: big-M needs them (use the data ranges with a margin)")
        self.time_limit, self.gap, self.solver = float(time_limit), float(gap), solver
        self.retighten, self.isolate = retighten, isolate
        self.warm_mode = warm_start
        self.action_region = action_region
        if warm_start == "mppi" and warm_planner is None:
            from nn2mip.control.sampling import MPPI
            warm_model = model
            if action_region is not None:  # the warm start samples inside the region too
                from nn2mip.control.region import ProjectedModel
                warm_model = ProjectedModel(model, action_region, self.history)
            warm_planner = MPPI(warm_model, horizon=self.horizon, state_dim=self.state_dim,
                                action_dim=self.action_dim, history=self.history,
                                action_low=self.action_low, action_high=self.action_high,
                                action_values=self.action_values, cost=self.cost, samples=200, iterations=3)
            if action_region is not None:
                from nn2mip.control.region import RegionPlanner
                warm_planner = RegionPlanner(warm_planner, action_region, model)
        self.warm_planner = warm_planner
        self.trust_region = None if trust_region is None else tuple(
            np.broadcast_to(np.asarray(b, float), (self.state_dim,)).copy() for b in trust_region)
        self.terminal_tolerance = terminal_tolerance
        t0 = time.perf_counter()
        import nn2mip

        self.program = nn2mip.compile(
            model if compile_model is None else compile_model, horizon=self.horizon, state_dim=self.state_dim, action_dim=self.action_dim,
            history=self.history, state_bounds=(self.state_low, self.state_high),
            action_bounds=(self.action_low, self.action_high),
            action_values=None if self.action_values is None else list(self.action_values),
            solver=solver, **{"formulation": formulation, "bound_budget": bound_budget, "bound_solver": "cbc",
                              **(compile_options or {})})  # built on the solving backend
        self.compile_seconds = time.perf_counter() - t0
        self.solver_options = check_solver_options(solver, solver_options, self.program.model)
        self.program.solver_options = dict(self.solver_options)  # applied at every solve, after rebuilds
        self._goal_vars = None
        self.last_solution = None  # the program's Solution of the last solve
        self._overrun = 0.0  # seconds a step ran past time_limit, averaged (see _plan)
        self.program.add_constraint_builder(self._builder)
        # a model too big for a size-limited Gurobi licence fails here, once, instead of at
        # every MPC step (where the loop would log it and fall back each time)
        check_fits(self.program.model, solver)

    # ---- the cost and extra constraints, re-run by the program after every rebuild ----
    def _builder(self, prog):
        """Write the goal variables, the cost, the trust region and the goal constraint on
        ``prog.model``; registered with ``prog.add_constraint_builder`` so a re-tightening
        rebuild (``set_initial``) re-creates them."""
        model, states, s = prog.model, prog.states, self.state_dim
        self._goal_vars = [model.add_var(name=f"goal_{i}", lb=0.0, ub=0.0) for i in range(s)]
        width = self.state_high - self.state_low
        self.cost.add_to_mip(model, states, self._goal_vars, diff_bounds=(-width, width), actions=prog.actions,
                             state_bounds=prog.state_bounds_per_step, action_bounds=_plan_action_bounds(prog))
        if self.trust_region is not None:
            lo, hi = self.trust_region
            for t in range(1, self.horizon + 1):
                for i in range(s):
                    model += states[t, i] >= lo[i]
                    model += states[t, i] <= hi[i]
        if self.action_region is not None:
            self.action_region.add_to_mip(model, states, prog.actions)
        if self.terminal_tolerance is not None:
            tol = float(self.terminal_tolerance)
            for i in range(s):
                model += states[self.horizon, i] - self._goal_vars[i] <= tol
                model += self._goal_vars[i] - states[self.horizon, i] <= tol

    def _set_goal(self, goal):
        for v, g in zip(self._goal_vars, goal):
            # order matters: python-mip refuses lb > ub even transiently on some backends
            if g > v.ub:
                v.ub, v.lb = g, g
            else:
                v.lb, v.ub = g, g

    def reset(self) -> None:
        """Forget the previous plan, the warm-start planner's too (so episodes are independent)."""
        super().reset()
        if self.warm_planner is not None and hasattr(self.warm_planner, "reset"):
            self.warm_planner.reset()

    def binaries(self) -> int:
        """Number of binary variables in the program now."""
        return int(self.program.model.num_int)

    def _plan(self, states, actions, goal):
        t0 = time.perf_counter()
        prog = self.program
        if self.action_region is not None and self.retighten and hasattr(self.action_region, "action_box"):
            # the region's box at the known state bounds u_0 in the rebuild: tighter big-M
            prog.action_bounds_at = {0: self.action_region.action_box(states[-1])}
        if self.retighten:
            prog.set_initial(states, actions)
        else:
            prog.set_initial(states, actions, retighten=False)
        self._set_goal(goal)
        warms = []  # (source, plan): the shifted previous plan, the MPPI plan
        if self.warm_mode is not None and self.previous is not None:
            shifted = self.warm_start()
            if self.action_region is not None:  # the shifted plan may have left the region
                shifted = self.action_region.project_plan(self.model, states, actions, shifted)
            warms.append(("shift", shifted))
        if self.warm_mode == "mppi":
            warms.append(("mppi", self.warm_planner.plan((states, actions), goal)))
        if self.action_values is not None:
            warms = [(k, self.action_values[np.abs(w[..., None] - self.action_values).argmin(-1)]) for k, w in warms]
        warm, source, warm_cost, warm_ok = None, None, None, False
        if warms:
            # a warm start that meets the program's constraints is an incumbent from the solver's
            # first node (and the plan if the solver finds none): the cheapest such, else the cheapest
            # (a sampler's penalised cost can rank a plan that breaks a hard constraint first)
            wcost = evaluate(self.model, states, actions, np.stack([np.asarray(w, float) for _, w in warms]),
                             self.cost, goal)
            ok = [self._satisfies_constraints(states, actions, np.asarray(w, float), goal) for _, w in warms]
            i = min(range(len(warms)), key=lambda j: (not ok[j], wcost[j]))
            (source, warm), warm_cost, warm_ok = warms[i], float(wcost[i]), ok[i]
        # the solver's own overrun (start-up, final LP) is learnt from past steps and taken
        # off the limit, so a step's wall clock stays near time_limit (fair comparisons)
        limit = max(self.time_limit - (time.perf_counter() - t0) - self._overrun, 0.05)
        sol = prog.solve(solver=self.solver, time_limit=limit, gap=self.gap, warm_start=warm,
                         isolate=self.isolate)
        self.last_solution = sol
        stats = {"planner": self.name, "status": sol.status, "objective": _f(sol.objective),
                 "best_bound": _f(sol.best_bound), "gap": _f(sol.gap), "solve_seconds": _f(sol.seconds),
                 "binaries": self.binaries(),
                 "relu_binaries": int(sum(getattr(prog, "binaries_per_step", []) or [])), "warm_start": source,
                 **({"constraint_binaries": int(sum(c["binaries"] for c in self.cost.last_constraint_counts))}
                    if self.cost.constraints else {}),
                 "warm_objective": warm_cost, "warm_feasible": warm_ok if warms else None}
        if sol.status == "infeasible":
            self.last_stats = {**stats, "seconds": time.perf_counter() - t0}
            extra = (f" (terminal_tolerance={self.terminal_tolerance}: the goal may be out of reach in "
                     f"{self.horizon} steps)" if self.terminal_tolerance is not None else "")
            extra += " (trust_region: the goal may lie outside the data's support)" if self.trust_region else ""
            extra += " (action_region: no push in the region keeps the states in bounds)" if self.action_region else ""
            extra += (" (obstacle constraints: the state may already lie within an obstacle's margin)"
                      if self.cost.constraints else "")
            raise InfeasiblePlanError(f"the MIP has no solution from this state to goal {goal.tolist()}{extra}; "
                                      "relax the goal constraint or the trust region, or lengthen the horizon")
        # the plan: the solver's incumbent, or the warm start when the solver has none (or a
        # worse one: CBC may not have processed the start before the time limit)
        cands = []
        if sol.status in ("optimal", "feasible") and sol.actions is not None:
            plan = np.clip(np.asarray(sol.actions, float).reshape(self.horizon, self.action_dim),
                           self.action_low, self.action_high)
            if self.action_values is not None:  # integrality tolerance: snap to the exact values
                plan = self.action_values[np.abs(plan[..., None] - self.action_values).argmin(-1)]
            cands.append(("solver", plan))
        if warm is not None and warm_ok:
            cands.append(("warm_start", np.asarray(warm, float)))
        if not cands:
            self.last_stats = {**stats, "seconds": time.perf_counter() - t0}
            why = f": {sol.message}" if getattr(sol, "message", "") else ""
            raise PlanningError(f"the MIP solver ({self.solver}) found no plan in {limit:.2f} s (status "
                                f"{sol.status}{why}) and there was no feasible warm start; raise the time "
                                "limit or use a sparser model")
        costs = evaluate(self.model, states, actions, np.stack([c[1] for c in cands]), self.cost, goal)
        k = 1 if len(cands) > 1 and costs[1] < costs[0] - 1e-9 * (1 + abs(costs[0])) else 0
        stats["plan_source"], plan = cands[k]
        stats["model_objective"] = float(costs[k])
        stats["seconds"] = time.perf_counter() - t0
        if sol.status != "optimal":  # only a step that used the whole limit says how much it overran
            over = max(stats["seconds"] - self.time_limit + self._overrun, 0.0)
            self._overrun = min(0.5 * self._overrun + 0.5 * over, 0.5 * self.time_limit)
        self.last_stats = stats
        return plan

    def _satisfies_constraints(self, states, actions, plan, goal, tol: float = 1e-6) -> bool:
        """Whether ``plan`` meets the program's constraints (state bounds, trust region, goal
        constraint) under the torch model: only then may it stand in for a solver incumbent."""
        full = predict(self.model, states, actions, plan)  # (H+1, S): y_0 (observed) .. y_H
        pred = full[1:]
        scale = tol * (1 + np.abs(self.state_high - self.state_low))
        ok = np.all(pred >= self.state_low - scale) and np.all(pred <= self.state_high + scale)
        if self.trust_region is not None:
            ok = ok and np.all(pred >= self.trust_region[0] - scale) and np.all(pred <= self.trust_region[1] + scale)
        if self.action_region is not None:
            ok = ok and float(np.max(self.action_region.violation(full[:-1], plan))) <= 1e-6 * (
                1 + float(np.max(self.action_high - self.action_low)))
        if self.terminal_tolerance is not None:
            ok = ok and np.all(np.abs(pred[-1] - goal) <= self.terminal_tolerance + scale)
        for con in self.cost.constraints:  # e.g. obstacles: hard in the MIP, so a warm start must meet them
            ok = ok and float(np.max(con.violation(full, plan))) <= 1e-6 * (1 + float(np.max(self.state_high - self.state_low)))
        return bool(ok)


def _plan_action_bounds(prog):
    """``(lo, hi)`` ``(H, A)`` of the planned actions as the program was built (step 0 tightened to
    the push region's box when the planner has one)."""
    h = prog.h
    lo, hi = getattr(prog, "_A_lo", None), getattr(prog, "_A_hi", None)
    if lo is None:
        return prog.alo, prog.ahi
    return np.stack(lo[h - 1:]), np.stack(hi[h - 1:])


def _f(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None
