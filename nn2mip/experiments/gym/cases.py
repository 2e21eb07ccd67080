"""The cases of the gym closed loop: MPC on a learned model, the references without one (random
actions, MPPI on the true simulator), RL policies and model-based PPO; each returns its summary."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from nn2mip.experiments.common import say

TAG = "gym"
TRUE_MPPI = dict(samples=64, iterations=2)  # MPPI on the true simulator (reference_case)


def _summary(task, episodes: list[dict], extra: dict | None = None) -> dict:
    """Returns per episode, their mean and median, and the MPC loop's own summary."""
    from nn2mip.control.mpc import summarize
    from nn2mip.experiments.gym.weights import episode_return

    rets = [episode_return(task, e) for e in episodes]
    s = summarize(episodes)
    keep = ("initial_distance_mean", "distance_mean", "success_mean", "step_seconds_median", "step_seconds_p90", "optimal_fraction",
            "gap_median", "warm_start_plan_fraction", "fallbacks", "errors")
    errs = sorted({r["error"] for e in episodes for r in e["steps"] if r.get("error")})
    return {"returns": rets, "return_mean": float(np.mean(rets)), "return_median": float(np.median(rets)),
            "return_std": float(np.std(rets)), **{k: s[k] for k in keep if k in s},
            "error_messages": errs[:3], **(extra or {})}


def push_region(task, data, quantile):
    """The action trust region of a push task (``nn2mip.control.region.PushRegion.fit``) from its data."""
    from nn2mip.control.region import PushRegion
    from nn2mip.envs import make

    env = make(task)
    C, c0 = env.center_map()
    return PushRegion.fit(data.obs[:, :-1].reshape(-1, data.obs_dim), data.actions.reshape(-1, data.action_dim),
                          C, c0, quantile=quantile, workspace=env.workspace, end=True)


def task_env(task):
    from nn2mip.envs import make

    return make(task)


def cost_weights(task, env) -> np.ndarray:
    """The planners' per-dimension cost weights: the task's ``planning_weights`` (Reacher), else
    ``GYM_COST_WEIGHTS`` (CartPole), else ones (rope: the plain keypoint distance)."""
    from nn2mip.experiments.gym.weights import GYM_COST_WEIGHTS

    if getattr(env, "planning_weights", None) is not None:
        return np.asarray(env.planning_weights, float)
    return np.asarray(GYM_COST_WEIGHTS.get(task, np.ones(env.obs_dim)), float)


def hold_constant_outputs(model, dims):
    """A copy of a residual :class:`~nn2mip.models.mlp.DynamicsMLP` whose outputs ``dims`` equal
    their inputs exactly (``y_{t+1}[d] = y_t[d]``: output scale and offset 0 there).

    For entries the task says never change (Reacher's target). Training fits the output scale to
    the data's deltas and replaces a zero spread by 1 (``set_normalization``'s ``min_std``), so the
    network's small errors there become raw-unit drift: 0.07 per step on a target in +-0.2, which
    corrupts the fingertip-minus-target prediction a planner minimises. The copy compiles like any
    model (the MIP's rows for ``dims`` are then the skip edge alone).
    """
    import copy

    if not dims:
        return model
    if not getattr(model, "residual", False):
        raise ValueError("hold_constant_outputs needs a residual model (y_{t+1} = y_t + delta); this one is not")
    out = copy.deepcopy(model).eval()
    idx = torch.as_tensor(list(dims), dtype=torch.long)
    with torch.no_grad():
        out.out_std[idx] = 0.0
        out.out_mean[idx] = 0.0
    return out


class RandomActions:
    """Uniform random actions from the task's ``sample_action`` (a reference, not a planner)."""

    name = "random"

    def __init__(self, env, seed=0):
        self.env, self.seed = env, int(seed)
        self.history, self.action_dim, self.action_values = 1, env.action_dim, None
        self.action_low, self.action_high = env.action_low, env.action_high
        self.last_stats = {}
        self.reset()

    def reset(self):
        self.rng = np.random.default_rng([self.seed, 1])

    def plan(self, history, goal):
        return np.asarray(self.env.sample_action(self.rng), float).reshape(1, -1)


