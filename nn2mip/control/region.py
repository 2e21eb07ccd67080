"""Action trust regions for pushing tasks: keep plans where the data has support (§3.5).

Random-interaction data for pushing (``PushEnv.sample_action``) only hold pushes that
start near the object and travel a bounded length. A learnt model extrapolates badly
elsewhere, so a planner that is free to push anywhere finds pushes that *miss* the
object but that the model believes move it. :class:`PushRegion` is the one rule every
planner uses:

* the push start ``(a[s0], a[s1])`` lies within ``radius`` (per coordinate, an
  L-infinity box) of the object's centre ``C @ y_t + c0`` — linear in the state, so a
  linear constraint in the MIP (fixed at step 0, tied to the predicted state later);
* the push vector ``end - start`` is at most ``max_push`` per coordinate;
* optionally the push end lies within ``end_radius`` of the centre (so a push that
  starts near the object also ends near it: it goes *into* the object, as in the data).

The MIP gets these as linear rows (:meth:`PushRegion.add_to_mip`); the samplers score
and return actions *projected* onto the region (:meth:`PushRegion.project` is a clip,
the exact Euclidean projection onto these boxes), through :class:`ProjectedModel` (the
projection inside each rollout step, where the current predicted state is known) and
:class:`RegionPlanner` (the returned plan projected the same way). Both sets are the
same, so the comparison is fair.
"""

from __future__ import annotations

import numpy as np
import torch

from nn2mip.control.base import check_history
from nn2mip.control.rollout import predict


