"""Obstacles as state constraints: points of the object kept outside convex polygons.

:class:`ObstacleConstraint` says "each of these points of the predicted state lies outside
every obstacle, grown by ``margin``", the points being linear maps of the state (``M_j @ y``:
keypoints, or points between them such as
:meth:`~nn2mip.envs.push_t_obstacles.PushTObstaclesEnv.body_point_maps`). A convex obstacle
is ``{p : n_k . p <= c_k}`` (outward unit normals ``n_k``), so a point is outside the grown
obstacle iff it lies beyond at least one face: ``n_k . p >= c_k + margin`` for some ``k``.

* **MIP (exact)**: per predicted step ``t = 1..H``, point and obstacle, one binary ``z_k`` per
  face with ``sum_k z_k >= 1`` and ``n_k . M_j y_t >= c_k + margin - M_k (1 - z_k)``, big-M
  ``M_k`` from the step's state bounds (``Program.state_bounds_per_step``, re-tightened from each
  initial state). A face the bounds put out of reach gets no binary; an obstacle the bounds
  already keep clear (some face holds over the whole box) gets no row; a pair with one face in
  reach gets a plain row. Written by :class:`~nn2mip.control.mip.MIPPlanner` when the cost holds
  the constraint (``Cost(constraints=(obstacle,))``).
* **Samplers and GD (a penalty)**: ``weight * sum_t sum_j sum_o depth``, the depth of a point
  in the grown obstacle being ``max(0, min_k (c_k + margin - n_k . p))`` — zero outside,
  positive inside, the distance to the nearest face (:meth:`ObstacleConstraint.penalty`, added
  to :meth:`Cost.torch <nn2mip.control.costs.Cost.torch>`).

Optionally ``action_points`` (maps of the action ``u_t``, e.g. points along the pusher's path
from the push start to its end, ``PushTObstaclesEnv.pusher_point_maps``) stay ``action_margin``
outside too (the pusher's radius plus a margin): the same disjunctions for ``t = 0..H-1``, big-M
from the action box, and the same penalty.

Optionally ``max_step`` (per state entry): the predicted state moves at most that far per step,
``|y_t - y_{t-1}| <= max_step`` (rows in the MIP, the excess in the penalty and the violation):
a trust region of the model (e.g. the data's 99 % quantile of a push's keypoint motion) that
also tightens the big-M, the box of step ``t`` shrinking to ``y_0 +- t max_step``.

``y_0`` (the observed state) is not constrained: no action changes it. A point that ``y_0``
already puts inside a grown obstacle (after a contact, or a model error near a face) would make
the MIP infeasible at once; with ``from_start=True`` (default) the rule is "no point deeper
than at ``y_0``" — depth 0, the plain rule, for every point that starts clear: per point and
obstacle the margin is lowered by its depth at ``y_0`` (read from the program's step-0 bounds,
which hold the fixed initial state). The penalty and :meth:`ObstacleConstraint.violation`
measure the same excess depth.
"""

from __future__ import annotations

import mip
import numpy as np
import torch

from nn2mip.envs.push_t_obstacles import convex_faces
from nn2mip.errors import MissingBoundsError, ShapeError


