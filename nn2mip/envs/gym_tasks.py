"""Gymnasium benchmark tasks (CartPole-v1, Reacher-v5 / v4) behind the :class:`TaskEnv` interface.

The wrappers give the same flat float observations and actions as the pymunk tasks:

- **CartPole-v1**: observation ``(x, x_dot, theta, theta_dot)``; ``action_space`` stays
  ``Discrete(2)``; ``step`` takes 0 / 1 or the one-number vector ``[0.0]`` / ``[1.0]``
  (``discrete_actions = [0.0, 1.0]``, push left / right; datasets store the value as a float). Stepping
  continues after the pole has fallen (the physics stay valid; ``terminated`` still
  reports it), so random-data episodes have a fixed length; gymnasium's
  "step after terminated" warning is silenced because that is intended here.
- **Reacher-v5** (10 observations) and **Reacher-v4** (11): ``Box(-1, 1, 2)`` torques.
  The target is part of the observation, so ``metrics`` needs no goal. ``planning_weights``
  are the per-dimension weights of an MPC cost that reaches (the fingertip-minus-target
  entries; almost nothing on the joint velocities, see there), and ``constant_dims`` the
  target's entries, which never change within an episode (a learned model should hold them).

Both offer ``set_state(obs)`` (MPC itself only needs the current observation), and
``render()`` draws the state with numpy (gymnasium's own renderers need pygame or an
OpenGL context, which headless machines lack).
The wrapped environment is ``gymnasium.make(id).unwrapped`` (no time limit: episode
length is the caller's choice, as for the other tasks). :class:`SimulatorModel` is the
simulator itself behind nn2mip's dynamics-model contract: an oracle model for the planners.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from nn2mip.envs.base import Canvas, TaskEnv


class GymTask(TaskEnv):
    """Base of the gymnasium wrappers: holds ``self.env`` (unwrapped) and forwards the API."""

    env_id: str = ""

    def __init__(self, render_mode: str | None = "rgb_array", render_size: int = 256, **make_kw):
        super().__init__(render_mode)
        self.render_size = int(render_size)
        try:
            self.env = gym.make(self.env_id, **make_kw).unwrapped
        except gym.error.Error as exc:  # e.g. a missing mujoco
            raise RuntimeError(f"{self.name}: cannot create gymnasium environment {self.env_id!r}: {exc}. "
                               "Install it with `pip install 'gymnasium[mujoco]'`") from exc
        self.make_kw = dict(make_kw)
        space = self.env.observation_space
        self.obs_dim = int(np.prod(space.shape))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(self.obs_dim,), dtype=np.float32)

    def env_kwargs(self) -> dict:
        return dict(self.make_kw)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.env.reset(seed=seed, options=options)
        goal = (options or {}).get("goal")
        self.set_goal(self.sample_goal(self.np_random) if goal is None else goal)
        return np.asarray(obs, dtype=np.float32).reshape(-1), info

    def _env_action(self, a: np.ndarray):
        return a.astype(np.float32)

    def step(self, action):
        a = self.check_action(action)
        obs, _, terminated, truncated, info = self.env.step(self._env_action(a))
        obs = np.asarray(obs, dtype=np.float32).reshape(-1)
        reward, _, m = self._reward_info(obs)
        info = dict(info, metrics=m)
        return obs, reward, bool(terminated), bool(truncated), info

    def _current_obs(self) -> np.ndarray:
        return np.asarray(self.env._get_obs() if hasattr(self.env, "_get_obs") else self.env.state,
                          dtype=np.float64).reshape(-1)

    def close(self):
        self.env.close()


class CartPoleTask(GymTask):
    """CartPole-v1 with a one-number discrete action in ``{0.0, 1.0}``."""

    name = "cartpole"
    env_id = "CartPole-v1"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.action_dim = 1
        self.discrete_actions = [0.0, 1.0]
        self.action_low, self.action_high = np.zeros(1), np.ones(1)
        self.action_space = gym.spaces.Discrete(2)  # step also takes [0.0] / [1.0]
        self.obs_names = ["x", "x_dot", "theta", "theta_dot"]

    def _env_action(self, a):
        return int(a[0])

    def step(self, action):
        # intended: random-data episodes keep going after the pole falls (see module docstring)
        self.env.steps_beyond_terminated = None
        return super().step(action)

    def set_state(self, obs) -> np.ndarray:
        """Set the cart-pole state to the observation ``(x, x_dot, theta, theta_dot)``."""
        self.env.state = np.asarray(obs, dtype=np.float64).reshape(4).copy()
        self.env.steps_beyond_terminated = None
        return np.asarray(self.env.state, dtype=np.float32)

    def sample_action(self, rng) -> np.ndarray:
        return np.array([float(rng.integers(2))])

    def render(self):
        """An RGB image of the cart (box) and pole (line); the track spans x in [-3, 3]."""
        x, _, th, _ = self._current_obs()
        c = Canvas(self.render_size, 6.0)
        c.line((0.0, 2.0), (6.0, 2.0), (120, 120, 120), width=1.0)
        cx = 3.0 + x
        c.polygon([(cx - 0.3, 1.85), (cx + 0.3, 1.85), (cx + 0.3, 2.15), (cx - 0.3, 2.15)], (40, 40, 40))
        c.line((cx, 2.15), (cx + 2.0 * np.sin(th), 2.15 + 2.0 * np.cos(th)), (200, 140, 80), width=4.0)
        return c.image

    def sample_goal(self, rng=None) -> np.ndarray:
        """Upright and centred: the zero state (``rng`` unused)."""
        return np.zeros(4)

    def metrics(self, obs, goal) -> dict:
        """Distance to the goal state, and success = inside CartPole's termination thresholds."""
        obs, goal = np.asarray(obs, np.float64), np.asarray(goal, np.float64)
        dist = np.linalg.norm(obs - goal, axis=-1)
        upright = (np.abs(obs[..., 0]) <= self.env.x_threshold) & (np.abs(obs[..., 2]) <= self.env.theta_threshold_radians)
        out = {"distance": dist, "angle_error": np.abs(obs[..., 2] - goal[..., 2]), "success": upright}
        return {k: (v.item() if np.ndim(v) == 0 else v) for k, v in out.items()}


