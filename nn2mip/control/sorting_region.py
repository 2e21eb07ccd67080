"""Action trust region for sorting: every push goes at *one* of the N objects (§3.5).

The sorting data (``SortingEnv.sample_action``) hold only pushes aimed through an object:
the push starts a little before it and ends around or past its centre. A learnt GNN is
wrong elsewhere (a push through empty space that it believes moves something), and a
planner free to push anywhere finds exactly those pushes. :class:`SortingRegion` is the
per-object :class:`~nn2mip.control.region.PushRegion` rule, made a *union* over the
objects: for some object ``k``,

* ``|start - c_k| <= radius`` and ``|end - c_k| <= end_radius`` (per coordinate, L-inf),
* ``|end - start| <= max_push`` (per coordinate),

with ``c_k`` object ``k``'s position (fixed at step 0, the predicted state later). The union
is a disjunction: in the MIP one binary per object and step picks the object (big-M rows,
:meth:`add_to_mip`); the samplers score and return actions projected onto the nearest
object's box (:meth:`project`: the exact Euclidean projection onto the union, as the
nearest of the per-box clips). Both sets are the same, so the comparison is fair. The
interface is :class:`PushRegion`'s, so :class:`~nn2mip.control.region.ProjectedModel`,
:class:`~nn2mip.control.region.RegionPlanner` and the MIP planner take it unchanged.
"""

from __future__ import annotations

import numpy as np
import torch

from nn2mip.control.rollout import predict