def reference_case(task, name, st):
    """A case without a learned model: ``random`` torques, or MPPI on the true simulator
    (``mppi_true``, :class:`~nn2mip.envs.gym_tasks.SimulatorModel`) at the planners' horizon.

    The simulator costs about 0.6 ms per sampled step here (Python per row), so ``mppi_true``
    samples ``TRUE_MPPI`` (64 sequences x 2 rounds, about 0.8 s per step at H=10) instead of the
    time budget: a ceiling of what a perfect model reaches, not a same-time competitor."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.mpc import run_episodes
    from nn2mip.control.sampling import MPPI
    from nn2mip.envs.gym_tasks import SimulatorModel
    from nn2mip.experiments.gym.weights import WeightedTask

    raw = task_env(task)
    w = cost_weights(task, raw)
    env = WeightedTask(raw, w)
    if name == "random":
        p = RandomActions(raw, st["seed"])
    else:
        p = MPPI(SimulatorModel(raw, w), state_dim=raw.obs_dim, action_dim=raw.action_dim, history=1,
                 action_low=raw.action_low, action_high=raw.action_high, horizon=st["horizon"], cost=Cost("l1"),
                 seed=st["seed"], **TRUE_MPPI)
    t0 = time.perf_counter()
    res = run_episodes(env, p, episodes=st["episodes"], steps=st["steps"], seed=st["seed"], progress=False)
    return _summary(task, res["episodes"], {"planner": name, "seconds": time.perf_counter() - t0})


def mpc_case(task, relus, model, meta, planner, st, region=None, isolate=False):
    """MPC episodes of one (model, planner) in weighted coordinates; returns the case entry."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.control.mpc import run_episodes
    from nn2mip.experiments.gym.weights import WeightedTask, weighted_dynamics, weighted_meta

    raw = task_env(task)
    w = cost_weights(task, raw)
    model = hold_constant_outputs(model, getattr(raw, "constant_dims", ()))
    env = WeightedTask(raw, w)
    setup = planner_setup(weighted_meta(meta, w), env, margin=st["margin"])
    kw = dict(horizon=st["horizon"], time_limit=st["time_limit"], cost=Cost("l1"), seed=st["seed"],
              action_region=region)
    if isolate and planner == "mip":
        # one long-lived worker (as `nn2mip control`), not a process per solve
        # (Program.solve(isolate=True): ~1 s of spawning per step, 4x a 0.25 s step)
        from nn2mip.control.isolated import IsolatedPlanner
        p = IsolatedPlanner(make_planner, planner, weighted_dynamics(model, w), setup,
                            timeout=max(60.0, 10 * st["time_limit"]), **kw)
    else:
        p = make_planner(planner, weighted_dynamics(model, w), setup, **kw)
    t0 = time.perf_counter()
    try:
        res = run_episodes(env, p, episodes=st["episodes"], steps=st["steps"], seed=st["seed"], progress=False)
    finally:
        if hasattr(p, "close"):
            p.close()
    return _summary(task, res["episodes"], {"relus": relus, "planner": planner, "seconds": time.perf_counter() - t0,
                                            "solver_process": bool(isolate and planner == "mip")})


def rl_policy(task, algo, budget, args):
    """The saved policy of examples/rl_baselines.py at this budget (seed 0), or one trained now."""
    from nn2mip.baselines.rl import load_policy, policy_filename, train_rl

    path = Path(args.policies) / policy_filename(task, algo, 0, budget)
    if path.exists():
        return load_policy(path), str(path)
    say(TAG, f"{task}: training {algo} for {budget} steps -> {path}")
    return train_rl(task, algo, budget=budget, seed=0, progress=args.progress, out_dir=args.policies), str(path)


def rl_case(task, algo, st, args):
    from nn2mip.baselines.rl import evaluate_policy

    policy, path = rl_policy(task, algo, st["rl_budget"], args)
    res = evaluate_policy(task, policy, episodes=st["episodes"], steps=st["steps"], seed=st["seed"], progress=False)
    info = policy.nn2mip_info
    return _summary(task, res["episodes"], {"planner": algo, "interactions": info.get("interactions"),
                                            "train_seconds": info.get("train_seconds"), "policy": path})


def mb_ppo_case(relus, model, st, real):
    from nn2mip.baselines.model_based_ppo import train_model_based_ppo
    from nn2mip.baselines.rl import evaluate_policy

    policy = train_model_based_ppo(model, model_steps=st["mb_ppo_steps"], seed=st["seed"], progress=False,
                                   real_interactions=real)
    res = evaluate_policy("cartpole", policy, episodes=st["episodes"], steps=st["steps"], seed=st["seed"],
                          progress=False, name="mb_ppo")
    return _summary("cartpole", res["episodes"], {"relus": relus, "planner": "mb_ppo",
                                                  "model_steps": policy.nn2mip_info["model_steps"],
                                                  "real_interactions": real,
                                                  "train_seconds": policy.nn2mip_info["train_seconds"]})