class ObstacleConstraint:
    """Points ``maps @ y`` (and ``action_maps @ u``) outside convex ``polygons`` grown by a
    margin; see the module doc.

    Args:
        polygons: convex polygons, each ``(K, 2)`` vertices (either orientation).
        points: maps ``(k, 2, S)`` (point ``j`` of state ``y`` is ``points[j] @ y``), or a list of
            index pairs ``(ix, iy)`` of the state (keypoint coordinates), then ``state_dim`` is needed.
        margin: how far the points must stay from the obstacles' faces (the obstacles grown by it,
            corners squared).
        weight: the penalty per unit of depth for planners that cannot take a hard constraint.
        from_start: a point inside at ``y_0`` may stay as deep, not deeper (see the module doc).
        action_points: maps ``(k, 2, A)`` of points of each action (None: the actions are free).
        action_margin: their margin (default ``margin``).
        max_step: the largest move per step of each state entry (scalar or ``(S,)``; None: no bound).
    """

    def __init__(self, polygons, points, margin: float = 0.0, weight: float = 1.0, state_dim: int | None = None,
                 from_start: bool = True, action_points=None, action_margin: float | None = None, max_step=None):
        self.from_start = bool(from_start)
        self.set_polygons(polygons)
        self.maps = _maps(points, state_dim, "points")
        self.action_maps = None if action_points is None else _maps(action_points, None, "action_points")
        self.margin = float(margin)
        self.action_margin = self.margin if action_margin is None else float(action_margin)
        self.weight = float(weight)
        self.max_step = None if max_step is None else np.broadcast_to(np.asarray(max_step, float),
                                                                       (self.state_dim,)).copy()
        if self.max_step is not None and np.any(self.max_step <= 0):
            raise ShapeError(f"max_step must be positive; got {max_step}")
        if self.weight < 0 or self.margin < 0 or self.action_margin < 0:
            raise ShapeError(f"margins and weight must be non-negative; got margin={margin}, "
                             f"action_margin={action_margin}, weight={weight}")

    def set_polygons(self, polygons) -> None:
        """Replace the obstacles (a new scene): planners holding this constraint see the new ones
        at their next plan (the MIP rewrites its rows at every re-tightening rebuild)."""
        polys = [np.asarray(p, float) for p in polygons]
        if not polys:
            raise ShapeError("ObstacleConstraint needs at least one polygon")
        self.faces = [convex_faces(p) for p in polys]
        self.polygons = polys

    @property
    def state_dim(self) -> int:
        return self.maps.shape[2]

    def describe(self) -> dict:
        """JSON-able parameters."""
        return {"polygons": [p.tolist() for p in self.polygons], "points": len(self.maps),
                "max_step": None if self.max_step is None else self.max_step.tolist(),
                "action_points": 0 if self.action_maps is None else len(self.action_maps),
                "margin": self.margin, "action_margin": self.action_margin, "weight": self.weight,
                "from_start": self.from_start}

    # ---- depth (torch or numpy) ---------------------------------------------------------
    def depths(self, states, maps=None, margin=None):
        """Depth ``(..., obstacles, points)`` of every point ``maps @ x`` of ``x (..., n)`` (default:
        the state points of states) in every grown obstacle (0 outside); torch in, torch out
        (differentiable), else numpy."""
        maps = self.maps if maps is None else maps
        margin = self.margin if margin is None else margin
        is_t = isinstance(states, torch.Tensor)
        if is_t:
            T = lambda x: torch.as_tensor(x, dtype=states.dtype)  # noqa: E731
            pts = torch.einsum("...s,jds->...jd", states, T(maps))
        else:
            pts = np.einsum("...s,jds->...jd", np.asarray(states, float), maps)
        out = []
        for n, c in self.faces:
            if is_t:
                slack = T(c + margin) - pts @ T(n).T  # (..., k, K): > 0 on the inner side of face K
                out.append(torch.clamp(slack.amin(-1), min=0.0))
            else:
                out.append(np.maximum((c + margin - pts @ n.T).min(-1), 0.0))
        return torch.stack(out, dim=-2) if is_t else np.stack(out, axis=-2)

    def excess(self, trajectory):
        """Depth ``(..., H, obstacles, points)`` of states ``1..H`` of ``trajectory (..., H+1, S)``
        beyond each point's depth at ``y_0`` (``from_start``; else the plain depth); 0 where
        the constraint holds. Torch (differentiable) or numpy."""
        d = self.depths(trajectory[..., 1:, :])
        if not self.from_start:
            return d
        d0 = self.depths(trajectory[..., :1, :])
        return torch.clamp(d - d0, min=0.0) if isinstance(d, torch.Tensor) else np.maximum(d - d0, 0.0)

    def step_excess(self, trajectory):
        """How far each move ``|y_t - y_{t-1}|`` of ``trajectory (..., H+1, S)`` exceeds ``max_step``
        ``(..., H, S)`` (0 within; None without ``max_step``)."""
        if self.max_step is None:
            return None
        move = trajectory[..., 1:, :] - trajectory[..., :-1, :]
        if isinstance(move, torch.Tensor):
            return torch.clamp(move.abs() - torch.as_tensor(self.max_step, dtype=move.dtype), min=0.0)
        return np.maximum(np.abs(move) - self.max_step, 0.0)

    def action_depths(self, actions):
        """Depth ``(..., H, obstacles, points)`` of the action points of ``actions (..., H, A)``."""
        return self.depths(actions, self.action_maps, self.action_margin)

    def _need_actions(self, actions):
        if self.action_maps is not None and actions is None:
            raise ShapeError("this obstacle constraint has action points: pass the actions too")
        return self.action_maps is not None

    def penalty(self, states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """``weight *`` the summed :meth:`excess` depth of predicted states ``(B, H+1, S)`` (plus the
        action points' depth of ``actions (B, H, A)``) -> ``(B,)``."""
        out = self.excess(states).sum((-1, -2, -3))
        if self.max_step is not None:
            out = out + self.step_excess(states).sum((-1, -2))
        if self._need_actions(actions):
            out = out + self.action_depths(torch.as_tensor(actions, dtype=states.dtype)).sum((-1, -2, -3))
        return self.weight * out

    def violation(self, trajectory, actions=None) -> np.ndarray:
        """The largest :meth:`excess` depth of ``trajectory (..., H+1, S)`` and of the action points
        of ``actions (..., H, A)`` (numpy; 0: the plan keeps every point clear, or no deeper than
        at ``y_0``)."""
        v = np.asarray(self.excess(np.asarray(trajectory, float))).max((-1, -2, -3))
        if self.max_step is not None:
            v = np.maximum(v, self.step_excess(np.asarray(trajectory, float)).max((-1, -2)))
        if self._need_actions(actions):
            v = np.maximum(v, np.asarray(self.action_depths(np.asarray(actions, float))).max((-1, -2, -3)))
        return v

    # ---- the MIP ----------------------------------------------------------------------
    def add_to_mip(self, model, states, state_bounds, actions=None, action_bounds=None) -> dict:
        """Write the disjunctions on ``model`` for states ``1..H`` of ``states (H+1, S)``
        (variables or expressions), big-M from ``state_bounds = (lo, hi)``, each ``(H+1, S)``
        (or ``(S,)`` for every step; with ``from_start`` a step-0 box of one point is the fixed
        initial state whose depths lower the margins); with action points also for ``actions
        (H, A)``, big-M from ``action_bounds = (lo, hi)`` (``(A,)`` or ``(H, A)``). Returns counts:
        ``binaries``, ``rows``, ``clear`` (pairs the bounds keep outside: no row), ``single`` (one
        face in reach: a plain row), ``infeasible`` (no face in reach: the bounds put the point inside)."""
        states = np.asarray(states, dtype=object)
        if state_bounds is None:
            raise MissingBoundsError("obstacle constraints need state bounds for their big-M (the program's "
                                     "state_bounds_per_step)")
        H1, S = states.shape
        if S != self.state_dim:
            raise ShapeError(f"obstacle points map {self.state_dim} state entries, the program has {S}")
        lo = np.broadcast_to(np.asarray(state_bounds[0], float), (H1, S))
        hi = np.broadcast_to(np.asarray(state_bounds[1], float), (H1, S))
        if not (np.all(np.isfinite(lo[1:])) and np.all(np.isfinite(hi[1:]))):
            raise MissingBoundsError("obstacle constraints need finite state bounds for their big-M")
        counts = {"binaries": 0, "rows": 0, "clear": 0, "single": 0, "infeasible": 0}
        d0 = np.zeros((len(self.faces), len(self.maps)))
        fixed = np.allclose(lo[0], hi[0])
        if self.from_start and fixed:  # a fixed initial state: its points' depths
            d0 = self.depths(lo[0])
        if self.max_step is not None:
            for t in range(1, H1):
                for i in range(S):
                    model.add_constr(states[t, i] - states[t - 1, i] <= float(self.max_step[i]), name=f"move_t{t}_{i}_hi")
                    model.add_constr(states[t - 1, i] - states[t, i] <= float(self.max_step[i]), name=f"move_t{t}_{i}_lo")
            counts["rows"] += 2 * S * (H1 - 1)
            # the box each step can reach: tighter big-M (valid because of the rows just written)
            reach = np.arange(H1)[:, None] * self.max_step
            lo = np.maximum(lo, lo[0] - reach)
            hi = np.minimum(hi, hi[0] + reach)
        for t in range(1, H1):
            self._write(model, states[t], lo[t], hi[t], self.maps, self.margin - d0, f"t{t}", counts)
        if self._need_actions(actions):
            actions = np.asarray(actions, dtype=object)
            H, A = actions.shape
            if action_bounds is None:
                raise MissingBoundsError("obstacle constraints with action points need action bounds for their big-M")
            alo = np.broadcast_to(np.asarray(action_bounds[0], float), (H, A))
            ahi = np.broadcast_to(np.asarray(action_bounds[1], float), (H, A))
            margins = np.full((len(self.faces), len(self.action_maps)), self.action_margin)
            for t in range(H):
                self._write(model, actions[t], alo[t], ahi[t], self.action_maps, margins, f"u{t}", counts)
        return counts

    def _write(self, model, x, lo, hi, maps, margins, tag0: str, counts: dict) -> None:
        """Rows "point ``maps[j] @ x`` beyond some face of obstacle ``o`` by ``margins[o, j]``" for
        one vector ``x`` of variables in the box ``[lo, hi]``."""
        n_x = len(x)
        for j, M in enumerate(maps):
            for o, (n, c) in enumerate(self.faces):
                A = n @ M  # (K, n_x): face k's row is A[k] . x >= c_k + margin
                target = c + margins[o, j]
                low = np.where(A > 0, A * lo, A * hi).sum(1)
                high = np.where(A > 0, A * hi, A * lo).sum(1)
                if np.any(low >= target):
                    counts["clear"] += 1
                    continue
                reach = np.flatnonzero(high >= target)
                exprs = [mip.xsum(float(A[k, i]) * x[i] for i in range(n_x) if A[k, i] != 0.0) for k in reach]
                tag = f"obst{o}_{tag0}_p{j}"
                if len(reach) == 0:
                    counts["infeasible"] += 1
                    z = model.add_var(name=f"{tag}_none", lb=0.0, ub=0.0)
                    model.add_constr(z >= 1.0, name=f"{tag}_inside")  # the bounds leave no way out
                    counts["rows"] += 1
                elif len(reach) == 1:
                    counts["single"] += 1
                    model.add_constr(exprs[0] >= float(target[reach[0]]), name=f"{tag}_f{reach[0]}")
                    counts["rows"] += 1
                else:
                    zs = [model.add_var(name=f"{tag}_z{k}", var_type=mip.BINARY) for k in reach]
                    model.add_constr(mip.xsum(zs) >= 1.0, name=f"{tag}_any")
                    for e, z, k in zip(exprs, zs, reach):
                        big = float(target[k] - low[k])  # > 0: the face fails somewhere in the box
                        model.add_constr(e - big * z >= float(low[k]), name=f"{tag}_f{k}")
                    counts["binaries"] += len(zs)
                    counts["rows"] += len(zs) + 1


def _maps(points, dim, what: str) -> np.ndarray:
    """Point maps ``(k, 2, dim)`` from maps or from index pairs ``(ix, iy)`` (then ``dim`` is needed)."""
    pts = np.asarray(points)
    if pts.ndim == 2 and pts.shape[1] == 2 and np.issubdtype(pts.dtype, np.integer):
        if dim is None:
            raise ShapeError(f"{what} given as index pairs need state_dim= (the length of the state)")
        maps = np.zeros((len(pts), 2, int(dim)))
        for j, (ix, iy) in enumerate(pts):
            maps[j, 0, ix], maps[j, 1, iy] = 1.0, 1.0
        pts = maps
    pts = np.asarray(pts, float)
    if pts.ndim != 3 or pts.shape[1] != 2:
        raise ShapeError(f"{what} must be maps of shape (k, 2, n) or index pairs (k, 2); got {pts.shape}")
    return pts