class PushRegion:
    """Push start near the object's centre, push vector bounded; see the module doc.

    Args:
        center_map: ``(C (2, S), c0 (2,))``: the object's centre is ``C @ y + c0``.
        radius: max ``|start - centre|`` per coordinate (scalar or 2 values).
        max_push: max ``|end - start|`` per coordinate (scalar, 2 values, or None: unbounded).
        end_radius: max ``|end - centre|`` per coordinate (None: unbounded).
        action_low, action_high: the action box (projected actions stay inside it).
        start, end: the action indices of the push start and end points.
    """

    def __init__(self, center_map, radius, max_push=None, action_low=0.0, action_high=500.0,
                 start=(0, 1), end=(2, 3), end_radius=None):
        C, c0 = center_map
        self.C = np.atleast_2d(np.asarray(C, float))
        self.c0 = np.asarray(c0, float).reshape(-1)
        if self.C.shape[0] != 2 or self.c0.shape != (2,):
            raise ValueError(f"center_map must be (C of shape (2, state_dim), c0 of shape (2,)); got "
                             f"{self.C.shape} and {self.c0.shape}")
        self.radius = np.broadcast_to(np.asarray(radius, float), (2,)).copy()
        self.max_push = None if max_push is None else np.broadcast_to(np.asarray(max_push, float), (2,)).copy()
        self.end_radius = None if end_radius is None else np.broadcast_to(np.asarray(end_radius, float), (2,)).copy()
        if np.any(self.radius <= 0) or any(b is not None and np.any(b <= 0) for b in (self.max_push, self.end_radius)):
            raise ValueError("radius, max_push and end_radius must be positive")
        self.start, self.end = list(start), list(end)
        self.action_low = np.broadcast_to(np.asarray(action_low, float), (4,)).copy()
        self.action_high = np.broadcast_to(np.asarray(action_high, float), (4,)).copy()

    @classmethod
    def fit(cls, states, actions, C, c0, quantile: float = 0.99, workspace: float = 500.0, end: bool = False,
            **kw) -> "PushRegion":
        """The region fitted to the data's pushes: ``radius`` and ``max_push`` are the
        ``quantile`` of ``|start - centre|`` and of ``|end - start|`` (per push, the larger
        coordinate), from states ``(N, S)`` and the actions ``(N, 4)`` taken in them; with
        ``end``, also ``end_radius`` of ``|end - centre|``. Each condition alone holds
        ``quantile`` of the pushes (all together somewhat fewer)."""
        states, actions = np.asarray(states, float), np.asarray(actions, float)
        centre = states @ np.asarray(C, float).T + np.asarray(c0, float)
        off = np.abs(actions[:, [0, 1]] - centre).max(axis=1)
        push = np.abs(actions[:, [2, 3]] - actions[:, [0, 1]]).max(axis=1)
        end_off = np.abs(actions[:, [2, 3]] - centre).max(axis=1)
        return cls((C, c0), float(np.quantile(off, quantile)), float(np.quantile(push, quantile)),
                   action_low=0.0, action_high=workspace,
                   end_radius=float(np.quantile(end_off, quantile)) if end else None, **kw)

    def describe(self) -> dict:
        """JSON-able parameters."""
        return {"radius": self.radius.tolist(), "max_push": None if self.max_push is None else self.max_push.tolist(),
                "end_radius": None if self.end_radius is None else self.end_radius.tolist(),
                "C": self.C.tolist(), "c0": self.c0.tolist()}

    def center(self, states):
        """The object's centre ``(..., 2)`` of states ``(..., S)`` (numpy or torch)."""
        if isinstance(states, torch.Tensor):
            C = torch.as_tensor(self.C, dtype=states.dtype)
            return states @ C.T + torch.as_tensor(self.c0, dtype=states.dtype)
        return np.asarray(states, float) @ self.C.T + self.c0

    def project(self, states, actions):
        """Actions ``(..., 4)`` clipped into the region of states ``(..., S)`` (numpy or torch):
        the start into the box around the centre (then the action box), the end into the box
        around the start (then the action box)."""
        torch_in = isinstance(actions, torch.Tensor)
        if torch_in:
            lib_clip = torch.clamp
            T = lambda x: torch.as_tensor(x, dtype=actions.dtype)  # noqa: E731
            a = actions.clone()
        else:
            lib_clip = np.clip
            T = np.asarray  # noqa: E731
            a = np.array(actions, float, copy=True)
        c = self.center(states)
        s, e = self.start, self.end
        st = lib_clip(a[..., s], c - T(self.radius), c + T(self.radius))
        st = lib_clip(st, T(self.action_low[s]), T(self.action_high[s]))
        en = a[..., e]
        if self.max_push is not None:
            en = lib_clip(en, st - T(self.max_push), st + T(self.max_push))
        if self.end_radius is not None:
            # the intersection of the two boxes is not empty: the start lies within radius of c
            # and, for a consistent region, end_radius + max_push >= radius (else clip to the box)
            en = lib_clip(en, c - T(self.end_radius), c + T(self.end_radius))
        en = lib_clip(en, T(self.action_low[e]), T(self.action_high[e]))
        a[..., s], a[..., e] = st, en
        return a

    def violation(self, states, actions) -> np.ndarray:
        """How far actions ``(..., 4)`` lie outside the region of states ``(..., S)`` (0 inside)."""
        a = np.asarray(actions, float)
        c = self.center(np.asarray(states, float))
        v = np.maximum(np.abs(a[..., self.start] - c) - self.radius, 0.0).max(-1)
        if self.max_push is not None:
            v = np.maximum(v, np.maximum(np.abs(a[..., self.end] - a[..., self.start]) - self.max_push, 0.0).max(-1))
        if self.end_radius is not None:
            v = np.maximum(v, np.maximum(np.abs(a[..., self.end] - c) - self.end_radius, 0.0).max(-1))
        return v

    def action_box(self, state):
        """``(lo, hi)`` per action dimension that holds every action of the region at the known
        ``state`` (for tighter MIP bounds at step 0)."""
        c = self.center(np.asarray(state, float).reshape(-1))
        lo, hi = self.action_low.copy(), self.action_high.copy()
        reach = self.radius + (self.max_push if self.max_push is not None else np.inf)
        if self.end_radius is not None:
            reach = np.minimum(reach, self.end_radius)
        lo[self.start] = np.maximum(lo[self.start], c - self.radius)
        hi[self.start] = np.minimum(hi[self.start], c + self.radius)
        lo[self.end] = np.maximum(lo[self.end], c - reach)
        hi[self.end] = np.minimum(hi[self.end], c + reach)
        return lo, hi

    def add_to_mip(self, model, states, actions) -> int:
        """Write the region as linear rows on python-mip ``model``: ``states (H+1, S)`` and
        ``actions (H, A)`` arrays of variables; returns the number of rows added."""
        from mip import xsum

        rows = 0
        for t in range(actions.shape[0]):
            for j, (si, ei) in enumerate(zip(self.start, self.end)):
                centre = xsum(float(self.C[j, i]) * states[t, i] for i in range(states.shape[1])
                              if self.C[j, i] != 0.0) + float(self.c0[j])
                model += actions[t, si] - centre <= float(self.radius[j])
                model += centre - actions[t, si] <= float(self.radius[j])
                rows += 2
                if self.max_push is not None:
                    model += actions[t, ei] - actions[t, si] <= float(self.max_push[j])
                    model += actions[t, si] - actions[t, ei] <= float(self.max_push[j])
                    rows += 2
                if self.end_radius is not None:
                    model += actions[t, ei] - centre <= float(self.end_radius[j])
                    model += centre - actions[t, ei] <= float(self.end_radius[j])
                    rows += 2
        return rows

    def project_plan(self, model, states, actions, plan) -> np.ndarray:
        """``plan (H, A)`` projected step by step along its own predicted trajectory under
        ``model`` (step 0 on the observed state); in the region by construction."""
        pred = predict(ProjectedModel(model, self, len(states)), states, actions, plan)
        return self.project(pred[:-1], np.asarray(plan, float))


class ProjectedModel(torch.nn.Module):
    """``model`` with the newest action of each window projected into ``region`` (using the
    newest state of the window): rollouts under it score what :class:`RegionPlanner` returns."""

    def __init__(self, model, region: PushRegion, history: int):
        super().__init__()
        self.inner, self.region, self.history = model, region, int(history)
        self.state_dim = region.C.shape[1]

    def forward(self, x):
        h, s = self.history, self.state_dim
        a_dim = (x.shape[-1] - h * s) // h
        y_now = x[..., (h - 1) * s:h * s]
        a_now = self.region.project(y_now, x[..., -a_dim:])
        return self.inner(torch.cat([x[..., :-a_dim], a_now], dim=-1))