class ReacherTask(GymTask):
    """Reacher (v5 by default, ``version=4`` for v4) with ``Box(-1, 1, 2)`` torques."""

    name = "reacher"

    def __init__(self, version: int = 5, success_threshold: float = 0.02, **kw):
        if version not in (4, 5):
            raise ValueError(f"reacher: version must be 4 or 5, got {version}")
        self.version = int(version)
        self.env_id = f"Reacher-v{self.version}"
        self.success_threshold = float(success_threshold)
        if self.version == 4:
            import warnings
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                super().__init__(**kw)
        else:
            super().__init__(**kw)
        self.action_dim = 2
        self.action_low, self.action_high = -np.ones(2), np.ones(2)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.obs_names = ["cos_q0", "cos_q1", "sin_q0", "sin_q1", "target_x", "target_y", "qvel0", "qvel1",
                          "tip_minus_target_x", "tip_minus_target_y"] + (["tip_minus_target_z"] if version == 4 else [])

    def env_kwargs(self) -> dict:
        return {"version": self.version, **self.make_kw}

    def sample_action(self, rng) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=2)

    def sample_goal(self, rng=None) -> np.ndarray:
        """Reacher's target is inside the observation; the goal vector is the zero vector."""
        return np.zeros(self.obs_dim)

    @property
    def cost_weights(self) -> np.ndarray:
        """Only the fingertip-minus-target components count (the goal is their zero)."""
        w = np.zeros(self.obs_dim)
        w[8:] = 1.0
        return w

    @property
    def constant_dims(self) -> tuple:
        """Entries that never change within an episode: the target (it never moves) and v4's
        fingertip-minus-target z (always 0)."""
        return (4, 5) if self.version == 5 else (4, 5, 10)

    @property
    def planning_weights(self) -> np.ndarray:
        """Positive per-dimension weights of the planners' L1 cost (goal: the zero vector).

        The fingertip-minus-target entries carry the cost (1); everything else 1e-3 (the
        weighted-coordinates trick needs positive weights). Why so little on the joint
        velocities: the arm is fast (full torque reaches 36 rad/s in 10 steps of 0.02 s), so a
        velocity weight of 0.01 costs more than the fingertip distance (at most about 0.4) and
        a planner keeps the arm still. Measured, MPPI on the true simulator (:class:`SimulatorModel`),
        seeds 0-3, 50 steps, return = -sum of distances: velocity weight 0.01 and horizon 5
        -11.8 (uniform random actions -10.2, zero torque -13.1); 1e-3, H=5 -5.6; 1e-3, H=10 -1.6.
        """
        w = np.full(self.obs_dim, 1e-3)
        w[8:10] = 1.0
        if self.obs_dim == 11:
            w[10] = 1e-3  # v4's z entry: always 0
        return w

    def set_state(self, obs) -> np.ndarray:
        """Set joint angles, target and joint velocities from an observation."""
        o = np.asarray(obs, dtype=np.float64).reshape(self.obs_dim)
        qpos = np.array([np.arctan2(o[2], o[0]), np.arctan2(o[3], o[1]), o[4], o[5]])
        qvel = np.array([o[6], o[7], 0.0, 0.0])
        self.env.set_state(qpos, qvel)
        return np.asarray(self.env._get_obs(), dtype=np.float32)

    def transition(self, obs, action) -> np.ndarray:
        """The next observation from ``obs`` under ``action`` (clipped to the box): ``set_state``
        and the physics of ``step`` without its checks and reward (float64; for
        :class:`SimulatorModel`, which calls it once per sampled row)."""
        self.set_state(obs)
        self.env.do_simulation(np.clip(action, -1.0, 1.0), self.env.frame_skip)
        return np.asarray(self.env._get_obs(), dtype=np.float64)

    def render(self):
        """An RGB image of the two-link arm (top view, +-0.25 m) and the target."""
        o = self._current_obs()
        q0, q1 = np.arctan2(o[2], o[0]), np.arctan2(o[3], o[1])
        c = Canvas(self.render_size, 0.5)
        base = np.array([0.25, 0.25])
        elbow = base + 0.1 * np.array([np.cos(q0), np.sin(q0)])
        tip = elbow + 0.11 * np.array([np.cos(q0 + q1), np.sin(q0 + q1)])
        c.disc(base + o[4:6], 0.009, (220, 60, 60))
        c.line(base, elbow, (60, 90, 200), width=4.0)
        c.line(elbow, tip, (60, 150, 220), width=4.0)
        c.disc(tip, 0.006, (30, 30, 30))
        return c.image

    def metrics(self, obs, goal=None) -> dict:
        """Fingertip-to-target distance (from the observation) and success below the threshold."""
        obs = np.asarray(obs, np.float64)
        dist = np.linalg.norm(obs[..., 8:], axis=-1)
        out = {"distance": dist, "success": dist < self.success_threshold}
        return {k: (v.item() if np.ndim(v) == 0 else v) for k, v in out.items()}


