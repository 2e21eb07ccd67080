"""The horizon unroll: :class:`Program`, a dynamics model unrolled over ``horizon`` steps.

``nn2mip.compile(dyn, horizon=H, state_dim=n, action_dim=m, history=h, ...)`` builds it.
**Contract of a dynamics model**: its input is the concatenation of the history window,
states oldest first, then actions oldest first::

    x_t = concat(y_{t-h+1}, ..., y_t, u_{t-h+1}, ..., u_t)      (h*n + h*m entries)

and its output is the next state ``y_{t+1}`` (``n`` entries). A residual model
(``y_{t+1} = y_t + f(x_t)``) is just a skip edge in the IR and compiles like any other.
The model may be anything :func:`nn2mip.lower` accepts (an ``nn.Sequential``, a
``torch.export`` program, an nn2mip model, an IR :class:`~nn2mip.ir.Graph`); a graph with
several input nodes takes the concatenated window split across them in order.

How the program is built:

1. the model is lowered once with the structural passes (``passes="default"``; ``None``
   is the naive build: no passes, and static bounds, see ``bounds_through_time``);
2. per step ``t`` a copy of that graph gets its input bounds from the window — fixed
   history values, the previous steps' propagated output bounds intersected with
   ``state_bounds``, and the action bounds — and is re-tightened before emission: interval
   bounds, then symbolic (DeepPoly/CROWN) bounds
   (:class:`nn2mip.passes.SymbolicBounds`), then stable ReLU removal. The symbolic pass
   sees the window as *linear forms* of the plan's free variables (the actions
   ``u_0..u_t``; the initial window too when it is not fixed) and returns the next state's
   bounds as forms in the same variables, so the states' correlations survive from step to
   step instead of being boxed (the wrapping effect of intervals; e.g. a task-trained
   CartPole model at H=10: 640 naive ReLU binaries, 484 with per-step intervals, 135 with
   forms — ``bench/compile.py --task-models``). This is ``nn2mip.passes.step_passes()``;
   ``step_passes=`` replaces it (``step_passes(symbolic=False)`` is the interval-only
   pipeline). From a fixed initial state
   the first steps are nearly fixed, so they get few binaries;
3. :mod:`nn2mip.emit` writes each step; predicted states carry their bounds as variable
   bounds (so ``state_bounds`` are state constraints of the plan).

Arrays: ``prog.states`` (H+1, n) — ``states[0]`` is the current state ``y_t``;
``prog.actions`` (H, m) — ``actions[k]`` is ``u_{t+k}``; with ``history > 1``
``prog.past_states`` (h-1, n) and ``prog.past_actions`` (h-1, m) hold the fixed part of
the first window. All are numpy object arrays of ``mip.Var`` (or floats / LinExpr where
a unit is constant), usable in any linear objective or constraint on ``prog.model``.
"""

from __future__ import annotations

import dataclasses

import mip
import numpy as np

from nn2mip.emit import emit
from nn2mip.errors import ShapeError
from nn2mip.ir import Graph
from nn2mip.passes import IntervalBounds, SymbolicBounds, step_passes
from nn2mip.passes.interval_bounds import propagate
from nn2mip.passes.symbolic_bounds import LinearForms
from nn2mip.pipeline import PassManager
from nn2mip.program import costs
from nn2mip.program.base import ProgramBase, bounds_pair, finite, mip_bound, record_start
from nn2mip.program.milp_bounds import (
    HorizonMILP,
    add_milp_record,
    check_method,
    check_milp_time,
    milp_tighten,
)
from nn2mip.program.solution import Solution, values_of
from nn2mip.program.step_bounds import BoundReport, HorizonLP, check_budget, check_scope, lp_tighten
from nn2mip.solvers import SolveResult, make_model, no_cyclic_gc


