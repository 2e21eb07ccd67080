"""Per-dimension cost weights for the gym tasks (CartPole's pole angle matters more than the
cart's velocity; Reacher's only goal is fingertip-minus-target): the planners' cost is
unweighted, so :func:`weighted_dynamics` and :class:`WeightedTask` move model and simulator
into coordinates ``y' = w * y`` in which the plain L1 cost *is* the weighted one (exactly:
the model's normalisation absorbs the scaling, nothing is retrained).
:func:`episode_return`: the return of an MPC episode log in the RL sense (CartPole: steps
balanced; Reacher: minus the summed fingertip distance), so MPC and RL compare.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

GYM_COST_WEIGHTS = {
    # x, x_dot, theta, theta_dot: the pole angle dominates (12 degrees = 0.21 rad ends an
    # episode, the cart may use +-2.4), velocities damp
    "cartpole": (1.0, 0.1, 10.0, 1.0),
    # Reacher-v5: cos q0, cos q1, sin q0, sin q1, target x, y, joint velocities, fingertip -
    # target x, y: only the fingertip's distance counts (ReacherTask.planning_weights says why
    # the velocities get 1e-3: at 0.01 they cost more than the distance and the arm stays still)
    "reacher": (1e-3,) * 8 + (1.0, 1.0),
}


def weighted_dynamics(model, weights):
    """A copy of a :class:`~nn2mip.models.mlp.DynamicsMLP` acting in coordinates ``y' = w * y``.

    ``M'(w * y, u) = w * M(y, u)`` exactly: the input normalisation of every history state
    (or, with an input map ``P``, its columns) and the output normalisation are scaled by ``w`` (the residual adds ``w * y_t``), so the
    copy lowers, compiles and rolls out like the original. Weights must be positive.
    """
    w = np.asarray(weights, float).reshape(-1)
    if w.shape != (model.obs_dim,) or not np.all(w > 0):
        raise ValueError(f"weights must be {model.obs_dim} positive numbers (one per state dimension); got {weights}")
    out = copy.deepcopy(model).eval()
    wt = torch.as_tensor(w, dtype=out.in_mean.dtype)
    with torch.no_grad():
        if getattr(out, "input_map", None) is not None:  # features P x = (P D^-1) x' with x' = D x
            scale = torch.ones(out.in_dim, dtype=out.input_map.dtype)
            for start, stop in out.input_layout()["states"]:
                scale[start:stop] = wt.to(scale.dtype)
            out.input_map /= scale
        else:
            for start, stop in out.input_layout()["states"]:
                out.in_mean[start:stop] *= wt
                out.in_std[start:stop] *= wt
        out.out_mean *= wt
        out.out_std *= wt
    return out


def weighted_meta(meta: dict, weights) -> dict:
    """Checkpoint metadata with its state ranges (``data_ranges`` obs_min/obs_max) in ``y' = w * y``."""
    w = np.asarray(weights, float)
    out = copy.deepcopy(dict(meta))
    ranges = dict(out.get("data_ranges") or {})
    for k in ("obs_min", "obs_max"):
        if k in ranges:
            ranges[k] = (np.asarray(ranges[k], float) * w).tolist()
    out["data_ranges"] = ranges
    out["cost_weights"] = w.tolist()
    return out


class WeightedTask:
    """A task env seen in coordinates ``y' = w * y``: observations and goals scaled by ``w``,
    ``metrics`` (and rendering, actions, everything else) those of the original task."""

    def __init__(self, env, weights):
        self.env = env
        self.w = np.asarray(weights, float).reshape(-1)
        if self.w.shape != (env.obs_dim,) or not np.all(self.w > 0):
            raise ValueError(f"weights must be {env.obs_dim} positive numbers; got {weights}")

    def __getattr__(self, name):  # action box, discrete values, name, render, ...
        return getattr(self.env, name)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return np.asarray(obs, float) * self.w, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return np.asarray(obs, float) * self.w, reward, terminated, truncated, info

    def sample_goal(self, rng=None):
        return np.asarray(self.env.sample_goal(rng), float) * self.w

    def set_goal(self, goal):
        if hasattr(self.env, "set_goal"):
            self.env.set_goal(np.asarray(goal, float) / self.w)

    def metrics(self, obs, goal):
        return self.env.metrics(np.asarray(obs, float) / self.w, np.asarray(goal, float) / self.w)


def episode_return(task: str, episode: dict) -> float:
    """The RL return of an episode log of :func:`nn2mip.control.mpc.run_episode`.

    ``cartpole``: the number of steps taken (CartPole-v1 gives +1 per step, the terminating
    one included, and the loop stops when the pole falls); ``reacher``: minus the sum over
    steps of the fingertip-to-target distance after each step (Reacher's ``reward_dist``,
    the reward :mod:`nn2mip.baselines.rl` trains on; no control cost); other tasks: minus the
    final distance.
    """
    steps = episode["steps"]
    if task == "cartpole":
        return float(len(steps))
    if task == "reacher":
        return -float(sum(r["distance"] for r in steps))
    return -float(episode["metrics"]["distance"])
