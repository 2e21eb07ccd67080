"""Gradient descent on action sequences (Adam, parallel restarts), vectorised in torch.

Each plan optimises ``restarts`` sequences at once: one from the shifted previous plan
(when there is one), the others uniform at random in the action box. Actions are kept
in the box by projection (clamping after each Adam step). ``steps`` Adam steps, or as
many as fit in ``time_budget`` seconds (at least one). The answer is the best sequence
seen.

Discrete actions: GD optimises the continuous relaxation on ``[min value, max value]``
and rounds each action to the nearest allowed value; rounded sequences are re-scored
and the best rounded one is returned (rounding can lose optimality; it is the usual
relax-and-round baseline). Defaults: 8 restarts, 50 steps, lr 0.05 of the box width.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from nn2mip.control.base import Planner
from nn2mip.control.rollout import model_dtype, rollout


class GradientDescent(Planner):
    """Adam on the action sequence through the differentiable model; see the module doc."""

    name = "gd"

    def __init__(self, model, *, restarts: int = 8, steps: int = 50, lr: float = 0.05,
                 time_budget: float | None = None, seed: int = 0, **kw):
        super().__init__(model, **kw)
        if restarts < 1 or steps < 1:
            raise ValueError("restarts and steps must be >= 1")
        self.restarts, self.steps, self.lr = int(restarts), int(steps), float(lr)
        self.time_budget = time_budget
        self.seed = int(seed)
        self.gen = torch.Generator().manual_seed(self.seed)
        self.dtype = model_dtype(model)
        lo, hi = self.action_low, self.action_high
        if self.action_values is not None:
            lo = np.full(self.action_dim, self.action_values.min())
            hi = np.full(self.action_dim, self.action_values.max())
        self._lo = torch.as_tensor(lo, dtype=self.dtype)
        self._hi = torch.as_tensor(hi, dtype=self.dtype)

    def reset(self) -> None:
        super().reset()
        self.gen = torch.Generator().manual_seed(self.seed)

    def _round(self, plans: torch.Tensor) -> torch.Tensor:
        vals = torch.as_tensor(self.action_values, dtype=self.dtype)
        return vals[(plans.unsqueeze(-1) - vals).abs().argmin(-1)]

    def _plan(self, states, actions, goal):
        t0 = time.perf_counter()
        width = self._hi - self._lo
        u = torch.rand((self.restarts, self.horizon, self.action_dim), generator=self.gen, dtype=self.dtype)
        x0 = self._lo + width * u
        warm = self.warm_start()
        if warm is not None:
            x0[0] = torch.clamp(torch.as_tensor(warm, dtype=self.dtype), self._lo, self._hi)
        # optimise in units of the box width so one lr fits every task
        z = ((x0 - self._lo) / torch.where(width > 0, width, torch.ones_like(width))).requires_grad_(True)
        opt = torch.optim.Adam([z], lr=self.lr)
        best, best_cost, k = None, np.inf, 0
        while True:
            plans = self._lo + width * z
            c = self.cost.torch(rollout(self.model, states, actions, plans), goal, plans)
            with torch.no_grad():
                cand = self._round(plans) if self.action_values is not None else plans
                cc = c if self.action_values is None else self.cost.torch(
                    rollout(self.model, states, actions, cand), goal, cand)
                i = int(torch.argmin(cc))
                if float(cc[i]) < best_cost:
                    best, best_cost = cand[i].detach().clone(), float(cc[i])
            k += 1
            if (self.time_budget is None and k > self.steps) or (
                    self.time_budget is not None and time.perf_counter() - t0 >= self.time_budget):
                break
            opt.zero_grad()
            c.sum().backward()
            opt.step()
            with torch.no_grad():
                z.clamp_(0.0, 1.0)
        self.last_stats = {"planner": self.name, "seconds": time.perf_counter() - t0,
                           "objective": best_cost, "status": "feasible", "iterations": k}
        return best.double().numpy()
