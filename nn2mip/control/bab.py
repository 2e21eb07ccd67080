"""Branch-and-bound planning on the IR's linear bounds (after BaB-ND, Shen et al. 2025).

:class:`BaBPlanner` searches the box of the action sequence ``f = (u_0, ..., u_{H-1})``
(``H x action_dim`` numbers between ``action_low`` and ``action_high``) for the plan of least
cost under the model, and proves how far its answer can be from the optimum:

* **lower bounds**: for a batch of subdomains (sub-boxes), the cost's lower bound from linear
  bound propagation through the horizon-unrolled IR of the model with the history window
  fixed (:mod:`nn2mip.control.bab_bounds`: any model the compiler lowers, GNNs included), the
  root's by alpha-CROWN (``alpha_root_iters``; ``alpha_iters`` for every subdomain);
* **upper bounds**: a few plans in each new subdomain (its centre, the corner its linear bound
  points to, uniform points) and an MPPI-style local search from the incumbent, scored by a batched
  rollout of the torch model, after an MPPI warm start over the whole box (``warm_fraction`` of
  the budget, from the shifted previous plan); the cheapest is the incumbent;
* **branching**: the ``batch`` open subdomains of least lower bound are split in two, each
  along its most influential dimension (width x the bound's sensitivity to it), and the children
  again while there are fewer than ``batch`` of them (``fill_batch``); a child's
  bound is at least its parent's; subdomains whose bound is within ``tolerance`` of the
  incumbent are pruned;
* until ``time_budget`` seconds are spent or the gap closes (``gap`` relative, like the MIP's).

The certified lower bound is the least bound over the open subdomains and the pruned ones
(clamped to the incumbent). ``last_stats``: objective (the incumbent's cost under the model),
best_bound, gap (relative, ``(objective - best_bound) / max(|objective|, 1e-10)``, as the
MIP's), gap_abs, status (``"optimal"`` when the gap closed to ``gap``, else ``"feasible"``),
subdomains (bounded in all), open, pruned, rounds, seconds, warm_objective.

**Constraints** (the cost's ``constraints``, e.g. obstacles,
:class:`~nn2mip.control.obstacles.ObstacleConstraint`) have two meanings, ``constraint_mode``:

* ``"hard"`` (default, the MIP's problem): minimise the goal cost (the cost without its
  constraints) over plans whose predicted states and actions break no constraint (largest excess
  :meth:`~nn2mip.control.obstacles.ObstacleConstraint.violation` at most ``feasibility_tol``);
  only such plans become the incumbent; a subdomain whose bounds prove an excess above the
  tolerance for every plan in it (:mod:`nn2mip.control.bab_constraints`) holds no feasible plan
  and is pruned (its bound is ``inf``). The penalised cost (goal cost + the constraints'
  ``penalty``, what the samplers minimise) only steers the warm start and the local search. With
  no feasible plan found, the plan of least penalised cost is returned, status ``"no_incumbent"``
  (``"infeasible"`` when every subdomain was pruned: no plan in the box is feasible), gap ``inf``.
* ``"penalty"`` (the samplers' problem): minimise the penalised cost; a subdomain's bound adds
  the penalty's lower bound (``>= 0``: the goal-cost bound alone is sound; it grows where the
  state bounds prove a penetration).

With constraints ``last_stats`` adds feasible, goal_cost, penalty, penetration (the returned
plan's largest constraint excess under the model), region_violation and constraint_mode.

**The push region** (``action_region``, a :class:`~nn2mip.control.region.PushRegion`: pushes start
near the object's predicted centre) is always hard, as for every other planner: every plan is
scored and returned projected into the region along its own rollout
(:class:`~nn2mip.control.region.ProjectedModel`, the samplers' rule), so each incumbent lies in
the region; the root box is shrunk (a few unroll passes) to the actions the region allows at the states
it can reach, and subdomains whose bounds prove a region row broken are pruned. The bounds stay
sound: the region only removes plans.

**The sorting region** (a :class:`~nn2mip.control.sorting_region.SortingRegion`: each push at *one*
of N objects, a union) is branched on: a subdomain carries per step an object (or none yet); an
undecided step is bounded by the least of the N objects' row bounds, a decided one by its object's
rows, and each box is cut to its objects' push boxes after every bound
(:meth:`~nn2mip.control.bab_constraints.ConstraintBounds.shrink_choices`). A subdomain with an
undecided step is split into N children, one per object of its earliest undecided step
(``object_order``); the others along a dimension, as above. Plans are scored projected onto the
union (the samplers' rule), so every incumbent is in the region.

**Discrete actions** (``action_values``): each dimension's set of allowed values inside its box is
split in two halves, each child the hull box of its half (a single value is a point box; the bound
over a hull is a bound over its values); every plan scored is rounded to the allowed values, and
the local search redraws entries of the best plan among them. A subdomain of one plan (a point
box, every object decided) is a leaf: its bound stays in the certified one (``leaves`` in
``last_stats``).

The bound is sound for the IR of the model, which equals the torch model up to float
rounding; plans are scored with the torch model (its dtype), bounds are computed in float64
by default. Vectorised in torch over subdomains; ``device="cuda"`` runs the bounds and the search
on a GPU (the rollouts run on the model's device).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from nn2mip.control.bab_bounds import CostBound, HorizonBounds, StepNet, check_cost, cost_lower_bound
from nn2mip.control.bab_constraints import ConstraintBounds, violations
from nn2mip.control.base import Planner, PlanningError
from nn2mip.control.rollout import model_dtype, rollout


class BaBPlanner(Planner):
    """Branch and bound over the action box with IR-derived cost bounds; see the module doc.

    Args:
        model: the torch dynamics model (flat-window contract), used for rollouts and, unless
            ``compile_model`` is given, lowered to the IR for the bounds.
        time_budget: seconds per plan (default 2.0).
        batch: subdomains split per round (default 64: 128 children bounded at once).
        samples: plans per new subdomain for the incumbent (default 4: its centre, the corner its
            linear bound is least at, and ``samples - 1`` uniform points).
        warm_fraction: share of the budget for the MPPI warm start (default 0.3; 0 for none).
        local_samples, local_noise, local_temperature: the MPPI-style local search that improves the
            incumbent between bounding rounds (samples per round, Gaussian around a mean with std
            ``local_noise`` x the action box's width, clipped to the box; the mean moves to the
            cost-weighted average at ``local_temperature`` of the round's cost spread; defaults 128,
            0.05, 0.1). ``local_samples=0`` turns it off.
        search_share: the share of the time after the warm start that goes to the local search
            (default 0.5: after each bounding round, local rounds for as long as it took). Where
            the bounds stay loose (large models, long horizons) the search is what improves the plan.
        warm_options: the warm start's :class:`~nn2mip.control.sampling.MPPI` options (default
            ``{"samples": 256}``; e.g. a task's tuned noise and temperature).
        gap: relative gap at which the search stops (default 1e-4); tolerance: absolute one
            (default 1e-6), also the pruning margin.
        max_subdomains: cap on open subdomains (default 200000): past it the search stops
            splitting and keeps the certified bound it has.
        max_rounds: stop after this many branching rounds (None: only the budget and the gap
            stop it; a fixed count makes runs repeatable, whatever the machine's speed).
        compile_model, compile_options: the model to lower and :func:`nn2mip.lower`'s options
            (e.g. ``n_objects``, ``features`` for a GNN), as for :class:`MIPPlanner`.
        backward: also back-substitute the cost's linear pieces through the unroll (CROWN on the
            forward pass's intervals; default True: tighter, for little extra time).
        alpha_iters, alpha_lr, alpha_rounds: alpha-CROWN on that back-substitution
            (:func:`~nn2mip.control.bab_bounds.optimise_bound`): ``alpha_iters`` projected Adam steps
            (learning rate ``alpha_lr``, default 0.3) on the lower slopes of the unstable ReLUs per
            box, keeping each box's best bound (never below CROWN's); at the root and the first
            ``alpha_rounds`` branching rounds (None: every round). ``alpha_iters=0``: CROWN.
            ``alpha_pieces`` (default True): the cost's linear pieces are optimised with the slopes.
            ``alpha_root_iters``: the steps at the root (one box, default 50; None: ``alpha_iters``;
            0 with ``alpha_iters=0``: CROWN throughout). Every descendant's bound is at least the
            root's, so a tight root lifts the whole search for one box's work: at equal time per
            plan the best setting measured (docs/results.md §12; ``alpha_iters=10`` every round
            bounds ~3.5x slower and pays only where the bounds, not the subdomain count, limit).
            The root's steps stop after ``alpha_root_share`` of the budget (default 0.15), a round's
            at the budget's end.
        device: torch device of the bounds and the search (default CPU; e.g. ``"cuda"``); rollouts run
            where the model's parameters are (plans move there and back). dtype: the bounds' dtype.
        seed: the sampling seed (same seed, same plans at a fixed number of rounds).
        action_region: a :class:`~nn2mip.control.region.PushRegion` (module doc) or None.
        constraint_mode: ``"hard"`` or ``"penalty"``: what the cost's constraints mean (module doc).
        feasibility_tol: the largest constraint or region excess a feasible plan may have (default 1e-6).
        object_order: with the sorting region, whose object is decided first: ``"earliest"`` (the
            earliest undecided step, default) or ``"influence"`` (the undecided step of largest
            width x sensitivity summed over its push).
        fill_batch: while a round has fewer than ``batch`` children, split them again before bounding
            (default True; up to 2 x ``batch`` boxes a round): the first rounds from the root then bound
            as many boxes as later ones, for about the same time on a model whose bound is mostly overhead.
    """

    name = "bab"

    def __init__(self, model, *, time_budget: float | None = 2.0, batch: int = 64, samples: int = 4,
                 warm_fraction: float = 0.3, warm_options: dict | None = None, local_samples: int = 128,
                 local_noise: float = 0.05, local_temperature: float = 0.1, search_share: float = 0.5, gap: float = 1e-4, tolerance: float = 1e-6,
                 max_subdomains: int = 200_000, max_rounds: int | None = None, compile_model=None, compile_options: dict | None = None,
                 backward: bool = True, device=None, dtype=torch.float64, seed: int = 0, action_region=None,
                 constraint_mode: str = "hard", feasibility_tol: float = 1e-6, alpha_iters: int = 0,
                 alpha_lr: float = 0.3, alpha_rounds: int | None = None, alpha_pieces: bool = True,
                 alpha_root_iters: int | None = 50, alpha_root_share: float = 0.15, object_order: str = "earliest",
                 fill_batch: bool = True, **kw):
        super().__init__(model, **kw)
        self._values = None
        if self.action_values is not None:
            # discrete actions: the allowed values inside each dimension's action box; the root box is their hull
            v = self.action_values
            inside = [(v >= lo - 1e-12) & (v <= hi + 1e-12) for lo, hi in zip(self.action_low, self.action_high)]
            if not all(m.any() for m in inside):
                raise PlanningError(f"no allowed action value {v.tolist()} lies inside the action box "
                                    f"[{self.action_low.tolist()}, {self.action_high.tolist()}] of every dimension: "
                                    "widen action_low/action_high or fix action_values")
            if action_region is not None:
                raise PlanningError("the branch-and-bound planner takes discrete action_values or an action_region, "
                                    "not both (the region's cuts would leave the values' boxes): drop one")
            self._values = torch.as_tensor(v, dtype=dtype, device=torch.device(device or "cpu"))
            self._value_box = (np.array([v[m].min() for m in inside]), np.array([v[m].max() for m in inside]))
        check_cost(self.cost)
        if object_order not in ("earliest", "influence"):
            raise ValueError(f"object_order must be 'earliest' or 'influence'; got {object_order!r}")
        self.object_order, self.fill_batch = object_order, bool(fill_batch)
        if constraint_mode not in ("hard", "penalty"):
            raise ValueError(f"constraint_mode must be 'hard' or 'penalty'; got {constraint_mode!r}")
        self.constraint_mode, self.feasibility_tol = constraint_mode, float(feasibility_tol)
        self.action_region = action_region
        self._goal_cost = dataclasses.replace(self.cost, constraints=())
        self.cons = ConstraintBounds(self.cost.constraints, action_region, horizon=self.horizon,
                                     state_dim=self.state_dim, action_dim=self.action_dim)
        self._roll_model = model
        if action_region is not None:  # rollouts of projected plans: what the planner returns is scored
            from nn2mip.control.region import ProjectedModel
            self._roll_model = ProjectedModel(model, action_region, self.history)
        if batch < 1 or samples < 1:
            raise ValueError("batch and samples must be >= 1")
        if not 0.0 <= warm_fraction < 1.0:
            raise ValueError(f"warm_fraction must be in [0, 1); got {warm_fraction}")
        self.time_budget = 2.0 if time_budget is None else float(time_budget)
        self.batch, self.samples, self.warm_fraction = int(batch), int(samples), float(warm_fraction)
        self.local_samples, self.local_noise = int(local_samples), float(local_noise)
        self.local_temperature = float(local_temperature)
        if not 0.0 <= search_share < 1.0:
            raise ValueError(f"search_share must be in [0, 1); got {search_share}")
        self.search_share = float(search_share)
        self.gap, self.tolerance, self.max_subdomains = float(gap), float(tolerance), int(max_subdomains)
        self.max_rounds = None if max_rounds is None else int(max_rounds)
        self.backward = bool(backward)
        if (alpha_iters < 0 or alpha_lr <= 0 or (alpha_rounds is not None and alpha_rounds < 0)
                or (alpha_root_iters is not None and alpha_root_iters < 0)):
            raise PlanningError(f"alpha_iters, alpha_root_iters and alpha_rounds must be >= 0 and alpha_lr > 0; got "
                             f"{alpha_iters}, {alpha_root_iters}, {alpha_rounds}, {alpha_lr}")
        self.alpha_iters, self.alpha_lr = int(alpha_iters), float(alpha_lr)
        self.alpha_rounds = None if alpha_rounds is None else int(alpha_rounds)
        self.alpha_pieces = bool(alpha_pieces)
        self.alpha_root_iters = self.alpha_iters if alpha_root_iters is None else int(alpha_root_iters)
        if not 0.0 < alpha_root_share <= 1.0:
            raise PlanningError(f"alpha_root_share must be in (0, 1]; got {alpha_root_share}")
        self.alpha_root_share = float(alpha_root_share)
        self.device = torch.device(device or "cpu")
        self.dtype = dtype
        self.seed = int(seed)
        self.gen = torch.Generator(device=self.device).manual_seed(self.seed)
        self.model_dtype = model_dtype(self.model)
        try:
            self._model_device = next(self.model.parameters()).device
        except (AttributeError, StopIteration, TypeError):
            self._model_device = torch.device("cpu")
        from nn2mip.lowering import lower

        with np.errstate(invalid="ignore"):
            graph = lower(model if compile_model is None else compile_model, input_bounds=None, passes="default",
                          **(compile_options or {}))
        self.graph = graph
        self.bounds = HorizonBounds(StepNet(graph, device=self.device, dtype=dtype), horizon=self.horizon,
                                    state_dim=self.state_dim, action_dim=self.action_dim, history=self.history)
        self._warm = None
        if self.warm_fraction > 0:
            from nn2mip.control.sampling import MPPI
            self._warm = MPPI(self._roll_model, horizon=self.horizon, state_dim=self.state_dim,
                              action_dim=self.action_dim, history=self.history, action_low=self.action_low,
                              action_high=self.action_high, action_values=self.action_values, cost=self.cost,
                              seed=self.seed,
                              time_budget=self.warm_fraction * self.time_budget,
                              **{"samples": 256, **(warm_options or {})})

    def reset(self) -> None:
        """Forget the warm start and reseed."""
        super().reset()
        self.gen = torch.Generator(device=self.device).manual_seed(self.seed)
        if self._warm is not None:
            self._warm.reset()

    # ---- pieces ---------------------------------------------------------------------------
    def lower_bounds(self, states, actions, goal, f_lo: torch.Tensor, f_hi: torch.Tensor, choice=None,
                     out: dict | None = None, alpha_iters: int | None = None, deadline: float | None = None):
        """Cost bounds over boxes ``(B, H*A)`` of flattened plans: a
        :class:`~nn2mip.control.bab_bounds.CostBound` (``lb``, ``sensitivity``, ``corner``). With
        constraints, ``lb`` adds the penalty's lower bound (``constraint_mode="penalty"``) or is
        ``inf`` where the box provably holds no feasible plan (``"hard"``; the push region always).
        ``choice (B, H)``: the sorting region's object per step (-1 undecided; module doc);
        ``out`` (a dict) receives the state forms (``"forms"``). ``alpha_iters``: alpha-CROWN steps
        (default the planner's ``alpha_iters``), none started after ``deadline`` (a
        ``time.perf_counter()`` time)."""
        forms, traces = self.bounds.unroll(states, actions, f_lo, f_hi)
        if out is not None:
            out["forms"] = forms
        iters = self.alpha_iters if alpha_iters is None else int(alpha_iters)
        back = ((lambda lam, alphas=None: self.bounds.backward(lam, traces, states, actions, alphas))
                if self.backward else None)
        slopes = self.bounds.crown_slopes(traces) if back is not None and iters > 0 else None
        cb = cost_lower_bound(self._goal_cost, forms, goal, f_lo, f_hi, self.action_dim, backward=back,
                              slopes=slopes, alpha_iters=iters, alpha_lr=self.alpha_lr,
                              alpha_pieces=self.alpha_pieces, alpha_deadline=deadline)
        if not self.cons.active:
            return cb
        got = self.cons.lower(forms, states[-1], f_lo, f_hi, choice)
        lb = cb.lb + got["penalty"] if self.constraint_mode == "penalty" else cb.lb
        dead = got["region"] > self.feasibility_tol
        if self.constraint_mode == "hard":
            dead = dead | (got["violation"] > self.feasibility_tol)
        return CostBound(torch.where(dead, torch.full_like(lb, np.inf), lb), cb.sensitivity, cb.corner)

    def evaluate(self, states, actions, goal, plans: torch.Tensor) -> dict:
        """Plans ``(B, H*A)`` under the torch model (float64 on the planner's device): ``plans`` (projected
        into the push region along their own rollout, when there is one: what the planner would
        return), ``goal`` (the cost without constraints), ``penalty``, ``violation`` (the largest
        constraint excess), ``region`` (the region's violation), ``search`` (goal + penalty: what the
        local search minimises) and ``value`` (the incumbent's criterion: ``inf`` for a plan that is
        not feasible, see the module doc)."""
        p = self._round(plans).reshape(-1, self.horizon, self.action_dim).to(device=self._model_device,
                                                                             dtype=self.model_dtype)
        with torch.no_grad():
            traj = rollout(self._roll_model, states, actions, p)
            if self.action_region is not None:
                p = self.action_region.project(traj[:, :-1], p)
            goal_c = self._goal_cost.torch(traj, goal, p)
            pen, viol = violations(self.cost.constraints, traj, p)
            reg = (torch.as_tensor(self.action_region.violation(traj[:, :-1].cpu().double().numpy(),
                                                                p.cpu().double().numpy()).max(-1))
                   if self.action_region is not None else torch.zeros(len(p), dtype=torch.float64))
        out = {"plans": p.reshape(len(p), -1), "goal": goal_c, "penalty": pen, "violation": viol, "region": reg}
        out = {k: v.to(device=self.device, dtype=self.dtype) for k, v in out.items()}
        out["search"] = out["goal"] + out["penalty"]
        ok = out["region"] <= self.feasibility_tol
        if self.constraint_mode == "hard":
            ok = ok & (out["violation"] <= self.feasibility_tol)
            value = out["goal"]
        else:
            value = out["search"]
        out["value"] = torch.where(ok, value, torch.full_like(value, np.inf))
        return out

    def score(self, states, actions, goal, plans: torch.Tensor) -> torch.Tensor:
        """The incumbent's criterion of ``plans (B, H*A)`` (:meth:`evaluate`'s ``value``)."""
        return self.evaluate(states, actions, goal, plans)["value"]

    def _round(self, plans: torch.Tensor) -> torch.Tensor:
        """Flattened plans ``(B, H*A)`` rounded to the nearest allowed value in each dimension's action
        box (unchanged without discrete ``action_values``)."""
        if self._values is None:
            return plans
        T = lambda x: torch.as_tensor(np.tile(x, self.horizon), dtype=plans.dtype, device=plans.device)  # noqa: E731
        # clamped into the hull of a dimension's values first: the nearest value is then one of them
        x = torch.minimum(torch.maximum(plans, T(self._value_box[0])), T(self._value_box[1]))
        v = self._values.to(device=plans.device, dtype=plans.dtype)
        return v[(x[..., None] - v).abs().argmin(-1)]

    def _split(self, lo: torch.Tensor, hi: torch.Tensor, d: torch.Tensor):
        """Where boxes ``(k, nf)`` split along dimension ``d (k,)``: ``(upper end of the first
        child, lower end of the second)``; the midpoint, or with discrete values the two halves
        of the values in ``[lo, hi]`` (each child the hull of its half: a single value is a point)."""
        rows = torch.arange(len(d), device=lo.device)
        a, b = lo[rows, d], hi[rows, d]
        if self._values is None:
            mid = 0.5 * (a + b)
            return mid, mid
        v = self._values.to(device=lo.device, dtype=lo.dtype)
        tol = 1e-9 * (1.0 + v.abs().max())
        i0 = torch.searchsorted(v, a - tol)  # the first value >= a
        i1 = torch.searchsorted(v, b + tol, right=True) - 1  # the last value <= b
        m = torch.div(i0 + i1, 2, rounding_mode="floor")
        return v[m], v[(m + 1).clamp(max=len(v) - 1)]

    def _local_round(self, states, actions, goal, mean, inc, lo, hi):
        """One MPPI round around ``mean`` in the whole box: the new mean (the incumbent ``inc`` is updated).
        With discrete values: the best plan so far with each entry redrawn from the allowed values with
        probability ``max(local_noise, 1 / (H A))``; the new mean is the best plan."""
        if self._values is not None:
            base = self._round(inc.search_plan[None] if inc.search_plan is not None else mean[None])
            shape = (self.local_samples, lo.shape[1])
            draw = self._values[torch.randint(len(self._values), shape, generator=self.gen, device=self.device)]
            flip = torch.rand(shape, generator=self.gen, dtype=self.dtype, device=self.device) < max(
                self.local_noise, 1.0 / lo.shape[1])
            local = torch.where(flip, draw.to(self.dtype), base)
            local[0] = base[0]
            inc.offer(self.evaluate(states, actions, goal, local))
            return inc.search_plan.clone()
        eps = torch.randn((self.local_samples, lo.shape[1]), generator=self.gen, dtype=self.dtype, device=self.device)
        local = torch.maximum(torch.minimum(mean + eps * self.local_noise * (hi - lo), hi), lo)
        local[0] = mean
        c = inc.offer(self.evaluate(states, actions, goal, local))
        spread = float(c.max() - c.min())
        wts = torch.softmax(-(c - c.min()) / max(self.local_temperature * spread, 1e-12), dim=0)
        return (wts[:, None] * local).sum(0)

    def _bound(self, states, actions, goal, lo, hi, choice, alpha_iters=None, deadline=None):
        """Bound boxes ``(B, nf)`` with object choices ``choice (B, H)`` (``(B, 0)`` without the sorting
        region): ``(CostBound, lo, hi)``. With the sorting region each box is cut to its choices
        before (step 0, exact at ``y_0``) and after the bound (every step, at the states' intervals
        over the box: the bound stays valid for the smaller box); a box left with no push is ``inf``.
        ``alpha_iters``, ``deadline``: as :meth:`lower_bounds`."""
        if not self.cons.choices:
            return self.lower_bounds(states, actions, goal, lo, hi, alpha_iters=alpha_iters, deadline=deadline), lo, hi
        lo, hi, ok = self.cons.shrink_choices(None, states[-1], lo, hi, choice)
        got = {}
        cb = self.lower_bounds(states, actions, goal, lo, hi, choice, out=got, alpha_iters=alpha_iters,
                               deadline=deadline)
        lo, hi, ok2 = self.cons.shrink_choices(got["forms"], states[-1], lo, hi, choice)
        lb = torch.where(ok & ok2, cb.lb, torch.full_like(cb.lb, np.inf))
        return CostBound(lb, cb.sensitivity, cb.corner), lo, hi

    def _children(self, p_lo, p_hi, p_sc, p_k):
        """Children ``(lo, hi, choice, parent)`` of the subdomains ``(k, nf)``: a subdomain with an
        undecided step (the sorting region) gets one child per object for its earliest undecided
        step; the others are split in two along their most influential dimension (``_split``)."""
        dev = p_lo.device
        n = self.cons.choices
        undecided = (p_k < 0).any(1) if p_k.shape[1] else torch.zeros(len(p_lo), dtype=torch.bool, device=dev)
        parts = []
        obj = torch.nonzero(undecided)[:, 0]
        if len(obj):
            und = p_k[obj] < 0
            if self.object_order == "influence":  # the undecided step whose push box moves the bound most
                step_sc = p_sc[obj].reshape(len(obj), self.horizon, self.action_dim).sum(2)
                t = torch.argmax(torch.where(und, step_sc, torch.full_like(step_sc, -np.inf)), dim=1)
            else:
                t = torch.argmax(und.to(torch.int8), dim=1)  # the earliest undecided step
            rep = obj.repeat_interleave(n)
            ks = p_k[rep].clone()
            ks[torch.arange(len(rep), device=dev), t.repeat_interleave(n)] = torch.arange(n, device=dev).repeat(len(obj))
            parts.append((p_lo[rep], p_hi[rep], ks, rep))
        box = torch.nonzero(~undecided)[:, 0]
        if len(box):
            lo, hi, sc = p_lo[box], p_hi[box], p_sc[box]
            width = hi - lo
            score = torch.where(sc.amax(1, keepdim=True) > 0, sc, width)
            d = torch.argmax(score, dim=1)
            rows = torch.arange(len(box), device=dev)
            up, down = self._split(lo, hi, d)
            c_lo, c_hi = torch.cat([lo, lo.clone()]), torch.cat([hi.clone(), hi])
            c_hi[rows, d] = up
            c_lo[len(box) + rows, d] = down
            parts.append((c_lo, c_hi, torch.cat([p_k[box], p_k[box]]), torch.cat([box, box])))
        return tuple(torch.cat([p[i] for p in parts]) for i in range(4))

    def _plan(self, states, actions, goal):
        t0 = time.perf_counter()
        deadline = t0 + self.time_budget
        dev, dt = self.device, self.dtype
        box_lo, box_hi = (self.action_low, self.action_high) if self._values is None else self._value_box
        lo = torch.as_tensor(np.tile(box_lo, self.horizon), dtype=dt, device=dev)[None]
        hi = torch.as_tensor(np.tile(box_hi, self.horizon), dtype=dt, device=dev)[None]
        # the push region: the root box shrunk to the actions it allows (every feasible plan stays in)
        lo, hi = self.cons.tighten(lambda a, b: self.bounds.states(states, actions, a, b), states[-1], lo, hi)
        inc = _Incumbent()
        # incumbent: the warm start (MPPI from the shifted plan) and the box centre
        cands = [0.5 * (lo + hi)]
        warm_cost = None
        if self._warm is not None:
            if self.previous is not None:
                self._warm.previous = self.previous.copy()
            w = self._warm.plan((states, actions), goal)
            cands.append(torch.as_tensor(w.reshape(1, -1), dtype=dt, device=dev))
            warm_cost = float(self._warm.last_stats["objective"])
        if self.previous is not None:
            cands.append(torch.as_tensor(self.warm_start().reshape(1, -1), dtype=dt, device=dev).clamp(lo, hi))
        inc.offer(self.evaluate(states, actions, goal, torch.cat(cands)))
        mean = inc.search_plan.clone()  # the local search's mean: the best by the penalised cost
        # the root; a subdomain is a box and, with the sorting region, an object per step (-1: undecided)
        root_k = torch.full((1, self.horizon if self.cons.choices else 0), -1, dtype=torch.long, device=dev)
        t_root = time.perf_counter()
        root, r_lo, r_hi = self._bound(states, actions, goal, lo, hi, root_k, self.alpha_root_iters,
                                       min(deadline, t_root + self.alpha_root_share * self.time_budget))
        pool_lo, pool_hi, pool_lb, pool_sc, pool_k = r_lo, r_hi, root.lb, root.sensitivity * (r_hi - r_lo), root_k
        inc.offer(self.evaluate(states, actions, goal, root.corner))
        pruned_min, leaf_min, bounded, rounds, pruned, leaves = np.inf, np.inf, 1, 0, 0, 0
        # a round bounds at least as many boxes as the root: the first one is not started when the
        # root's time would already take it past the budget (on the sorting GNN at H=8 it overran 40 %)
        last_round = time.perf_counter() - t_root
        capped = False
        fan = max(2, self.cons.choices)  # children per split subdomain, at most
        while True:
            # prune: subdomains that cannot beat the incumbent (or, at inf, hold no feasible plan)
            dead = pool_lb >= inc.value - self.tolerance
            # leaves: a single plan (a point box, every object decided: discrete values), nothing to split;
            # their bounds stay in the certified one
            leaf = ~dead & ((pool_hi - pool_lo).amax(1) <= 0) & ~(pool_k < 0).any(1)
            if bool(leaf.any()):
                leaf_min = min(leaf_min, float(pool_lb[leaf].min()))
                leaves += int(leaf.sum())
            if bool(dead.any()):
                pruned_min = min(pruned_min, float(pool_lb[dead].min()))
                pruned += int(dead.sum())
            if bool(dead.any() or leaf.any()):
                alive = ~(dead | leaf)
                pool_lo, pool_hi, pool_lb, pool_sc, pool_k = (pool_lo[alive], pool_hi[alive], pool_lb[alive],
                                                              pool_sc[alive], pool_k[alive])
            open_min = float(pool_lb.min()) if len(pool_lb) else np.inf
            bound = min(open_min, pruned_min, leaf_min, inc.value)
            if not len(pool_lb) or (inc.plan is not None and inc.value - bound
                                    <= max(self.tolerance, self.gap * max(abs(inc.value), 1e-10))):
                break  # (without a feasible incumbent the gap is inf: the search goes on)
            if self.max_rounds is not None and rounds >= self.max_rounds:
                break
            # a round is not started when the last one's duration would take it past the budget;
            # the time left goes to the local search
            if time.perf_counter() + last_round >= deadline:
                while self.local_samples:
                    t_local = time.perf_counter()
                    mean = self._local_round(states, actions, goal, mean, inc, lo, hi)
                    if 2 * time.perf_counter() - t_local >= deadline:  # the next would overrun
                        break
                break
            if len(pool_lb) + 2 * fan * self.batch > self.max_subdomains:
                capped = True
                break
            rounds += 1
            t_round = time.perf_counter()
            k = min(self.batch, len(pool_lb))
            order = torch.argsort(pool_lb)
            take, keep = order[:k], order[k:]
            p_lo, p_hi, p_lb, p_sc, p_k = pool_lo[take], pool_hi[take], pool_lb[take], pool_sc[take], pool_k[take]
            pool_lo, pool_hi, pool_lb, pool_sc, pool_k = (pool_lo[keep], pool_hi[keep], pool_lb[keep], pool_sc[keep],
                                                          pool_k[keep])
            c_lo, c_hi, c_k, parent = self._children(p_lo, p_hi, p_sc, p_k)
            # a small pool fills the batch: children are split again before bounding (up to 2 x batch
            # boxes; a skipped level's bound is only looser than its children's, which keep their
            # parent's), so the first rounds from the root bound more than a handful of boxes each
            p_w = p_hi - p_lo
            while self.fill_batch and fan * len(c_lo) <= 2 * self.batch and bool(
                    (((c_hi - c_lo).amax(1) > 0) | (c_k < 0).any(1) if c_k.shape[1] else (c_hi - c_lo).amax(1) > 0)
                    .all()):
                g_sc = p_sc[parent] * torch.where(p_w[parent] > 0, (c_hi - c_lo) / p_w[parent].clamp(min=1e-300), 0.0)
                c_lo, c_hi, c_k, sub = self._children(c_lo, c_hi, g_sc, c_k)
                parent = parent[sub]
            cb, c_lo, c_hi = self._bound(states, actions, goal, c_lo, c_hi, c_k,
                                         0 if self.alpha_rounds is not None and rounds > self.alpha_rounds else None,
                                         deadline)
            c_lb = torch.maximum(cb.lb, p_lb[parent])  # a child is inside its parent
            c_sc = cb.sensitivity * (c_hi - c_lo)
            bounded += len(c_lo)
            # new incumbents: each child's centre, the corner its linear bound points to, uniform samples
            u = torch.rand((len(c_lo), self.samples - 1, lo.shape[1]), generator=self.gen, dtype=dt, device=dev)
            plans = torch.cat([(0.5 * (c_lo + c_hi))[:, None], cb.corner[:, None],
                               c_lo[:, None] + u * (c_hi - c_lo)[:, None]], 1)
            inc.offer(self.evaluate(states, actions, goal, plans.reshape(-1, lo.shape[1])))
            # the local search gets search_share of the time: as long as this round's bounding took
            spent, t_local = time.perf_counter() - t_round, time.perf_counter()
            want = spent * self.search_share / max(1.0 - self.search_share, 1e-9)
            while self.local_samples:
                mean = self._local_round(states, actions, goal, mean, inc, lo, hi)
                now = time.perf_counter()
                if now - t_local >= want or now >= deadline:
                    break
            last_round = time.perf_counter() - t_round
            pool_lo = torch.cat([pool_lo, c_lo])
            pool_hi = torch.cat([pool_hi, c_hi])
            pool_lb = torch.cat([pool_lb, c_lb])
            pool_sc = torch.cat([pool_sc, c_sc])
            pool_k = torch.cat([pool_k, c_k])
        open_min = float(pool_lb.min()) if len(pool_lb) else np.inf
        bound = min(open_min, pruned_min, leaf_min, inc.value)
        found = inc.plan is not None
        best = inc.plan if found else inc.search_plan
        ev = self.evaluate(states, actions, goal, best[None])
        objective = inc.value if found else float(ev["search"][0])
        gap_abs = inc.value - bound if found else np.inf
        rel = gap_abs / max(abs(inc.value), 1e-10) if found else np.inf
        closed = found and gap_abs <= max(self.tolerance, self.gap * max(abs(inc.value), 1e-10))
        status = "optimal" if closed else "feasible" if found else "infeasible" if bound == np.inf else "no_incumbent"
        self.last_stats = {"planner": self.name, "seconds": time.perf_counter() - t0, "objective": objective,
                           "best_bound": bound, "gap": rel, "gap_abs": gap_abs,
                           "status": status, "subdomains": bounded,
                           "open": int(len(pool_lb)), "pruned": pruned, "leaves": leaves, "rounds": rounds,
                           "warm_objective": warm_cost, "capped": capped}
        if self.cons.active:
            self.last_stats.update(feasible=found, goal_cost=float(ev["goal"][0]), penalty=float(ev["penalty"][0]),
                                   penetration=float(ev["violation"][0]), region_violation=float(ev["region"][0]),
                                   constraint_mode=self.constraint_mode)
        return best.reshape(self.horizon, self.action_dim).cpu().double().numpy()


class _Incumbent:
    """The best plan so far by the planner's criterion (``value``; None until a feasible one is
    offered) and, as the fallback and the local search's start, the best by the penalised cost."""

    def __init__(self):
        self.plan, self.value = None, np.inf
        self.search_plan, self.search_value = None, np.inf

    def offer(self, ev: dict) -> torch.Tensor:
        """Take the best of :meth:`BaBPlanner.evaluate`'s plans ``ev``; returns their search costs."""
        j = int(torch.argmin(ev["value"]))
        if float(ev["value"][j]) < self.value:
            self.plan, self.value = ev["plans"][j].clone(), float(ev["value"][j])
        i = int(torch.argmin(ev["search"]))
        if float(ev["search"][i]) < self.search_value or self.search_plan is None:
            self.search_plan, self.search_value = ev["plans"][i].clone(), float(ev["search"][i])
        return ev["search"]
