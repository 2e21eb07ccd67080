"""Batched rollouts of a dynamics model over nn2mip's flat-window contract.

The model maps ``concat(y_{t-h+1..t}, u_{t-h+1..t})`` (states oldest first, then actions
oldest first; shape ``(B, h*S + h*A)``) to ``y_{t+1}`` ``(B, S)``. Any torch module (or
callable) with that contract works; nothing here depends on a particular model class.
"""

from __future__ import annotations

import numpy as np
import torch


def model_dtype(model) -> torch.dtype:
    try:
        return next(model.parameters()).dtype
    except (AttributeError, StopIteration, TypeError):
        return torch.float32


def rollout(model, states_hist, actions_hist, actions: torch.Tensor) -> torch.Tensor:
    """Predict the states under ``actions (B, H, A)`` from one history.

    ``states_hist``: ``(h, S)`` (oldest first); ``actions_hist``: ``(h-1, A)``.
    Returns ``(B, H+1, S)`` with ``[:, 0]`` the current state. Differentiable in ``actions``.
    """
    b, horizon, a_dim = actions.shape
    dtype = actions.dtype
    dev = actions.device  # the histories join the actions' device (a GPU rollout)
    s_win = torch.as_tensor(np.asarray(states_hist, float), dtype=dtype, device=dev).unsqueeze(0).expand(b, -1, -1)
    a_win = torch.as_tensor(np.asarray(actions_hist, float).reshape(-1, a_dim), dtype=dtype, device=dev)
    a_win = a_win.unsqueeze(0).expand(b, -1, -1)
    out = [s_win[:, -1]]
    for t in range(horizon):
        a_full = torch.cat([a_win, actions[:, t:t + 1]], dim=1)  # (B, h, A)
        x = torch.cat([s_win.reshape(b, -1), a_full.reshape(b, -1)], dim=1)
        y = model(x)
        out.append(y)
        s_win = torch.cat([s_win[:, 1:], y.unsqueeze(1)], dim=1)
        a_win = a_full[:, 1:]
    return torch.stack(out, dim=1)


def evaluate(model, states_hist, actions_hist, plans, cost, goal) -> np.ndarray:
    """Cost under ``model`` of each plan of ``plans (B, H, A)`` (numpy in, numpy out)."""
    dtype = model_dtype(model)
    with torch.no_grad():
        acts = torch.as_tensor(np.asarray(plans, float), dtype=dtype)
        if acts.ndim == 2:
            acts = acts.unsqueeze(0)
        states = rollout(model, states_hist, actions_hist, acts)
        return cost.torch(states, goal, acts).double().numpy()


def predict(model, states_hist, actions_hist, plan) -> np.ndarray:
    """The ``(H+1, S)`` states predicted for one plan ``(H, A)``."""
    dtype = model_dtype(model)
    with torch.no_grad():
        acts = torch.as_tensor(np.asarray(plan, float), dtype=dtype).unsqueeze(0)
        return rollout(model, states_hist, actions_hist, acts)[0].double().numpy()