class Program(ProgramBase):
    """A dynamics model unrolled over ``horizon`` steps; see the module docstring.

    Build it with :func:`nn2mip.compile`. Attributes: ``model`` (mip.Model), ``states``,
    ``actions``, ``past_states``, ``past_actions``, ``graphs`` (the per-step IR copies
    after re-tightening), ``state_bounds_per_step`` ((H+1, n) lower and upper bounds of
    the states as built), ``binaries_per_step``, ``stats``.
    """

    def __init__(self, base: Graph, horizon: int, state_dim: int, action_dim: int, history: int = 1,
                 state_bounds=None, action_bounds=None, action_values=None, initial=None,
                 bounds_through_time: bool = True, step_passes=None, solver: str = "cbc",
                 name: str = "plan", progress: bool = False, formulation="bigm", bound_budget=None,
                 bound_solver: str = "highspy", bound_scope: str = "horizon", bound_method: str = "lp",
                 bound_milp_time=None):
        self._init_base(solver, formulation)
        #: "lp", or "milp": MIPs over the program so far after the LPs (:mod:`nn2mip.program.milp_bounds`)
        self.bound_method = check_method(bound_method)
        self.bound_milp_time = check_milp_time(bound_milp_time)  # seconds per bound MIP
        #: seconds of LP bound tightening per build (None: none), see :mod:`nn2mip.program.step_bounds`
        self.bound_budget = None if bound_budget is None else check_budget(bound_budget)
        #: the :class:`~nn2mip.program.step_bounds.BoundReport` of the last build (None without a budget)
        self.bound_report = None
        self.bound_solver = bound_solver  # the LPs' backend: "highspy" or "cbc"
        #: "horizon": one LP over the unroll so far; "step": each step's window as a box
        self.bound_scope = check_scope(bound_scope)
        self.progress = bool(progress)  # a progress bar over the steps of each build
        if int(horizon) < 1:
            raise ShapeError(f"horizon must be >= 1, got {horizon}")
        if int(history) < 1:
            raise ShapeError(f"history must be >= 1, got {history}")
        self.H, self.n, self.m, self.h = int(horizon), int(state_dim), int(action_dim), int(history)
        want = self.h * (self.n + self.m)
        if base.input_size != want:
            raise ShapeError(f"the dynamics model takes {base.input_size} inputs, but history={self.h} x "
                             f"(state_dim={self.n} + action_dim={self.m}) = {want}: the input must be "
                             "concat(states of the window oldest first, actions oldest first)")
        if base.output_size != self.n:
            raise ShapeError(f"the dynamics model returns {base.output_size} values, expected state_dim={self.n}")
        self.base = base
        self.name = name
        self.slo, self.shi = bounds_pair(state_bounds, self.n, "state_bounds")
        self.action_values = self._parse_action_values(action_values)
        if self.action_values is not None:
            vlo = np.array([min(v) for v in self.action_values])
            vhi = np.array([max(v) for v in self.action_values])
            self.alo, self.ahi = vlo, vhi
            if action_bounds is not None:
                alo, ahi = bounds_pair(action_bounds, self.m, "action_bounds")
                if np.any(vlo < alo) or np.any(vhi > ahi):
                    raise ShapeError("action_values lie outside action_bounds")
        else:
            self.alo, self.ahi = bounds_pair(action_bounds, self.m, "action_bounds")
        self.bounds_through_time = bool(bounds_through_time)
        #: the per-step pipeline given to compile (None: the default, see _step_pipeline)
        self.step_passes = step_passes
        #: ``{t: (lo, hi)}``: tighter action boxes for some steps, read at every (re)build. Only
        #: for boxes that constraints the caller adds already imply (e.g. a push trust region
        #: around the object at step 0): they tighten the big-M bounds without changing the optimum.
        self.action_bounds_at: dict = {}
        self.initial = None if initial is None else self._parse_initial(*_pair(initial))
        with no_cyclic_gc():
            self._build()
        self._record_counts()

    # -- argument parsing
    def _parse_action_values(self, values):
        if values is None:
            return None
        vals = list(values)
        if vals and all(np.ndim(v) == 0 for v in vals):
            vals = [vals] * self.m
        if len(vals) != self.m or any(len(v) < 1 for v in vals):
            raise ShapeError(f"action_values must be one list of values for all {self.m} action dims, "
                             "or one non-empty list per action dim")
        out = [np.asarray(sorted(set(float(x) for x in v))) for v in vals]
        for i, v in enumerate(out):
            finite(v, f"action_values of action dimension {i}")
        return out

    def _parse_initial(self, states_hist, actions_hist=None):
        s = np.asarray(states_hist, dtype=float)
        if s.ndim == 1 and self.h == 1:
            s = s[None, :]
        if s.shape != (self.h, self.n):
            raise ShapeError(f"states_hist must have shape ({self.h}, {self.n}) (history x state_dim, oldest "
                             f"first){' or (' + str(self.n) + ',)' if self.h == 1 else ''}, got {s.shape}")
        if self.h == 1 and (actions_hist is None or np.size(actions_hist) == 0):
            a = np.zeros((0, self.m))
        else:
            if actions_hist is None:
                raise ShapeError(f"history={self.h} needs actions_hist of shape ({self.h - 1}, {self.m}): the "
                                 "actions u_{t-h+1} .. u_{t-1} of the window")
            a = np.asarray(actions_hist, dtype=float)
            if a.ndim == 1 and self.h == 2:
                a = a[None, :]
            if a.shape != (self.h - 1, self.m):
                raise ShapeError(f"actions_hist must have shape ({self.h - 1}, {self.m}), got {a.shape}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(a))):
            raise ShapeError("the initial states and actions must be finite")
        return s, a

    # -- building
    def _step_pipeline(self):
        """The passes re-run per step: ``step_passes`` when given, else
        :func:`nn2mip.passes.step_passes` or, for static bounds (``bounds_through_time=False``),
        interval bounds only."""
        if self.step_passes is not None:
            return list(self.step_passes)
        if not self.bounds_through_time:
            return [IntervalBounds(reset=True)]
        return step_passes()

    def _free_variables(self, init):
        """The plan's free variables for symbolic bounds through time: the window entries
        that no initial window fixes, then the actions ``u_0..u_{H-1}``. Returns the
        :class:`~nn2mip.passes.symbolic_bounds.LinearForms` of the first window's states and
        of every action (past ones first), and the free box of the window entries."""
        H, n, m, h = self.H, self.n, self.m, self.h
        fixed = init is not None and self.bounds_through_time
        nf = (0 if fixed else h * n + (h - 1) * m) + H * m
        lo, hi, start = [], [], 0
        S_forms, A_forms = [], []
        for k in range(h):
            if fixed:
                S_forms.append(LinearForms.constant(init[0][k], nf))
            else:
                S_forms.append(LinearForms.free(start, n, nf))
                lo.append(self.slo)
                hi.append(self.shi)
                start += n
        for k in range(h - 1):
            if fixed:
                A_forms.append(LinearForms.constant(init[1][k], nf))
            else:
                A_forms.append(LinearForms.free(start, m, nf))
                lo.append(self.alo)
                hi.append(self.ahi)
                start += m
        for _t in range(H):
            A_forms.append(LinearForms.free(start, m, nf))
            start += m
        return S_forms, A_forms, lo, hi

    def _tighten_step(self, g: Graph, forms, free_box):
        """Re-tighten one step's graph copy (its input bounds set); returns ``(graph, forms)``.

        A leading ``IntervalBounds(reset=True)`` runs once (in the fixpoint loop it would
        undo later tightening), the rest to a fixpoint. A
        :class:`~nn2mip.passes.SymbolicBounds` among them gets the window as linear forms
        of the free variables, so the states' correlations survive from step to step; the
        outputs' forms it returns are the next state's.
        """
        passes = self._step_pipeline()
        if passes and isinstance(passes[0], IntervalBounds) and passes[0].reset:
            propagate(g, reset=True)
            passes = passes[1:]
        sym = None
        for i, p in enumerate(passes):
            if isinstance(p, SymbolicBounds) and forms is not None and self.bounds_through_time:
                sym = passes[i] = dataclasses.replace(p, input_forms=forms, free_bounds=free_box,
                                                      output_forms=True)
        if self.step_passes is None:
            for p in passes:  # the default pipeline: one round is a fixpoint
                g, _ = p.run(g)
        elif passes:
            g, _ = PassManager(passes).run(g)
        return g, None if sym is None else sym.result_forms

    def _build(self):
        H, n, m, h = self.H, self.n, self.m, self.h
        model = self.model = make_model(self.solver, self.name)
        init = self.initial
        # the window entries known before step 0: fixed by the initial window, else in the box
        fixed = init is not None and self.bounds_through_time
        S_lo, S_hi, S_vars = self._window_vars("s", init[0] if fixed else None, (self.slo, self.shi), h)
        A_lo, A_hi, A_vars = self._window_vars("u", init[1] if fixed else None, (self.alo, self.ahi), h - 1)
        self._choice = []  # per decision step: list of (action var, binaries, values)
        tight = self.action_bounds_at
        for t in range(H):
            lo_t, hi_t = self.alo.copy(), self.ahi.copy()
            if t in tight:  # the caller guarantees (by constraints) that u_t stays in this box
                lo_t = np.minimum(np.maximum(lo_t, tight[t][0]), hi_t)
                hi_t = np.maximum(np.minimum(hi_t, tight[t][1]), lo_t)
            A_lo.append(lo_t)
            A_hi.append(hi_t)
            A_vars.append(self._action_vars(t))
            if t in tight and self.action_values is None:
                for v, a, b in zip(A_vars[-1], lo_t, hi_t):
                    v.lb, v.ub = float(a), float(b)
        if init is not None and not self.bounds_through_time:
            self._fix_vars(S_vars, A_vars[:h - 1], init)
        S_forms, A_forms, f_lo, f_hi = self._free_variables(init)
        free_box = (np.concatenate(f_lo + A_lo[h - 1:]), np.concatenate(f_hi + A_hi[h - 1:]))
        self.graphs, self.records, self.binaries_per_step = [], [], []
        self.bounds_empty = []
        report = None if self.bound_budget is None else BoundReport(budget=self.bound_budget,
                                                                    method=self.bound_method)
        hlp = S_cols = A_cols = None
        if report is not None and self.bound_scope == "horizon" and self.bound_budget > 0:  # window, actions
            hlp = HorizonLP(self.bound_solver)
            S_cols = [hlp.columns(lo, hi) for lo, hi in zip(S_lo, S_hi)]
            A_cols = [hlp.columns(lo, hi) for lo, hi in zip(A_lo, A_hi)]
        milp = report is not None and self.bound_method == "milp"
        hmilp = Sm_cols = Am_cols = None
        if milp and hlp is not None:  # the same unroll as a MIP (discrete actions relaxed to their box)
            hmilp = HorizonMILP(self.bound_milp_time)
            Sm_cols = [hmilp.columns(lo, hi) for lo, hi in zip(S_lo, S_hi)]
            Am_cols = [hmilp.columns(lo, hi) for lo, hi in zip(A_lo, A_hi)]
        steps = range(H)
        if getattr(self, "progress", False):
            from tqdm.auto import tqdm
            steps = tqdm(steps, desc="building steps", unit="step", leave=False)
        for t in steps:
            lo = np.concatenate(S_lo[t:t + h] + A_lo[t:t + h])
            hi = np.concatenate(S_hi[t:t + h] + A_hi[t:t + h])
            g = self.base.copy()
            g.name = f"{self.base.name}@t{t}"
            g.set_input_bounds(lo, hi)
            window_forms = S_forms[t:t + h] + A_forms[t:t + h]
            forms = None if any(f is None for f in window_forms) else LinearForms.concat(window_forms)
            with np.errstate(invalid="ignore"):
                g, next_forms = self._tighten_step(g, forms, free_box)
            if report is not None:  # LP bounds: this step's fair share of the budget left
                share = max(self.bound_budget - report.seconds, 0.0) / (H - t)
                if hlp is not None:
                    g, step, out_cols = hlp.tighten(g, np.concatenate(S_cols[t:t + h] + A_cols[t:t + h]), share)
                else:
                    g, step = lp_tighten(g, share, solver=self.bound_solver)
                if milp:  # then MIPs with what is left of the share, on the LP-tightened bounds
                    left = max(share - step["seconds"], 0.0)
                    if hmilp is not None:
                        g, mstats, mout = hmilp.tighten(g, np.concatenate(Sm_cols[t:t + h] + Am_cols[t:t + h]), left)
                        hlp.refine(g)  # later steps' LPs see the MIPs' bounds
                    else:
                        g, mstats = milp_tighten(g, left, self.bound_milp_time)
                    add_milp_record(step, g, mstats)
                report.add(step)
            window = np.concatenate(S_vars[t:t + h] + A_vars[t:t + h])
            parts, start = [], 0
            for node in g.inputs:
                s = g.node(node)["size"]
                parts.append(window[start:start + s])
                start += s
            olo, ohi = g.output_bounds()
            nlo, nhi = np.maximum(olo, self.slo), np.minimum(ohi, self.shi)
            if not self.bounds_through_time:
                nlo, nhi = self.slo.copy(), self.shi.copy()
            self._constrain_outputs(g, nlo, nhi)
            if hlp is not None:  # the state constraints hold in the MIP, so in its relaxation too
                ok = nlo <= nhi
                hlp.bound_outputs(out_cols, np.where(ok, nlo, -np.inf), np.where(ok, nhi, np.inf))
                S_cols.append(out_cols)
                if hmilp is not None:
                    hmilp.bound_outputs(mout, np.where(ok, nlo, -np.inf), np.where(ok, nhi, np.inf))
                    Sm_cols.append(mout)
            rec = self._new_record()
            out = emit(g, model, parts, prefix=f"t{t}_", record=rec)
            self.formulation.extend(model, g, rec, prefix=f"t{t}_")
            svars = self._state_vars(t + 1, out, nlo, nhi)
            empty = nlo > nhi
            if empty.any():
                # state_bounds cannot be met: keep the IR sound with the raw output bounds;
                # the rows added in _state_vars make the MIP infeasible
                self.bounds_empty.append((t + 1, np.flatnonzero(empty).tolist()))
                nlo, nhi = np.where(empty, olo, nlo), np.where(empty, ohi, nhi)
            S_lo.append(nlo)
            S_hi.append(nhi)
            S_forms.append(next_forms)
            S_vars.append(svars)
            self.graphs.append(g)
            self.records.append(rec)
            self.binaries_per_step.append(rec.n_binaries)
        self.bound_report = report
        self._S, self._A = S_vars, A_vars
        self._S_lo, self._S_hi = S_lo, S_hi
        self._A_lo, self._A_hi = A_lo, A_hi
        self.states = np.stack(S_vars[h - 1:])
        self.actions = np.stack(A_vars[h - 1:]) if H else np.empty((0, m), dtype=object)
        self.past_states = np.stack(S_vars[:h - 1]) if h > 1 else np.empty((0, n), dtype=object)
        self.past_actions = np.stack(A_vars[:h - 1]) if h > 1 else np.empty((0, m), dtype=object)
        self.state_bounds_per_step = (np.stack(S_lo[h - 1:]), np.stack(S_hi[h - 1:]))

    def _emit_records(self) -> list:
        return self.records

    def _window_vars(self, letter: str, values, box, count: int):
        """Bounds and variables of the ``count`` past window entries (``s`` states or ``u``
        actions, named ``s0_i``, ``sm1_i``, ...): each fixed to its row of ``values``, or
        inside ``box`` when ``values`` is None. Returns lists ``(lo, hi, vars)``."""
        los, his, vars_ = [], [], []
        for k in range(count):
            lo, hi = (values[k], values[k]) if values is not None else box
            los.append(np.array(lo, float))
            his.append(np.array(hi, float))
            tag = f"{letter}{k - self.h + 1}".replace("-", "m")
            vars_.append(np.array([self.model.add_var(name=f"{tag}_{i}", lb=mip_bound(lo[i]), ub=mip_bound(hi[i]))
                                   for i in range(len(lo))], dtype=object))
        return los, his, vars_

    @staticmethod
    def _constrain_outputs(g: Graph, lo, hi) -> None:
        """Give affine output nodes the state bounds up front, so their variables are created
        with them (setting a CBC column bound afterwards costs about a millisecond each)."""
        start = 0
        for node in g.outputs:
            d = g.node(node)
            s = d["size"]
            if d["op"] == "affine" and not g.children(node):
                nlo, nhi = lo[start:start + s], hi[start:start + s]
                ok = nlo <= nhi
                d["lb"] = np.where(ok, np.maximum(d["lb"], nlo), d["lb"])
                d["ub"] = np.where(ok, np.minimum(d["ub"], nhi), d["ub"])
            start += s

    def _action_vars(self, t: int) -> np.ndarray:
        m, model = self.m, self.model
        vars_ = np.array([model.add_var(name=f"u{t}_{i}", lb=mip_bound(self.alo[i]), ub=mip_bound(self.ahi[i]))
                          for i in range(m)], dtype=object)
        choices = []
        if self.action_values is not None:
            for i, vals in enumerate(self.action_values):
                z = [model.add_var(name=f"u{t}_{i}_is{k}", var_type=mip.BINARY) for k in range(vals.size)]
                model.add_constr(mip.LinExpr(variables=z, coeffs=[1.0] * len(z), sense=mip.EQUAL, const=-1.0),
                                 name=f"u{t}_{i}_one")
                model.add_constr(mip.LinExpr(variables=[vars_[i], *z], coeffs=[1.0, *(-vals).tolist()],
                                             sense=mip.EQUAL), name=f"u{t}_{i}_val")
                choices.append((vars_[i], z, vals))
        self._choice.append(choices)
        return vars_

    def _state_vars(self, k: int, out: np.ndarray, lo, hi) -> np.ndarray:
        """Predicted state ``k`` as variables bounded by ``[lo, hi]`` (state constraints)."""
        model = self.model
        res = np.empty(self.n, dtype=object)
        for i, e in enumerate(out):
            if lo[i] > hi[i]:
                v = e if isinstance(e, mip.Var) else model.add_var(name=f"s{k}_{i}", lb=-mip.INF)
                if v is not e:
                    model.add_constr(v - e == 0, name=f"s{k}_{i}_def")
                model.add_constr(v >= float(lo[i]), name=f"s{k}_{i}_lo")
                model.add_constr(v <= float(hi[i]), name=f"s{k}_{i}_hi")
            elif isinstance(e, mip.Var):
                v = e
                if mip_bound(lo[i]) > v.lb:
                    v.lb = mip_bound(lo[i])
                if mip_bound(hi[i]) < v.ub:
                    v.ub = mip_bound(hi[i])
            else:
                v = model.add_var(name=f"s{k}_{i}", lb=mip_bound(lo[i]), ub=mip_bound(hi[i]))
                model.add_constr(v - e == 0, name=f"s{k}_{i}_def")
            res[i] = v
        return res


    def _fix_vars(self, S_vars, A_vars, init):
        for k, row in enumerate(init[0]):
            for v, val in zip(S_vars[k], row):
                self._fix(v, val)
        for k, row in enumerate(init[1]):
            for v, val in zip(A_vars[k], row):
                self._fix(v, val)

    def fix_actions(self, actions) -> None:
        """Constrain the plan to ``actions`` ``(H, m)`` (kept through rebuilds): the MIP then
        only evaluates the model along that plan, e.g. to check it against the torch rollout."""
        acts = np.asarray(actions, dtype=float)
        if acts.size != self.H * self.m or not np.all(np.isfinite(acts)):
            raise ShapeError(f"fix_actions needs {self.H} x {self.m} finite actions, got shape {acts.shape}")
        acts = acts.reshape(self.H, self.m)

        def builder(prog):
            for v, a in zip(prog.actions.ravel(), acts.ravel()):
                prog.model.add_constr(v == float(a))
        self.add_constraint_builder(builder)

    # -- the initial window
    def set_initial(self, states_hist, actions_hist=None, retighten: bool = True) -> None:
        """Fix the history window: states ``y_{t-h+1..t}`` ``(h, n)`` and actions ``u_{t-h+1..t-1}`` ``(h-1, n)``.

        With ``retighten`` (default) the model is rebuilt with bounds propagated through
        time from these exact values (fewer binaries, tighter big-M); the objective set
        by :meth:`minimize_distance` and every constraint builder are re-applied.
        ``retighten=False`` only fixes the initial variables' bounds (cheap, for MPC
        loops over a program compiled with box ``state_bounds``); the values must lie
        inside the bounds the program was built with. ``set_initial(None)`` frees the
        initial state again (rebuild).
        """
        if states_hist is None:
            self._check_untouched("set_initial")
            self.initial = None
            self._rebuild()
            return
        init = self._parse_initial(states_hist, actions_hist)
        if retighten:
            self._check_untouched("set_initial")
            self.initial = init
            self._rebuild()
            return
        h = self.h
        for k in range(h):
            self._inside(init[0][k], self._S_lo[k], self._S_hi[k], f"initial state {k - h + 1}")
        for k in range(h - 1):
            self._inside(init[1][k], self._A_lo[k], self._A_hi[k], f"initial action {k - h + 1}")
        self._fix_vars(self._S, self._A[:h - 1], init)
        self.initial = init

    @staticmethod
    def _inside(val, lo, hi, what):
        bad = (val < lo) | (val > hi)
        if bad.any():
            i = int(np.argmax(bad))
            raise ShapeError(f"{what}, dimension {i}: {val[i]} lies outside [{lo[i]}, {hi[i]}], the bounds the "
                             "program was built with; set_initial(..., retighten=True) rebuilds it soundly")

    # -- costs
    def minimize_distance(self, goal, norm: str = "l1", step_weights=1.0, terminal_weight=1.0,
                          dim_weights=None, breakpoints: int = costs.DEFAULT_BREAKPOINTS,
                          exact: bool = False) -> None:
        """Set the objective: the weighted distance of the predicted states to ``goal``.

        ``cost = sum_{k=1}^{H-1} step_weights[k-1] d(states[k], goal_k) + terminal_weight d(states[H], goal_H)``
        with ``d`` the ``norm`` (``"l1"``, ``"linf"`` exact; ``"l2sq"`` a tangent-plane lower
        bound with ``breakpoints`` tangent planes per dimension — see :mod:`nn2mip.program.costs`; its
        worst-case error is ``prog.cost_info.max_error``). ``goal`` is ``(n,)`` or ``(H, n)``
        (one goal per predicted state); ``step_weights`` a scalar or ``H - 1`` values;
        ``dim_weights`` a scalar or ``n`` values. The spec is recorded and re-applied after
        rebuilds.

        ``exact=True`` (``"l2sq"`` only) makes the objective the true squared distance, a
        MIQP that only ``solver="gurobi"`` solves here (the free licence allows 200 variables
        with a quadratic objective); other solvers refuse it with a SolverError at solve time.
        """
        if norm not in costs.NORMS:
            raise ShapeError(f"unknown norm {norm!r}; use one of {costs.NORMS}")
        if exact and norm != "l2sq":
            raise ShapeError(f"exact=True is for norm='l2sq'; {norm!r} is already exact as a linear program")
        goal = finite(goal, "goal")
        if goal.shape not in ((self.n,), (self.H, self.n)):
            raise ShapeError(f"goal must have shape ({self.n},) or ({self.H}, {self.n}), got {goal.shape}")
        sw = finite(step_weights, "step_weights")
        if sw.shape not in ((), (self.H - 1,)):
            raise ShapeError(f"step_weights must be a scalar or have H-1 = {self.H - 1} entries, got {sw.shape}")
        terminal_weight = float(finite(terminal_weight, "terminal_weight"))
        if dim_weights is not None:
            dim_weights = finite(dim_weights, "dim_weights")
            if dim_weights.shape not in ((), (self.n,)):
                raise ShapeError(f"dim_weights must be a scalar or have state_dim = {self.n} entries, got "
                                 f"{dim_weights.shape}")
        if np.any(sw < 0) or terminal_weight < 0 or (dim_weights is not None and np.any(dim_weights < 0)):
            raise ShapeError("cost weights must be non-negative (a negative weight makes the cost non-convex)")
        if int(breakpoints) < 1:
            raise ShapeError(f"breakpoints must be at least 1, got {breakpoints}")
        weights = np.append(np.broadcast_to(sw, (self.H - 1,)), terminal_weight)
        replacing = self._objective_spec is not None
        if replacing:
            self._check_untouched("minimize_distance (replacing the objective)")
        self._objective_spec = dict(goal=goal, norm=norm, weights=weights, dim_weights=dim_weights,
                                    breakpoints=int(breakpoints),
                                    exact=bool(exact))
        if replacing:
            self._rebuild()  # drop the old cost's auxiliary rows
        else:
            self._apply_objective()
            self._record_counts()

    def _apply_objective(self):
        spec = self._objective_spec
        if spec["exact"]:  # the quadratic objective goes to the solver at solve time (_quadratic)
            self.model.objective = mip.minimize(mip.LinExpr())
            self.cost_info = costs.CostInfo(norm="l2sq")
            return
        lo, hi = self.state_bounds_per_step
        expr, info = costs.add_cost(self.model, self.states[1:], spec["goal"], spec["norm"], lo[1:], hi[1:],
                                    spec["weights"], spec["dim_weights"], spec["breakpoints"])
        self.model.objective = mip.minimize(expr)
        self.cost_info = info

    def _quadratic(self):
        """``[(state var, target, weight), ...]`` of an exact l2sq objective, else None."""
        spec = self._objective_spec
        if spec is None or not spec["exact"]:
            return None
        goal = np.broadcast_to(spec["goal"], (self.H, self.n))
        dw = np.broadcast_to(1.0 if spec["dim_weights"] is None else np.asarray(spec["dim_weights"], float), (self.n,))
        return [(self.states[k + 1][i], float(goal[k, i]), float(spec["weights"][k] * dw[i]))
                for k in range(self.H) for i in range(self.n) if spec["weights"][k] * dw[i] != 0]

    # -- solving
    def _start(self, warm_start):
        acts = np.asarray(warm_start, dtype=float)
        if acts.shape != (self.H, self.m):
            raise ShapeError(f"warm_start must be an action sequence of shape ({self.H}, {self.m}), got {acts.shape}")
        acts = np.clip(acts, self.alo, self.ahi)
        pairs = {}
        for t in range(self.H):
            for i, v in enumerate(self.actions[t]):
                pairs[v.idx] = (v, float(acts[t, i]))
            for var, z, vals in self._choice[t]:
                k = int(np.argmin(np.abs(vals - acts[t, list(self.actions[t]).index(var)])))
                acts[t, list(self.actions[t]).index(var)] = vals[k]
                pairs[var.idx] = (var, float(vals[k]))
                for kk, zv in enumerate(z):
                    pairs[zv.idx] = (zv, 1.0 if kk == k else 0.0)
        if self.initial is None:
            return list(pairs.values())  # without an initial state only the actions are known
        # roll the IR forward from the initial window: a complete start for every emitted variable
        S = list(self.initial[0])
        A = list(self.initial[1]) + list(acts)
        for t in range(self.H):
            x = np.concatenate(S[t:t + self.h] + A[t:t + self.h])
            record_start(self.graphs[t], self.records[t], x, pairs)
            S.append(self.graphs[t].evaluate(x))
        return list(pairs.values())

    def _solution(self, res: SolveResult) -> Solution:
        sol = self._common(res)
        sol.states = values_of(self.states, res.x)
        sol.actions = values_of(self.actions, res.x)
        spec = self._objective_spec
        if spec is not None and sol.ok:
            sol.objective_exact = costs.exact_cost(sol.states[1:], spec["goal"], spec["norm"], spec["weights"],
                                                   spec["dim_weights"])
        else:
            sol.objective_exact = sol.objective
        return sol

    def rollout(self, actions, initial=None) -> np.ndarray:
        """States ``(H+1, n)`` of the IR model (numpy) from the initial window under ``actions``."""
        init = self.initial if initial is None else self._parse_initial(*_pair(initial))
        if init is None:
            raise ShapeError("rollout needs an initial window: set_initial(...) or initial=")
        acts = np.asarray(actions, dtype=float).reshape(self.H, self.m)
        S, A = list(init[0]), list(init[1]) + list(acts)
        for t in range(self.H):
            S.append(self.base.evaluate(np.concatenate(S[t:t + self.h] + A[t:t + self.h])))
        return np.stack(S[self.h - 1:])


def _pair(initial):
    if isinstance(initial, tuple) and len(initial) == 2:
        return initial
    return (initial, None)