class SimulatorModel(torch.nn.Module):
    """A gym task's simulator as a dynamics model: ``forward(x)`` maps rows
    ``concat(y_t, u_t)`` (history 1, nn2mip's flat-window contract) to ``y_{t+1}`` by
    ``set_state(y_t)`` and ``step(u_t)`` on a private copy of ``task`` (one row at a time).

    With ``weights`` it acts in coordinates ``y' = w * y`` (as
    :func:`nn2mip.experiments.gym.weights.weighted_dynamics`). It is the oracle for the planners
    (what MPC reaches with a perfect model) and for checks of the cost; it is not
    differentiable and has no MIP (only the samplers can use it).
    """

    def __init__(self, task: GymTask, weights=None):
        super().__init__()
        if not hasattr(task, "set_state"):
            raise TypeError(f"SimulatorModel needs a task with set_state; {type(task).__name__} has none")
        self.sim = type(task)(render_mode=None, **task.env_kwargs())
        self.obs_dim, self.action_dim, self.history = task.obs_dim, task.action_dim, 1
        self.w = np.ones(self.obs_dim) if weights is None else np.asarray(weights, float).reshape(self.obs_dim)
        if not np.all(self.w > 0):
            raise ValueError(f"SimulatorModel: weights must be positive; got {weights}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rows = x.detach().double().cpu().numpy().reshape(-1, self.obs_dim + self.action_dim)
        out = np.empty((len(rows), self.obs_dim))
        fast = getattr(self.sim, "transition", None)  # Reacher: no per-row checks (about half the time)
        for i, r in enumerate(rows):
            s, a = r[:self.obs_dim] / self.w, np.clip(r[self.obs_dim:], self.sim.action_low, self.sim.action_high)
            if fast is not None:
                out[i] = fast(s, a)
            else:
                self.sim.set_state(s)
                out[i], *_ = self.sim.step(a)
        return torch.as_tensor(out * self.w, dtype=x.dtype)
