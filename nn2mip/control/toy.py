"""Small known systems for tests and examples: exact ReLU models and matching envs.

* :func:`pwa_model` — a torch ``nn.Sequential`` that is *exactly* the 1-D piecewise
  affine dynamics ``y' = y + u - 0.5 relu(y - 1) + 0.3 relu(-y - 1)`` (3 ReLUs, one of
  them stable on the default bounds, so 2 binaries per step after the passes).
* :class:`ToyEnv` — a gymnasium-style environment driven by any such torch dynamics
  (``PWAEnv`` and ``PointMassEnv`` below), with the nn2mip env interface
  (``obs_dim``, ``action_dim``, ``action_low/high``, ``discrete_actions``,
  ``sample_action``, ``sample_goal``, ``metrics``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

OFFSET = 10.0  # keeps relu(y + u + OFFSET) stable: the identity part of the dynamics


def pwa_model(dtype=torch.float64) -> nn.Sequential:
    """``y' = y + u - 0.5 relu(y - 1) + 0.3 relu(-y - 1)`` on input ``[y, u]``, exactly."""
    net = nn.Sequential(nn.Linear(2, 3), nn.ReLU(), nn.Linear(3, 1)).to(dtype)
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1.0, 1.0], [1.0, 0.0], [-1.0, 0.0]], dtype=dtype))
        net[0].bias.copy_(torch.tensor([OFFSET, -1.0, -1.0], dtype=dtype))
        net[2].weight.copy_(torch.tensor([[1.0, -0.5, 0.3]], dtype=dtype))
        net[2].bias.copy_(torch.tensor([-OFFSET], dtype=dtype))
    return net


def point_mass_model(dtype=torch.float64) -> nn.Sequential:
    """2-D point mass ``y' = y + 0.5 u`` written with stable ReLUs (a linear model)."""
    net = nn.Sequential(nn.Linear(4, 2), nn.ReLU(), nn.Linear(2, 2)).to(dtype)
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.5]], dtype=dtype))
        net[0].bias.fill_(OFFSET)
        net[2].weight.copy_(torch.eye(2, dtype=dtype))
        net[2].bias.fill_(-OFFSET)
    return net


class ToyEnv:
    """A deterministic environment whose true dynamics is a torch model (history 1).

    States are clipped to ``[state_low, state_high]``. ``metrics`` returns the final
    distance (L2) to the goal and ``success`` (distance under ``success_radius``).
    """

    def __init__(self, dynamics, state_low, state_high, action_low, action_high, *,
                 discrete_actions=None, start=None, max_steps: int = 50, success_radius: float = 0.1):
        self.dynamics = dynamics
        self.state_low = np.asarray(state_low, float)
        self.state_high = np.asarray(state_high, float)
        self.obs_dim = len(self.state_low)
        self.action_low = np.asarray(action_low, float)
        self.action_high = np.asarray(action_high, float)
        self.action_dim = len(self.action_low)
        self.discrete_actions = None if discrete_actions is None else np.asarray(discrete_actions, float)
        self.start = None if start is None else np.asarray(start, float)
        self.max_steps = max_steps
        self.success_radius = success_radius
        self.state = None
        self.t = 0
        self.rng = np.random.default_rng(0)

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.state = (self.start.copy() if self.start is not None
                      else self.rng.uniform(self.state_low / 2, self.state_high / 2))
        self.t = 0
        return self.state.copy(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, float).reshape(self.action_dim), self.action_low, self.action_high)
        x = torch.as_tensor(np.concatenate([self.state, a])[None], dtype=torch.float64)
        with torch.no_grad():
            y = self.dynamics(x.to(next(self.dynamics.parameters()).dtype))[0].double().numpy()
        self.state = np.clip(y, self.state_low, self.state_high)
        self.t += 1
        return self.state.copy(), 0.0, False, self.t >= self.max_steps, {}

    def sample_action(self, rng):
        if self.discrete_actions is not None:
            return rng.choice(self.discrete_actions, size=self.action_dim)
        return rng.uniform(self.action_low, self.action_high)

    def sample_goal(self, rng):
        return rng.uniform(self.state_low / 2, self.state_high / 2)

    def metrics(self, obs, goal) -> dict:
        d = float(np.linalg.norm(np.asarray(obs, float) - np.asarray(goal, float)))
        return {"distance": d, "success": bool(d <= self.success_radius)}


def pwa_env(**kw) -> ToyEnv:
    """The 1-D PWA system of :func:`pwa_model`; states in [-3, 3], actions in [-1, 1]."""
    return ToyEnv(pwa_model(), [-3.0], [3.0], [-1.0], [1.0], **kw)


def point_mass_env(**kw) -> ToyEnv:
    """The 2-D point mass of :func:`point_mass_model`; states in [-2, 2]^2, actions in [-1, 1]^2."""
    return ToyEnv(point_mass_model(), [-2.0, -2.0], [2.0, 2.0], [-1.0, -1.0], [1.0, 1.0], **kw)


class CrashingPlanner:
    """A test double: a planner that kills its own process (SIGSEGV, like a crashing
    solver) on the calls numbered in ``crash_on``, and otherwise returns zeros."""

    name = "crashing"

    def __init__(self, horizon=2, state_dim=1, action_dim=1, crash_on=(2,)):
        from nn2mip.control.costs import Cost

        self.horizon, self.state_dim, self.action_dim, self.history = horizon, state_dim, action_dim, 1
        self.action_low, self.action_high = -np.ones(action_dim), np.ones(action_dim)
        self.action_values, self.cost, self.calls, self.crash_on = None, Cost(), 0, set(crash_on)
        self.last_stats = {}

    def reset(self):
        pass

    def plan(self, history, goal):
        import os
        import signal

        self.calls += 1
        if self.calls in self.crash_on:
            os.kill(os.getpid(), signal.SIGSEGV)
        self.last_stats = {"calls": self.calls}
        return np.zeros((self.horizon, self.action_dim))
