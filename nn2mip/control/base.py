"""The planner interface shared by every planner, and the checks on its inputs.

Every planner answers ``plan(history, goal) -> actions`` (an ``(H, action_dim)`` numpy
array) where ``history = (states, actions)``:

* ``states``: the last ``h`` observed states, oldest first, shape ``(h, state_dim)``
  (a single state ``(state_dim,)`` is accepted when ``h == 1``);
* ``actions``: the actions taken between them, oldest first, at least ``h - 1`` rows
  (the last ``h - 1`` are used; an empty array when ``h == 1``).

This is the dynamics contract of nn2mip: the model maps
``concat(y_{t-h+1..t}, u_{t-h+1..t})`` to ``y_{t+1}``, so the first planned action is
``u_t``, the newest entry of the first window. After each call ``planner.last_stats``
holds what the step cost (seconds, objective, status, and for the MIP gap and binaries).
"""

from __future__ import annotations

import numpy as np

from nn2mip.errors import Nn2mipError, ShapeError


class PlanningError(Nn2mipError, ValueError):
    """A planner that cannot answer: bad inputs (NaN state, wrong shapes) or no plan exists."""


class InfeasiblePlanError(PlanningError):
    """The planning problem has no solution (e.g. a goal constraint the model cannot reach)."""


def check_history(history, state_dim: int, action_dim: int, h: int):
    """Validate ``history`` and return ``(states (h, S), actions (h-1, A))`` as float arrays."""
    if not isinstance(history, (tuple, list)) or len(history) != 2:
        raise ShapeError("history must be a pair (states window, actions window); got "
                         f"{type(history).__name__}")
    states = np.asarray(history[0], dtype=float)
    actions = np.asarray(history[1], dtype=float)
    if states.ndim == 1:
        states = states[None, :]
    if states.ndim != 2 or states.shape[1] != state_dim or states.shape[0] < h:
        raise ShapeError(f"history states must have shape ({h}, {state_dim}) (the last {h} states, oldest "
                         f"first); got {states.shape}")
    states = states[-h:]
    if h == 1:
        actions = np.zeros((0, action_dim))
    else:
        if actions.ndim == 1 and action_dim == 1:
            actions = actions[:, None]
        if actions.ndim != 2 or actions.shape[1] != action_dim or actions.shape[0] < h - 1:
            raise ShapeError(f"history actions must have shape ({h - 1}, {action_dim}) (the last {h - 1} "
                             f"actions, oldest first); got {actions.shape}")
        actions = actions[actions.shape[0] - (h - 1):]
    if not np.all(np.isfinite(states)):
        raise PlanningError(f"the state history holds NaN or inf values ({states.tolist()}): the "
                            "observation is broken; check the environment or the state estimator")
    if not np.all(np.isfinite(actions)):
        raise PlanningError("the action history holds NaN or inf values: pass the actions actually applied")
    return states, actions


def check_goal(goal, state_dim: int) -> np.ndarray:
    """Validate a goal state: a finite vector of ``state_dim`` numbers."""
    g = np.asarray(goal, dtype=float).reshape(-1)
    if g.shape != (state_dim,):
        raise ShapeError(f"goal must have {state_dim} entries (one per state dimension); got shape "
                         f"{np.shape(goal)}")
    if not np.all(np.isfinite(g)):
        raise PlanningError(f"goal holds NaN or inf values: {g.tolist()}")
    return g


def shift_plan(plan: np.ndarray, steps: int = 1) -> np.ndarray:
    """The previous plan moved ``steps`` ahead, its last action repeated to keep length H."""
    plan = np.asarray(plan, dtype=float)
    if steps <= 0:
        return plan.copy()
    if steps >= len(plan):
        return np.repeat(plan[-1:], len(plan), axis=0)
    return np.concatenate([plan[steps:], np.repeat(plan[-1:], steps, axis=0)], axis=0)


class Planner:
    """Base class: holds the model contract (dims, history, horizon, action box, cost).

    Subclasses implement ``_plan(states, actions, goal) -> (H, A) array`` and fill
    ``self.last_stats``. ``reset()`` forgets the warm start (call it between episodes).
    """

    name = "planner"

    def __init__(self, model, *, horizon: int, state_dim: int, action_dim: int, history: int = 1,
                 action_low=None, action_high=None, action_values=None, cost=None):
        from nn2mip.control.costs import Cost

        if horizon < 1:
            raise ValueError(f"horizon must be >= 1; got {horizon}")
        self.model = model
        self.horizon = int(horizon)
        self.state_dim = int(state_dim)
        self.action_dim = int(action_dim)
        self.history = int(history)
        lo = -1.0 if action_low is None else action_low
        hi = 1.0 if action_high is None else action_high
        self.action_low = np.broadcast_to(np.asarray(lo, float), (self.action_dim,)).copy()
        self.action_high = np.broadcast_to(np.asarray(hi, float), (self.action_dim,)).copy()
        if np.any(self.action_low > self.action_high):
            raise ValueError("action_low must be <= action_high in every dimension")
        self.action_values = None if action_values is None else np.sort(np.asarray(action_values, float).reshape(-1))
        self.cost = cost if cost is not None else Cost()
        self.previous = None  # last plan, for the warm start
        self.last_stats: dict = {}

    def reset(self) -> None:
        """Forget the previous plan (the warm start); call between episodes."""
        self.previous = None
        self.last_stats = {}

    def plan(self, history, goal) -> np.ndarray:
        """Plan ``H`` actions from ``history = (states, actions)`` toward ``goal``; see the module doc."""
        states, actions = check_history(history, self.state_dim, self.action_dim, self.history)
        goal = check_goal(goal, self.state_dim)
        plan = np.asarray(self._plan(states, actions, goal), dtype=float).reshape(self.horizon, self.action_dim)
        self.previous = plan.copy()
        return plan

    def _plan(self, states, actions, goal):  # pragma: no cover - abstract
        raise NotImplementedError

    def warm_start(self) -> np.ndarray | None:
        """The shifted previous plan, or None at the first step."""
        return None if self.previous is None else shift_plan(self.previous, 1)
