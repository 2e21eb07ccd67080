"""The planning cost, in one place: the torch version used by the samplers to score
rollouts and the MIP version written on a python-mip model, with the same meaning.

``cost = sum_{t=1..H} w_t * d(y_t, goal) + terminal_weight * d(y_H, goal)`` where ``d`` is

* ``"l1"``: ``sum_i |y_i - g_i|`` (exact in the MIP, one auxiliary variable per entry);
* ``"linf"``: ``max_i |y_i - g_i|`` (exact, one auxiliary variable per step);
* ``"l2sq"``: ``sum_i (y_i - g_i)^2``; the MIP uses tangent planes at ``breakpoints``
  evenly spaced points, an outer approximation (a lower bound, exact at the breakpoints).

``y_0`` (the current state) is not charged: no action changes it.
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

    def torch(self, states: torch.Tensor, goal) -> torch.Tensor:
        """Cost of predicted ``states (B, H+1, S)`` (``states[:, 0]`` is the current state) -> ``(B,)``."""
        horizon = states.shape[1] - 1
        g = torch.as_tensor(np.asarray(goal, float), dtype=states.dtype)
        w = torch.as_tensor(self.weights(horizon), dtype=states.dtype)
        return (self.distance(states[:, 1:] - g) * w).sum(-1)

    def numpy(self, states, goal) -> float:
        """Cost of one state trajectory ``(H+1, S)``."""
        t = torch.as_tensor(np.asarray(states, float)[None], dtype=torch.float64)
        return float(self.torch(t, goal)[0])

    # ---- MIP --------------------------------------------------------------------------
    def add_to_mip(self, model, states, goal_vars, diff_bounds=None):
        """Write this cost on ``model`` (a ``mip.Model``) as a linear objective.

        ``states``: ``(H+1, S)`` array of mip variables/expressions; ``goal_vars``: ``S``
        variables whose bounds hold the goal (so a new goal only moves those bounds);
        ``diff_bounds``: ``(lo, hi)`` of ``y - g`` per entry, needed for ``l2sq``'s
        breakpoints. Returns the objective expression (already set as minimised).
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
        obj = mip.xsum(terms)
        model.objective = mip.minimize(obj)
        return obj
