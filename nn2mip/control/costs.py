"""The planning cost, in one place: the torch version used by the samplers to score
rollouts and the MIP version written on a python-mip model, with the same meaning.

``cost = sum_{t=1..H} w_t * d(y_t, goal) + terminal_weight * d(y_H, goal)`` where ``d`` is

* ``"l1"``: ``sum_i |y_i - g_i|`` (exact in the MIP, one auxiliary variable per entry);
* ``"linf"``: ``max_i |y_i - g_i|`` (exact, one auxiliary variable per step);
* ``"l2sq"``: ``sum_i (y_i - g_i)^2``; the MIP uses tangent planes at ``breakpoints``
  evenly spaced points, an outer approximation (a lower bound, exact at the breakpoints).

``y_0`` (the current state) is not charged: no action changes it.

Optionally an action term ``action_weight * sum_t sum_(i,j) |u_t[i] - u_t[j]|`` over
``action_diff`` pairs (for pushing ``((2, 0), (3, 1))``: the L1 length of each push, so a
planner prefers short pushes, where the data are dense), or ``sum_t sum_i |u_t[i]|`` when
``action_diff`` is None. It needs the actions: ``torch(states, goal, actions)`` and
``add_to_mip(..., actions=...)``; a caller that passes none gets an error, never a cost
silently without its action term.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

NORMS = ("l1", "linf", "l2sq")


@dataclass
class Cost:
    """State-to-goal cost: ``norm``, per-step weights (scalar or length H), terminal weight."""

    norm: str = "l1"
    step_weights: object = 1.0
    terminal_weight: float = 0.0
    breakpoints: int = 17  # tangent planes per entry for l2sq in the MIP
    action_weight: float = 0.0
    action_diff: tuple | None = None  # pairs (i, j): charge |u[i] - u[j]|; None: |u[i]| for every i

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
        g = torch.as_tensor(np.asarray(goal, float), dtype=states.dtype)
        w = torch.as_tensor(self.weights(horizon), dtype=states.dtype)
        out = (self.distance(states[:, 1:] - g) * w).sum(-1)
        if self.action_weight:
            if actions is None:
                raise ValueError(f"this Cost has action_weight={self.action_weight:g} but its caller passed no "
                                 "actions (Cost.torch(states, goal, actions)); pass them, or set action_weight=0")
            out = out + self.action_weight * self._action_terms(torch.as_tensor(actions, dtype=states.dtype))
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
    def add_to_mip(self, model, states, goal_vars, diff_bounds=None, actions=None):
        """Write this cost on ``model`` (a ``mip.Model``) as a linear objective.

        ``states``: ``(H+1, S)`` array of mip variables/expressions; ``goal_vars``: ``S``
        variables whose bounds hold the goal (so a new goal only moves those bounds);
        ``diff_bounds``: ``(lo, hi)`` of ``y - g`` per entry, needed for ``l2sq``'s
        breakpoints; ``actions``: ``(H, A)`` variables, needed when ``action_weight`` is set.
        Returns the objective expression (already set as minimised).
        """
        import mip

        horizon, s = states.shape[0] - 1, states.shape[1]
        w = self.weights(horizon)
        terms = []
        for t in range(1, horizon + 1):
            if w[t - 1] == 0:
                continue
            diffs = [states[t, i] - goal_vars[i] for i in range(s)]
            if self.norm == "l1":
                e = [model.add_var(lb=0.0, name=f"cost_abs_{t}_{i}") for i in range(s)]
                for i in range(s):
                    model += e[i] >= diffs[i]
                    model += e[i] >= -diffs[i]
                terms += [w[t - 1] * ei for ei in e]
            elif self.norm == "linf":
                z = model.add_var(lb=0.0, name=f"cost_max_{t}")
                for i in range(s):
                    model += z >= diffs[i]
                    model += z >= -diffs[i]
                terms.append(w[t - 1] * z)
            else:
                if diff_bounds is None:
                    raise ValueError("l2sq in a MIP needs diff_bounds (the range of y - goal) to place "
                                     "its tangent planes")
                lo, hi = (np.broadcast_to(np.asarray(b, float), (s,)) for b in diff_bounds)
                for i in range(s):
                    q = model.add_var(lb=0.0, name=f"cost_sq_{t}_{i}")
                    for a in np.linspace(lo[i], hi[i], self.breakpoints):
                        # d^2 >= 2 a d - a^2: the tangent of d^2 at a
                        model += q >= 2.0 * a * diffs[i] - a * a
                    terms.append(w[t - 1] * q)
        if self.action_weight:
            if actions is None:
                raise ValueError(f"this Cost has action_weight={self.action_weight:g} but the MIP caller passed no "
                                 "action variables (add_to_mip(..., actions=prog.actions)); pass them, or set "
                                 "action_weight=0")
            pairs = (self.action_diff if self.action_diff is not None
                     else [(i, None) for i in range(actions.shape[1])])
            for t in range(actions.shape[0]):
                for k, (i, j) in enumerate(pairs):
                    d = actions[t, i] - (actions[t, j] if j is not None else 0.0)
                    e = model.add_var(lb=0.0, name=f"cost_act_{t}_{k}")
                    model += e >= d
                    model += e >= -d
                    terms.append(self.action_weight * e)
        obj = mip.xsum(terms)
        model.objective = mip.minimize(obj)
        return obj