class RegionPlanner:
    """A planner whose plans are projected into ``region`` (and scored projected: build the
    inner planner on ``ProjectedModel(model, region, history)``). Behaves as the inner planner
    otherwise (same name, stats, reset)."""

    def __init__(self, inner, region: PushRegion, model):
        self.__dict__.update(inner=inner, region=region, raw_model=model)

    def __getattr__(self, name):
        return getattr(self.__dict__["inner"], name)

    def __setattr__(self, name, value):
        setattr(self.inner, name, value)

    def plan(self, history, goal) -> np.ndarray:
        inner = self.inner
        raw = inner.plan(history, goal)
        states, actions = check_history(history, inner.state_dim, inner.action_dim, inner.history)
        plan = self.region.project_plan(self.raw_model, states, actions, raw)
        inner.previous = plan.copy()
        inner.last_stats = {**(inner.last_stats or {}), "region_moved": float(np.abs(plan - raw).max())}
        return plan


class AdaptiveRegion:
    """A planner whose push region shrinks when the model's promises fail, the classic
    trust-region rule (ratio test; Conn, Gould & Toint, *Trust-Region Methods*, 2000):

    after each executed step, ``rho = actual / predicted`` decrease of the goal distance
    ``sum |w * (y - goal)|`` (predicted by ``model`` for the plan's first action from the
    state it was planned in). ``rho < low``: the region's ``end_radius`` (or its ``radius``
    without one) is multiplied by ``shrink`` (not below ``min_scale`` of its start); ``rho >
    high``: by ``grow`` (not above the start). A push that the model believes moves the
    object but that misses it gets ``rho ~ 0``, so the next push must end deeper inside the
    object: a deterministic planner (the MIP) cannot repeat a failed push forever on an
    unchanged state, which is how it got stuck (``results/push/region_data/object_frame_adaptive_region``).

    ``region`` must be this planner's own (the inner planner, and an MIP's warm-start
    sampler, built on it): it is changed in place before every plan. Assumes a re-plan after
    every step (``replan_every=1``) toward one goal per episode; :meth:`reset` restores it.
    ``last_stats`` gains ``region_scale`` and ``rho``.
    """

    def __init__(self, inner, region: PushRegion, model, shrink: float = 0.5, grow: float = 2.0,
                 min_scale: float = 0.25, low: float = 0.25, high: float = 0.75, weights=None):
        if not (0 < shrink < 1 <= grow and 0 < min_scale <= 1 and 0 <= low < high):
            raise ValueError("AdaptiveRegion needs 0 < shrink < 1 <= grow, 0 < min_scale <= 1 and 0 <= low < high; "
                             f"got shrink={shrink}, grow={grow}, min_scale={min_scale}, low={low}, high={high}")
        self.__dict__.update(inner=inner, region=region, raw_model=model, shrink=float(shrink), grow=float(grow),
                             min_scale=float(min_scale), low=float(low), high=float(high),
                             weights=None if weights is None else np.asarray(weights, float),
                             _attr="end_radius" if region.end_radius is not None else "radius", scale=1.0, _last=None)
        self.__dict__["_base"] = getattr(region, self._attr).copy()

    def __getattr__(self, name):
        return getattr(self.__dict__["inner"], name)

    def __setattr__(self, name, value):
        setattr(self.inner, name, value)

    def _distance(self, state, goal) -> float:
        d = np.abs(np.asarray(state, float) - np.asarray(goal, float))
        return float((d if self.weights is None else self.weights * d).sum())

    def _update(self, state, goal) -> float | None:
        if self._last is None:
            return None
        before, predicted_state, last_goal = self._last
        if not np.array_equal(last_goal, goal):
            return None
        d0 = self._distance(before, goal)
        predicted = d0 - self._distance(predicted_state, goal)
        if predicted <= 1e-9 * max(d0, 1.0):  # the plan promised nothing: nothing to learn
            return None
        rho = (d0 - self._distance(state, goal)) / predicted
        if rho < self.low:
            self.__dict__["scale"] = max(self.scale * self.shrink, self.min_scale)
        elif rho > self.high:
            self.__dict__["scale"] = min(self.scale * self.grow, 1.0)
        return float(rho)

    def plan(self, history, goal) -> np.ndarray:
        inner = self.inner
        states, actions = check_history(history, inner.state_dim, inner.action_dim, inner.history)
        goal = np.asarray(goal, float)
        rho = self._update(states[-1], goal)
        setattr(self.region, self._attr, self._base * self.scale)
        plan = inner.plan(history, goal)
        pred = predict(self.raw_model, states, actions, np.asarray(plan, float)[:1])[1]
        self.__dict__["_last"] = (states[-1].copy(), pred, goal.copy())
        inner.last_stats = {**(inner.last_stats or {}), "region_scale": self.scale, "rho": rho}
        return plan

    def reset(self) -> None:
        """A new episode: the full region, no previous step."""
        self.__dict__.update(scale=1.0, _last=None)
        setattr(self.region, self._attr, self._base.copy())
        if hasattr(self.inner, "reset"):
            self.inner.reset()