class SortingRegion:
    """Push at one of ``n_objects`` objects (the union of per-object boxes); see the module doc.

    Args:
        n_objects: N; the state is ``(x_0, y_0, ..., x_{N-1}, y_{N-1})``.
        radius: max ``|start - c_k|`` per coordinate; end_radius: max ``|end - c_k|``;
        max_push: max ``|end - start|`` per coordinate (None: unbounded).
        action_low, action_high: the action box (4 values or scalars).
    """

    def __init__(self, n_objects: int, radius, end_radius, max_push=None, action_low=0.0, action_high=500.0):
        self.n_objects = int(n_objects)
        if self.n_objects < 1:
            raise ValueError(f"n_objects must be >= 1, got {n_objects}")
        self.radius = np.broadcast_to(np.asarray(radius, float), (2,)).copy()
        self.end_radius = np.broadcast_to(np.asarray(end_radius, float), (2,)).copy()
        self.max_push = None if max_push is None else np.broadcast_to(np.asarray(max_push, float), (2,)).copy()
        if np.any(self.radius <= 0) or np.any(self.end_radius <= 0) or (
                self.max_push is not None and np.any(self.max_push <= 0)):
            raise ValueError("radius, end_radius and max_push must be positive")
        self.action_low = np.broadcast_to(np.asarray(action_low, float), (4,)).copy()
        self.action_high = np.broadcast_to(np.asarray(action_high, float), (4,)).copy()
        self.start, self.end = [0, 1], [2, 3]
        # the objects' centroid as a linear map of the state; ProjectedModel reads its width
        # (C.shape[1]) as the state size
        self.C = np.tile(np.eye(2), self.n_objects) / self.n_objects
        self.c0 = np.zeros(2)

    def __getstate__(self):
        # the MIP's selector binaries (add_to_mip) belong to one process's model: a copy sent
        # to a worker (IsolatedPlanner) leaves them behind
        return {k: v for k, v in self.__dict__.items() if k != "selectors"}

    @classmethod
    def fit(cls, states, actions, n_objects: int, quantile: float = 0.95, workspace: float = 500.0,
            data_objects: int | None = None) -> "SortingRegion":
        """The region of a dataset's pushes: ``radius``, ``end_radius`` and ``max_push`` are the
        ``quantile`` of ``|start - c|``, ``|end - c|`` and ``|end - start|`` (per push, the larger
        coordinate), ``c`` the object nearest to the push start. ``states (M, 2 n)`` and the
        ``actions (M, 4)`` taken in them, ``n = data_objects`` (default: from the width); the
        region returned is for ``n_objects`` objects."""
        states, actions = np.asarray(states, float), np.asarray(actions, float)
        n = data_objects or states.shape[1] // 2
        pts = states.reshape(len(states), n, 2)
        start, end = actions[:, None, :2], actions[:, None, 2:]
        off = np.abs(start - pts).max(-1)  # (M, n)
        k = off.argmin(1)
        c = pts[np.arange(len(pts)), k]
        r = np.abs(actions[:, :2] - c).max(1)
        er = np.abs(actions[:, 2:] - c).max(1)
        push = np.abs(actions[:, 2:] - actions[:, :2]).max(1)
        del end
        return cls(n_objects, float(np.quantile(r, quantile)), float(np.quantile(er, quantile)),
                   float(np.quantile(push, quantile)), action_low=0.0, action_high=workspace)

    def for_objects(self, n_objects: int) -> "SortingRegion":
        """The same region for another number of objects."""
        return SortingRegion(n_objects, self.radius, self.end_radius, self.max_push, self.action_low,
                             self.action_high)

    def describe(self) -> dict:
        """JSON-able parameters."""
        return {"kind": "sorting (push at one of the objects)", "n_objects": self.n_objects,
                "radius": self.radius.tolist(), "end_radius": self.end_radius.tolist(),
                "max_push": None if self.max_push is None else self.max_push.tolist()}

    # ---------------------------------------------------------------- numpy / torch
    def centers(self, states):
        """Object positions ``(..., N, 2)`` of states ``(..., 2N)``."""
        return states.reshape(*states.shape[:-1], self.n_objects, 2)

    def _project_each(self, states, actions):
        """Per object: the action clipped into that object's box, ``(..., N, 4)``."""
        torch_in = isinstance(actions, torch.Tensor)
        if torch_in:
            clip = torch.clamp
            T = lambda x: torch.as_tensor(x, dtype=actions.dtype)  # noqa: E731
        else:
            clip = np.clip
            T = np.asarray  # noqa: E731
            actions = np.asarray(actions, float)
        c = self.centers(states)                                   # (..., N, 2)
        a = actions[..., None, :]                                  # (..., 1, 4)
        st = clip(a[..., :2], c - T(self.radius), c + T(self.radius))
        st = clip(st, T(self.action_low[:2]), T(self.action_high[:2]))
        en = a[..., 2:]
        if self.max_push is not None:
            en = clip(en, st - T(self.max_push), st + T(self.max_push))
        en = clip(en, c - T(self.end_radius), c + T(self.end_radius))
        en = clip(en, T(self.action_low[2:]), T(self.action_high[2:]))
        cat = torch.cat if torch_in else np.concatenate
        return cat([st, en], -1), a

    def project(self, states, actions):
        """Actions ``(..., 4)`` moved into the region of states ``(..., 2N)`` (numpy or torch):
        into the box of the object whose box is nearest (the Euclidean projection onto the union
        when the per-box clip is the exact projection, i.e. without ``max_push``; with it, a close
        feasible point)."""
        proj, a = self._project_each(states, actions)
        d = ((proj - a) ** 2).sum(-1)                               # (..., N)
        if isinstance(proj, torch.Tensor):
            k = d.argmin(-1)
            return torch.gather(proj, -2, k[..., None, None].expand(*k.shape, 1, 4)).squeeze(-2)
        k = d.argmin(-1)
        return np.take_along_axis(proj, k[..., None, None], axis=-2)[..., 0, :]

    def violation(self, states, actions) -> np.ndarray:
        """How far actions ``(..., 4)`` lie outside the region (0 inside): the smallest over the
        objects of the largest per-coordinate excess."""
        a = np.asarray(actions, float)[..., None, :]
        c = self.centers(np.asarray(states, float))
        v = np.maximum(np.abs(a[..., :2] - c) - self.radius, 0.0).max(-1)
        v = np.maximum(v, np.maximum(np.abs(a[..., 2:] - c) - self.end_radius, 0.0).max(-1))
        if self.max_push is not None:
            v = np.maximum(v, np.maximum(np.abs(a[..., 2:] - a[..., :2]) - self.max_push, 0.0).max(-1))
        return v.min(-1)

    def action_box(self, state):
        """``(lo, hi)`` per action dimension holding every action of the region at ``state``."""
        c = self.centers(np.asarray(state, float).reshape(-1))
        lo, hi = self.action_low.copy(), self.action_high.copy()
        reach = self.end_radius if self.max_push is None else np.minimum(self.end_radius, self.radius + self.max_push)
        lo[:2] = np.maximum(lo[:2], (c - self.radius).min(0))
        hi[:2] = np.minimum(hi[:2], (c + self.radius).max(0))
        lo[2:] = np.maximum(lo[2:], (c - reach).min(0))
        hi[2:] = np.minimum(hi[2:], (c + reach).max(0))
        return lo, hi

    def project_plan(self, model, states, actions, plan) -> np.ndarray:
        """``plan (H, 4)`` projected step by step along its own predicted trajectory."""
        from nn2mip.control.region import ProjectedModel

        pred = predict(ProjectedModel(model, self, len(states)), states, actions, plan)
        return self.project(pred[:-1], np.asarray(plan, float))

    # ---------------------------------------------------------------- MIP
    def add_to_mip(self, model, states, actions) -> int:
        """The region as big-M rows on python-mip ``model``: per step ``t`` binaries
        ``z[t, k]`` with ``sum_k z[t, k] = 1``; object ``k``'s box rows hold when ``z[t, k] = 1``.
        ``M`` per row is the largest the row's left side can be over the variables' bounds.
        Returns the number of rows added."""
        from mip import BINARY, xsum

        rows = 0
        H, N = actions.shape[0], self.n_objects
        self.selectors = []
        for t in range(H):
            z = [model.add_var(var_type=BINARY, name=f"push_obj_{t}_{k}") for k in range(N)]
            self.selectors.append(z)
            model += xsum(z) == 1
            rows += 1
            for k in range(N):
                for j in range(2):
                    c = states[t, 2 * k + j]
                    s, e = actions[t, j], actions[t, 2 + j]
                    for expr, lim in ((s - c, self.radius[j]), (c - s, self.radius[j]),
                                      (e - c, self.end_radius[j]), (c - e, self.end_radius[j])):
                        M = max(_upper(expr) - lim, 0.0)
                        model += expr <= lim + M * (1 - z[k])
                        rows += 1
            if self.max_push is not None:
                for j in range(2):
                    model += actions[t, 2 + j] - actions[t, j] <= float(self.max_push[j])
                    model += actions[t, j] - actions[t, 2 + j] <= float(self.max_push[j])
                    rows += 2
        return rows


