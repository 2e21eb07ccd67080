"""The planning cost, in one place: the torch version used by the samplers to score
rollouts and the MIP version written on a python-mip model, with the same meaning.

``cost = sum_{t=1..H} w_t * d(y_t, goal) + terminal_weight * d(y_H, goal)`` where ``d`` is

* ``"l1"``: ``sum_i |y_i - g_i|`` (exact in the MIP, one auxiliary variable per entry);
* ``"linf"``: ``max_i |y_i - g_i|`` (exact, one auxiliary variable per step);
* ``"l2sq"``: ``sum_i (y_i - g_i)^2``; the MIP uses tangent planes at ``breakpoints``
  evenly spaced points, an outer approximation (a lower bound, exact at the breakpoints).

The MIP rows are written by :mod:`nn2mip.program.costs`, the same rows ``Program.minimize_distance``
writes (the two differ only in how their arguments spell the weights: here ``step_weights``
has H entries and ``terminal_weight`` adds to the last one, see :meth:`Cost.weights`).

``y_0`` (the current state) is not charged: no action changes it.

Optionally an action term ``action_weight * sum_t sum_(i,j) |u_t[i] - u_t[j]|`` over
``action_diff`` pairs (for pushing ``((2, 0), (3, 1))``: the L1 length of each push, so a
planner prefers short pushes, where the data are dense), or ``sum_t sum_i |u_t[i]|`` when
``action_diff`` is None. It needs the actions: ``torch(states, goal, actions)`` and
``add_to_mip(..., actions=...)``; a caller that passes none gets an error, never a cost
silently without its action term.

Optionally state ``constraints`` (e.g. :class:`~nn2mip.control.obstacles.ObstacleConstraint`:
points of the object outside obstacles): hard in the MIP (``add_to_mip`` writes their rows,
given the program's per-step ``state_bounds`` for big-M), a penalty ``constraint.penalty(states)``
(its weight times the violation, zero where the constraint holds) in the torch cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import mip
import numpy as np
import torch

from nn2mip.program import costs
from nn2mip.program.costs import DEFAULT_BREAKPOINTS, NORMS


@dataclass
class Cost:
    """State-to-goal cost: ``norm``, per-step weights (scalar or length H), terminal weight."""

    norm: str = "l1"
    step_weights: object = 1.0
    terminal_weight: float = 0.0
    breakpoints: int = DEFAULT_BREAKPOINTS  # tangent planes per entry for l2sq in the MIP
    action_weight: float = 0.0
    action_diff: tuple | None = None  # pairs (i, j): charge |u[i] - u[j]|; None: |u[i]| for every i
    constraints: tuple = ()  # state constraints: rows in the MIP, penalties in the torch cost

    def __post_init__(self):
        if self.norm not in NORMS:
            raise ValueError(f"unknown norm {self.norm!r}; choose one of {', '.join(NORMS)}")

    def weights(self, horizon: int) -> np.ndarray:
        """Per-step weights of states 1..H, terminal weight added on the last."""
        w = np.broadcast_to(np.asarray(self.step_weights, float), (horizon,)).astype(float).copy()
        if w.shape != (horizon,):
            raise ValueError(f"step_weights must be a scalar or have {horizon} entries")
        w[-1] += float(self.terminal_weight)
        return w

    # ---- torch (samplers) -------------------------------------------------------------
    def distance(self, diff: torch.Tensor) -> torch.Tensor:
        """``d`` over the last axis of ``diff = y - goal``."""
        if self.norm == "l1":
            return diff.abs().sum(-1)
        if self.norm == "linf":
            return diff.abs().amax(-1)
        return (diff * diff).sum(-1)

    def torch(self, states: torch.Tensor, goal, actions: torch.Tensor | None = None) -> torch.Tensor:
        """Cost of predicted ``states (B, H+1, S)`` (``states[:, 0]`` is the current state) -> ``(B,)``;
        ``actions (B, H, A)`` are needed when ``action_weight`` is set."""
        horizon = states.shape[1] - 1
        g = torch.as_tensor(np.asarray(goal, float), dtype=states.dtype, device=states.device)
        w = torch.as_tensor(self.weights(horizon), dtype=states.dtype, device=states.device)
        out = (self.distance(states[:, 1:] - g) * w).sum(-1)
        if self.action_weight:
            if actions is None:
                raise ValueError(f"this Cost has action_weight={self.action_weight:g} but its caller passed no "
                                 "actions (Cost.torch(states, goal, actions)); pass them, or set action_weight=0")
            out = out + self.action_weight * self._action_terms(torch.as_tensor(actions, dtype=states.dtype))
        for con in self.constraints:
            out = out + con.penalty(states, None if actions is None else torch.as_tensor(actions, dtype=states.dtype))
        return out

    def _action_terms(self, actions: torch.Tensor) -> torch.Tensor:
        """``sum_t sum |u_t[i] - u_t[j]|`` (or ``sum |u_t[i]|``) of ``actions (B, H, A)`` -> ``(B,)``."""
        if self.action_diff is None:
            return actions.abs().sum((-1, -2))
        i, j = (list(x) for x in zip(*self.action_diff))
        return (actions[..., i] - actions[..., j]).abs().sum((-1, -2))

    def numpy(self, states, goal, actions=None) -> float:
        """Cost of one state trajectory ``(H+1, S)`` (and its actions ``(H, A)``)."""
        t = torch.as_tensor(np.asarray(states, float)[None], dtype=torch.float64)
        a = None if actions is None else torch.as_tensor(np.asarray(actions, float)[None], dtype=torch.float64)
        return float(self.torch(t, goal, a)[0])

    # ---- MIP --------------------------------------------------------------------------
    def add_to_mip(self, model, states, goal_vars, diff_bounds=None, actions=None, state_bounds=None,
                   action_bounds=None):
        """Write this cost on ``model`` (a ``mip.Model``) as a linear objective, with the
        compiler's cost model (:mod:`nn2mip.program.costs`, the rows ``Program.minimize_distance`` writes).

        ``states``: ``(H+1, S)`` array of mip variables/expressions; ``goal_vars``: ``S``
        variables whose bounds hold the goal (so a new goal only moves those bounds);
        ``diff_bounds``: ``(lo, hi)`` of ``y - g`` per entry, needed for ``l2sq``'s
        breakpoints; ``actions``: ``(H, A)`` variables, needed when ``action_weight`` is set;
        ``state_bounds``: ``(lo, hi)`` of the states per step ``(H+1, S)``, needed by
        ``constraints`` (their rows' big-M; ``self.last_constraint_counts`` records what they wrote),
        as ``action_bounds`` for constraints on the actions.
        Returns the objective expression (already set as minimised).
        """
        states = np.asarray(states, dtype=object)
        horizon = states.shape[0] - 1
        obj, _info = costs.add_cost(model, states[1:], np.asarray(goal_vars, dtype=object), self.norm,
                                       step_weights=self.weights(horizon), breakpoints=self.breakpoints,
                                       diff_bounds=diff_bounds)
        if self.action_weight:
            if actions is None:
                raise ValueError(f"this Cost has action_weight={self.action_weight:g} but the MIP caller passed no "
                                 "action variables (add_to_mip(..., actions=prog.actions)); pass them, or set "
                                 "action_weight=0")
            actions = np.asarray(actions, dtype=object)
            terms = actions
            if self.action_diff is not None:
                terms = np.empty((actions.shape[0], len(self.action_diff)), dtype=object)
                for t, k in np.ndindex(terms.shape):
                    i, j = self.action_diff[k]
                    terms[t, k] = actions[t, i] - actions[t, j]
            act, _ = costs.l1_cost(model, terms, np.zeros(terms.shape[1]), step_weights=self.action_weight,
                                   prefix="cost_action_")
            obj = obj + act
        if self.constraints:
            self.last_constraint_counts = [con.add_to_mip(model, states, state_bounds, actions, action_bounds)
                                           for con in self.constraints]
        model.objective = mip.minimize(obj)
        return obj
