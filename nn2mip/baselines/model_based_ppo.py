"""Model-based PPO for CartPole (paper Appendix B): PPO trained inside a learned dynamics model.

:class:`LearnedCartPoleEnv` is a gymnasium environment whose ``step`` is a learned
:class:`~nn2mip.models.mlp.DynamicsMLP` (``y_{t+1} = f(y_{t-h+1..t}, u_{t-h+1..t})``) with
CartPole-v1's termination rule (``|x| > 2.4`` or ``|theta| > 12 degrees``), reward (+1 per
step, the terminating step included) and 500-step limit. Initial states are CartPole's:
uniform in ``[-0.05, 0.05]^4``. Before ``h`` states exist the model's window is padded with
copies of the first state and the first discrete action, as the MPC loop does.

:func:`train_model_based_ppo` trains PPO on it for ``model_steps`` *simulated* steps (they
cost no real interaction: the real budget is the model's training data), and
:func:`nn2mip.baselines.rl.evaluate_policy` evaluates the policy in the real CartPole-v1,
since both environments show the agent the raw 4-number state and take the same
``Discrete(2)`` action.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import torch

from nn2mip.baselines.rl import TASK_SETTINGS, RLBaselineError, save_policy, sb3, train_on_env

__all__ = ["LearnedCartPoleEnv", "train_model_based_ppo"]

X_THRESHOLD = 2.4  # gymnasium CartPole-v1
THETA_THRESHOLD = 12 * 2 * np.pi / 360
ACTIONS = (0.0, 1.0)  # nn2mip's cartpole task: push left / right as the numbers 0 and 1


class LearnedCartPoleEnv(gym.Env):
    """CartPole-v1 simulated by a learned dynamics model; see the module docstring.

    Args:
        model: a dynamics model with ``obs_dim == 4``, ``action_dim == 1`` and ``history``
            (a :class:`~nn2mip.models.mlp.DynamicsMLP`; anything with ``step(states, actions)``
            of shapes (1, h, 4) and (1, h, 1) works).
        max_steps: the time limit (500, CartPole-v1's).
        init_range: initial states are uniform in ``[-init_range, init_range]^4``.
    """

    metadata = {"render_modes": []}

    def __init__(self, model, max_steps: int = 500, init_range: float = 0.05):
        if getattr(model, "obs_dim", 4) != 4 or getattr(model, "action_dim", 1) != 1:
            raise RLBaselineError(f"a CartPole model must map 4 states and 1 action; this one has "
                                  f"obs_dim={getattr(model, 'obs_dim', '?')}, action_dim="
                                  f"{getattr(model, 'action_dim', '?')}")
        self.model = model.eval()
        self.h = int(getattr(model, "history", 1))
        self.max_steps = int(max_steps)
        self.init_range = float(init_range)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self._states: deque | None = None
        self._actions: deque | None = None
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        s = self.np_random.uniform(-self.init_range, self.init_range, size=4)
        self._states = deque([s] * self.h, maxlen=self.h)
        self._actions = deque([np.array([ACTIONS[0]])] * self.h, maxlen=self.h)
        self._t = 0
        return s.astype(np.float32), {}

    def step(self, action):
        if self._states is None:
            raise RuntimeError("LearnedCartPoleEnv: call reset() before step()")
        a = int(np.asarray(action).reshape(-1)[0])
        if a not in (0, 1):
            raise ValueError(f"CartPole actions are 0 (left) or 1 (right); got {action!r}")
        self._actions.append(np.array([ACTIONS[a]]))
        with torch.no_grad():
            states = torch.as_tensor(np.array(self._states), dtype=torch.float32)[None]
            actions = torch.as_tensor(np.array(self._actions), dtype=torch.float32)[None]
            nxt = self.model.step(states, actions)[0].double().numpy()
        if not np.all(np.isfinite(nxt)):
            raise RLBaselineError("the learned CartPole model predicted a non-finite state; the model is "
                                  "unusable for PPO (check its training)")
        self._states.append(nxt)
        self._t += 1
        x, _, theta, _ = nxt
        terminated = bool(abs(x) > X_THRESHOLD or abs(theta) > THETA_THRESHOLD)
        truncated = self._t >= self.max_steps
        return nxt.astype(np.float32), 1.0, terminated, truncated, {}


def train_model_based_ppo(model, model_steps: int = 100_000, seed: int = 0, progress: bool = True,
                          out_path=None, force: bool = False, real_interactions: int | None = None,
                          **ppo_kwargs):
    """Train PPO in :class:`LearnedCartPoleEnv` for ``model_steps`` simulated steps.

    Returns the SB3 PPO model with ``nn2mip_info`` (task ``cartpole``, the real-env
    settings, ``model_steps``, and ``real_interactions``: the transitions the model was
    trained on, which the caller knows) so that
    ``evaluate_policy("cartpole", policy)`` runs it in the real CartPole-v1. ``out_path``:
    save it there (SB3 zip, see :func:`nn2mip.baselines.rl.save_policy`).
    """
    env = LearnedCartPoleEnv(model)
    t0 = time.perf_counter()
    policy = train_on_env(env, "ppo", int(model_steps), seed=seed, progress=progress, desc="ppo in model",
                          **ppo_kwargs)
    policy.nn2mip_info = {"task": "cartpole", "algo": "ppo", "variant": "model_based", "seed": seed,
                          "model_steps": int(policy.num_timesteps), "real_interactions": real_interactions,
                          "train_seconds": time.perf_counter() - t0, "settings": asdict(TASK_SETTINGS["cartpole"]),
                          "env_kwargs": {}, "sb3_version": sb3().__version__}
    if out_path is not None:
        save_policy(policy, out_path, force=force)
    return policy


def fit_cartpole_model(transitions: int, seed: int = 0, hidden=(64, 64), epochs: int = 50, progress: bool = True,
                       **train_kw):
    """Collect ``transitions`` random CartPole transitions and fit a ReLU DynamicsMLP to them
    (:func:`nn2mip.train.train_dynamics`); returns ``(model, checkpoint meta)``. For quick
    runs: the paper's models come from ``nn2mip train`` / ``nn2mip sparsify``."""
    from nn2mip.envs.collect import collect
    from nn2mip.train import checkpoint_meta, train_dynamics

    data = collect("cartpole", transitions=transitions, seed=seed, progress=progress)
    model, report = train_dynamics(data, hidden=hidden, epochs=epochs, seed=seed, progress=progress, **train_kw)
    return model, checkpoint_meta(model, data, report)


def run_case(case: dict) -> dict:
    """PPO in one learned CartPole model, evaluated in CartPole-v1: a sweep case for
    :func:`nn2mip.experiments.sweep.run_sweep`.

    Case keys: ``model`` (an nn2mip checkpoint path), ``seed``; optional ``model_steps``
    (100,000), ``episodes`` (10), ``eval_seed`` (0), ``relus`` and ``label`` (carried into
    the result for tables). The real interactions are read from the checkpoint's metadata
    (``train.transitions``) when it has them.
    """
    from nn2mip.baselines.rl import _episode_rows, evaluate_policy
    from nn2mip.checkpoint import load_checkpoint

    unknown = set(case) - {"model", "seed", "model_steps", "episodes", "eval_seed", "relus", "label"}
    if unknown:
        raise RLBaselineError(f"unknown model-based PPO case key(s) {sorted(unknown)}")
    model, meta = load_checkpoint(case["model"])
    real = (meta.get("train") or {}).get("transitions")
    policy = train_model_based_ppo(model, model_steps=int(case.get("model_steps", 100_000)),
                                   seed=int(case.get("seed", 0)), progress=False, real_interactions=real)
    res = evaluate_policy("cartpole", policy, episodes=int(case.get("episodes", 10)),
                          seed=int(case.get("eval_seed", 0)), progress=False, name="mb_ppo")
    info = dict(policy.nn2mip_info, relus=case.get("relus"), label=case.get("label"), model=str(case["model"]))
    return {"info": info, "summary": res["summary"], "episodes": _episode_rows(res)}