def _upper(expr) -> float:
    """An upper bound of a python-mip linear expression over its variables' bounds."""
    total = float(expr.const)
    for v, a in expr.expr.items():
        total += a * (v.ub if a > 0 else v.lb)
    return total


def sorting_mip_planner(model, **kwargs):
    """``region_checked_mip_class()(model, **kwargs)``: the sorting MIP planner from picklable
    arguments, a module-level factory that :class:`~nn2mip.control.isolated.IsolatedPlanner`
    can send to its worker process (the class itself is made inside a function and so cannot
    be pickled)."""
    return region_checked_mip_class()(model, **kwargs)


def region_checked_mip_class():
    """:class:`~nn2mip.control.mip.MIPPlanner` whose warm-start check tests action ``t`` against
    state ``t`` (0..H-1).

    ``MIPPlanner._satisfies_constraints`` (as of this writing) tests the actions against the
    predicted states 1..H-1 instead, which is off by one and, at horizon 1, an empty array that
    raises; every MIP step with an action region then fails. Until that is fixed there, the
    sorting experiment builds its MIP planner from this subclass (with the fix in place — the
    region tested against ``predict(...)[:-1]`` — the subclass changes nothing and can go).
    """
    from nn2mip.control.mip import MIPPlanner

    class RegionCheckedMIP(MIPPlanner):
        def _satisfies_constraints(self, states, actions, plan, goal, tol: float = 1e-6) -> bool:
            if self.action_region is None:
                return super()._satisfies_constraints(states, actions, plan, goal, tol)
            full = predict(self.model, states, actions, plan)
            if float(np.max(self.action_region.violation(full[:-1], plan))) > 1e-6 * (
                    1 + float(np.max(self.action_high - self.action_low))):
                return False
            region, self.action_region = self.action_region, None
            try:  # the state bounds, trust region and goal rows, as the parent checks them
                return super()._satisfies_constraints(states, actions, plan, goal, tol)
            finally:
                self.action_region = region

    return RegionCheckedMIP
