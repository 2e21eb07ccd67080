"""Model-free RL baselines (stable-baselines3 PPO and SAC) at the model-based pipeline's budget.

The paper compares MIP-MPC with PPO and SAC given the same number of environment
interactions as the dynamics model's training data. Here:

* :class:`RLTaskEnv` turns an nn2mip task into an RL environment (below);
* :func:`train_rl` trains ``"ppo"`` or ``"sac"`` for ``budget`` environment transitions
  (default: the task's dataset size, ``nn2mip.envs.spec(task).transitions``) and can save
  the policy with SB3's own ``save`` into a results directory;
* :func:`evaluate_policy` runs the policy in the MPC loop of :mod:`nn2mip.control.mpc`
  (through :class:`PolicyPlanner`), so its per-episode logs and summary have exactly the
  format of the MPC planners' and tables line up (same seeds, same goals).

**Algorithms per task.** PPO: every task. SAC needs a continuous action space, so it
runs on pushing (``push_t``), rope, sorting and Reacher, but not on CartPole-v1, whose
action is discrete (push left / right); asking for it raises :class:`RLBaselineError`,
as the paper reports no SAC result for CartPole.

**The RL environment** (:class:`RLTaskEnv`; settings per task in :data:`TASK_SETTINGS`):

* goal-conditioned push tasks (``push_t``, ``rope``, ``sorting``): the observation is
  ``concat(obs, goal) / obs_scale`` (``obs_scale``: default the workspace side, so values
  are about 0..1); the reward is ``-reward_scale * d`` where ``d`` is the task's
  ``metrics(obs, goal)["distance"]`` (the mean keypoint distance to the goal, in
  workspace units; ``reward_scale`` 0.01 in training, 1 by default in the class); an
  episode is a fixed number of pushes (``episode_steps``, 10 like the MPC runs) and ends
  early when the task reports success. The goal is drawn at every reset.
* CartPole-v1: the observation as is; reward +1 per step, episodes end when the pole
  falls (gymnasium's rule) or after 500 steps -- CartPole-v1's own reward and limit.
* Reacher: the observation as is (the target is part of it); reward ``-d`` with ``d``
  the fingertip-to-target distance; 50 steps per episode (Reacher's own limit).
* continuous actions are rescaled: the agent acts in ``[-1, 1]^A``, mapped linearly to
  the task's action box (SB3 clips PPO's Gaussian samples to the space, and SAC squashes
  with tanh, so both need a unit box to explore sensibly).

**Sorting variations.** The observation has one position per object, so its size is fixed
by the variation (``n_colors`` x ``n_per_color``, the task's ``env_kwargs``) and a policy is
trained per variation, as in the paper; :func:`task_tag` names it (``sorting2x2``) in the
saved file's name, so the variations' policies never collide.

**Saved policies** are SB3 zip files (``<task>_<algo>_<budget>_seed<seed>.zip``, ``<task>`` being
:func:`task_tag`) with a JSON sidecar (task, algo, settings, budget). :func:`load_policy` reads them with SB3's own loader
(``PPO.load`` / ``SAC.load``); SB3 loads the tensors with ``torch.load(weights_only=True)``
but deserialises some hyperparameters with cloudpickle, so load only zip files you made
yourself (they are the user's own artifacts, like the results directory).

stable-baselines3 is the optional extra ``rl``: ``pip install -e '.[rl]'``. It is
imported only when a function here needs it.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import gymnasium as gym
import numpy as np

from nn2mip.control.base import Planner
from nn2mip.errors import Nn2mipError
from nn2mip.fileio import atomic_path, check_writable

__all__ = ["RLBaselineError", "MissingExtraError", "RLSettings", "TASK_SETTINGS", "ALGOS", "RLTaskEnv",
           "PolicyPlanner", "train_rl", "evaluate_policy", "save_policy", "load_policy", "sb3", "sb3_missing", "task_tag",
           "machine_info"]

ALGOS = ("ppo", "sac")


def machine_info(note: str) -> dict:
    """:func:`nn2mip.experiments.machine` plus the load at start, stable-baselines3's version and
    ``note`` (how the cores were shared): the ``machine`` entry of the RL results files."""
    import os

    from nn2mip.experiments.common import machine

    return {**machine(), "load_average_at_start": list(os.getloadavg()), "stable_baselines3": sb3().__version__,
            "note": note}


class RLBaselineError(Nn2mipError, ValueError):
    """An RL baseline asked for something it cannot do (unknown task/algo, SAC on a discrete task)."""


class MissingExtraError(Nn2mipError, ImportError):
    """An optional dependency that is not installed; the message names the extra to install."""


def sb3():
    """The ``stable_baselines3`` module, or :class:`MissingExtraError` naming the ``rl`` extra."""
    try:
        import stable_baselines3
    except ImportError as exc:
        raise MissingExtraError("the RL baselines need stable-baselines3, which is not installed; install "
                                "the 'rl' extra: pip install -e '.[rl]'") from exc
    return stable_baselines3


def sb3_missing() -> str | None:
    """For scripts: None when stable-baselines3 imports, else the message naming the ``rl`` extra
    (the script prints it and exits with 2)."""
    try:
        sb3()
    except MissingExtraError as exc:
        return str(exc)
    return None


@dataclass(frozen=True)
class RLSettings:
    """How a task becomes an RL environment (see the module docstring)."""

    episode_steps: int  # actions per episode (time limit)
    goal_in_obs: bool  # append the goal to the observation
    obs_scale: float | None = 1.0  # observation (and goal) divided by this; None: the task's workspace
    reward: str = "distance"  # "distance": -reward_scale * metrics distance; "alive": +1 per step
    reward_scale: float = 1.0


TASK_SETTINGS: dict[str, RLSettings] = {
    "push_t": RLSettings(10, True, None, "distance", 0.01),
    "rope": RLSettings(10, True, None, "distance", 0.01),
    "sorting": RLSettings(10, True, None, "distance", 0.01),
    "cartpole": RLSettings(500, False, 1.0, "alive"),
    "reacher": RLSettings(50, False, 1.0, "distance", 1.0),
}


def _task_name(task: str) -> str:
    from nn2mip.envs import spec

    name = spec(task).name
    if name not in TASK_SETTINGS:
        raise RLBaselineError(f"no RL settings for task {name!r}; known: {', '.join(sorted(TASK_SETTINGS))}")
    return name


def _settings(task: str, overrides: dict | None) -> RLSettings:
    s = TASK_SETTINGS[_task_name(task)]
    return _override(s, overrides)


def _override(s: RLSettings, overrides: dict | None) -> RLSettings:
    unknown = set(overrides or {}) - set(asdict(s))
    if unknown:
        raise RLBaselineError(f"unknown RL setting(s) {sorted(unknown)}; the settings are {sorted(asdict(s))}")
    return replace(s, **overrides) if overrides else s


class RLTaskEnv(gym.Env):
    """An nn2mip task as an RL environment: goal in the observation, a distance (or alive)
    reward, a fixed episode length and unit-box actions (see the module docstring).

    Args:
        task_env: an nn2mip :class:`~nn2mip.envs.TaskEnv` (``nn2mip.envs.make(name)``).
        settings: an :class:`RLSettings`; default: the task's :data:`TASK_SETTINGS` entry with
            ``reward_scale=1``, so the reward is exactly minus the task's distance (training
            uses the ``TASK_SETTINGS`` entries themselves).
    """

    metadata = {"render_modes": []}

    def __init__(self, task_env, settings: RLSettings | None = None):
        self.task = task_env
        if settings is None:
            settings = replace(TASK_SETTINGS.get(task_env.name) or RLSettings(10, True, None), reward_scale=1.0)
        self.settings = settings
        # None: the workspace side, so push-task positions become numbers of about 0..1
        self.obs_scale = float(settings.obs_scale if settings.obs_scale is not None
                               else getattr(task_env, "workspace", 1.0))
        n = task_env.obs_dim * (2 if self.settings.goal_in_obs else 1)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        self.discrete = task_env.discrete_actions is not None
        if self.discrete:
            self.action_space = gym.spaces.Discrete(len(task_env.discrete_actions))
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(task_env.action_dim,), dtype=np.float32)
        self._t = 0
        self._goal = None

    # -- the maps between the task and the agent (also used by PolicyPlanner) ------------------
    def observation(self, obs, goal) -> np.ndarray:
        """The agent's observation of task observation ``obs`` with goal ``goal``."""
        obs = np.asarray(obs, np.float64).reshape(-1)
        if self.settings.goal_in_obs:
            obs = np.concatenate([obs, np.asarray(goal, np.float64).reshape(-1)])
        return (obs / self.obs_scale).astype(np.float32)

    def task_action(self, action) -> np.ndarray:
        """The task's action (its units and box) of an agent's action."""
        if self.discrete:
            return np.array([float(self.task.discrete_actions[int(np.asarray(action).reshape(-1)[0])])])
        a = np.clip(np.asarray(action, np.float64).reshape(-1), -1.0, 1.0)
        lo, hi = self.task.action_low, self.task.action_high
        return lo + (a + 1.0) * 0.5 * (hi - lo)

    def reward(self, obs, goal) -> float:
        """``+1`` ("alive") or ``-reward_scale * metrics(obs, goal)["distance"]``."""
        if self.settings.reward == "alive":
            return 1.0
        return -self.settings.reward_scale * float(self.task.metrics(obs, goal)["distance"])

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.task.reset(seed=seed, options=options)
        self._goal = np.asarray(self.task.goal, np.float64)
        self._t = 0
        return self.observation(obs, self._goal), info

    def step(self, action):
        obs, _, terminated, truncated, info = self.task.step(self.task_action(action))
        self._t += 1
        reward = self.reward(obs, self._goal)
        truncated = bool(truncated) or self._t >= self.settings.episode_steps
        return self.observation(obs, self._goal), reward, bool(terminated), truncated, info


class PolicyPlanner(Planner):
    """A trained SB3 policy behind the planner interface (``plan(history, goal)``), so the MPC
    loop of :mod:`nn2mip.control.mpc` runs it and logs it like any planner. It plans one
    action (horizon 1) from the newest state, deterministically."""

    def __init__(self, policy, rl_env: RLTaskEnv, name: str = "rl"):
        task = rl_env.task
        super().__init__(policy, horizon=1, state_dim=task.obs_dim, action_dim=task.action_dim, history=1,
                         action_low=task.action_low, action_high=task.action_high,
                         action_values=task.discrete_actions)
        self.name = name
        self.rl_env = rl_env

    def _plan(self, states, actions, goal):
        t0 = time.perf_counter()
        action, _ = self.model.predict(self.rl_env.observation(states[-1], goal), deterministic=True)
        self.last_stats = {"seconds": time.perf_counter() - t0}
        return self.rl_env.task_action(action)[None]


def _tqdm_callback(total: int, desc: str):
    """An SB3 callback showing a tqdm bar over environment steps (SB3's own bar needs ``rich``)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class TqdmBar(BaseCallback):
        def _on_training_start(self):
            self.bar = tqdm(total=total, desc=desc, unit="step", leave=False)

        def _on_step(self):
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self):
            self.bar.close()

    return TqdmBar()


def _rollout_length(budget: int, longest: int = 2048) -> int:
    """PPO's rollout length: at most ``longest`` (SB3's default) and dividing the budget into
    whole rollouts where possible, since PPO stops only after a whole rollout (50,000 ->
    25 x 2000; 256 -> 1 x 256)."""
    k = math.ceil(max(budget, 2) / longest)
    return max(math.ceil(budget / k), 2)


def _batch_size(n_steps: int) -> int:
    """A minibatch size near SB3's 64 that divides the rollout (no truncated minibatch)."""
    for b in list(range(64, 31, -1)) + list(range(65, 129)):
        if n_steps % b == 0:
            return b
    return min(64, n_steps)


def _make_algo(algo: str, env, seed: int, budget: int, **kw):
    algo = algo.lower()
    if algo not in ALGOS:
        raise RLBaselineError(f"unknown RL algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    if algo == "sac" and isinstance(env.action_space, gym.spaces.Discrete):
        raise RLBaselineError("SAC needs a continuous action space; CartPole-v1's action is discrete "
                              "(push left / right), so use algo='ppo' there (the paper has no SAC result "
                              "for CartPole either)")
    sb = sb3()
    if algo == "ppo":
        n_steps = kw.pop("n_steps", _rollout_length(budget))
        batch = kw.pop("batch_size", _batch_size(n_steps))
        return sb.PPO("MlpPolicy", env, n_steps=n_steps, batch_size=batch, seed=seed, device="cpu", verbose=0, **kw)
    kw.setdefault("learning_starts", min(100, max(budget // 4, 1)))
    return sb.SAC("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kw)


def train_on_env(env: gym.Env, algo: str, budget: int, seed: int = 0, progress: bool = True, desc: str = "",
                 threads: int | None = 1, **algo_kwargs):
    """Train ``algo`` on any gymnasium ``env`` for ``budget`` steps; returns the SB3 model with
    ``model.num_timesteps`` the steps actually taken (PPO stops after whole rollouts, see
    :func:`_rollout_length`).

    ``threads``: torch threads during training (restored after; None leaves them). One is
    the default: these networks are tiny, and on a busy machine several threads made SAC
    16 times slower here (80 s instead of 5 s for 256 steps on 2 shared cores)."""
    import torch

    if budget < 1:
        raise RLBaselineError(f"budget must be a positive number of environment steps; got {budget}")
    model = _make_algo(algo, env, seed, int(budget), **algo_kwargs)
    cb = _tqdm_callback(int(budget), desc or algo) if progress else None
    old = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        model.learn(total_timesteps=int(budget), callback=cb, progress_bar=False)
    finally:
        torch.set_num_threads(old)
    return model


def train_rl(task: str, algo: str, budget: int | None = None, seed: int = 0, progress: bool = True,
             out_dir=None, force: bool = False, settings: dict | None = None, env_kwargs: dict | None = None,
             **algo_kwargs):
    """Train an RL baseline on ``task`` for ``budget`` environment transitions; return the policy.

    Args:
        task: ``push_t`` (``pushing``), ``rope``, ``sorting``, ``cartpole`` or ``reacher``.
        algo: ``"ppo"`` or ``"sac"`` (SAC: continuous tasks only, see the module docstring).
        budget: environment transitions; default the task's dataset size
            (``nn2mip.envs.spec(task).transitions``), the model-based pipeline's budget.
        seed: seeds SB3 (networks, sampling) and the environment's resets.
        progress: a tqdm bar over steps.
        out_dir: if given, save ``<task>_<algo>_<budget>_seed<seed>.zip`` (SB3 format) and a
            JSON sidecar there (``force`` to overwrite).
        settings: overrides of :data:`TASK_SETTINGS` fields (e.g. ``{"episode_steps": 20}``).
        env_kwargs: constructor arguments of the task (``nn2mip.envs.make``).
        algo_kwargs: passed to SB3's ``PPO`` / ``SAC`` constructor (hyperparameters).

    Returns:
        The SB3 model, with ``nn2mip_info`` (task, algo, seed, budget, interactions, seconds,
        settings) attached; :func:`evaluate_policy` reads its settings from there.
    """
    from nn2mip.envs import make

    name = _task_name(task)
    algo = algo.lower()
    s = _settings(name, settings)
    budget = int(budget if budget is not None else _default_budget(name))
    paths = _policy_paths(out_dir, task_tag(name, env_kwargs), algo, seed, budget) if out_dir is not None else None
    if paths is not None:
        for p in paths:
            check_writable(p, force)
    env = RLTaskEnv(make(name, **(env_kwargs or {})), s)
    t0 = time.perf_counter()
    model = train_on_env(env, algo, budget, seed=seed, progress=progress, desc=f"{algo} {name}", **algo_kwargs)
    model.nn2mip_info = {"task": name, "algo": algo, "seed": seed, "budget": budget,
                         "interactions": int(model.num_timesteps), "train_seconds": time.perf_counter() - t0,
                         "settings": asdict(replace(s, obs_scale=env.obs_scale)), "env_kwargs": dict(env_kwargs or {}),
                         # hyperparameters other than SB3's defaults (for the record; not used when loading)
                         "algo_kwargs": {k: v if isinstance(v, (int, float, str, bool, type(None))) else repr(v)
                                         for k, v in algo_kwargs.items()},
                         "sb3_version": sb3().__version__}
    if paths is not None:
        save_policy(model, paths[0], force=force)
    return model


def _default_budget(name: str) -> int:
    from nn2mip.envs import spec

    return spec(name).transitions


def task_tag(task: str, env_kwargs: dict | None = None) -> str:
    """The task's name in saved file names: the task itself, or for sorting with its variation
    (``sorting2x1``, ``sorting3x2``; defaults those of :class:`~nn2mip.envs.sorting.SortingEnv`),
    whose observation size differs, so each variation has its own policy."""
    name = _task_name(task)
    if name != "sorting":
        return name
    kw = env_kwargs or {}
    return f"sorting{int(kw.get('n_colors', 2))}x{int(kw.get('n_per_color', 1))}"


def _policy_paths(out_dir, name, algo, seed, budget) -> tuple[Path, Path]:
    base = Path(out_dir) / policy_filename(name, algo, seed, budget)[:-4]
    return base.with_suffix(".zip"), base.with_suffix(".json")


def policy_filename(task: str, algo: str, seed: int, budget: int) -> str:
    """``<task>_<algo>_<budget>_seed<seed>.zip``: runs at other budgets never collide."""
    return f"{task}_{algo}_{int(budget)}_seed{int(seed)}.zip"


def save_policy(model, path, force: bool = False) -> Path:
    """Save an SB3 model atomically with SB3's ``save`` (``path`` ends in ``.zip``) and its
    ``nn2mip_info`` as a JSON sidecar beside it."""
    path = Path(path)
    if path.suffix != ".zip":
        raise RLBaselineError(f"an SB3 policy file must end in .zip; got {path}")
    side = path.with_suffix(".json")
    check_writable(side, force)
    with atomic_path(path, force=force, suffix=".zip") as tmp:
        model.save(str(tmp))
    with atomic_path(side, force=True) as tmp:
        tmp.write_text(json.dumps(getattr(model, "nn2mip_info", {}), indent=1))
    return path


def load_policy(path):
    """Load a policy saved by :func:`save_policy` with SB3's loader (your own files only; see
    the module docstring); its sidecar's info is attached as ``nn2mip_info``."""
    path = Path(path)
    side = path.with_suffix(".json")
    if not side.exists():
        raise RLBaselineError(f"{side} is missing: it says which task/algo/settings {path.name} was trained "
                              "with; save policies with nn2mip.baselines.rl.save_policy")
    info = json.loads(side.read_text())
    cls = {"ppo": sb3().PPO, "sac": sb3().SAC}[info["algo"]]
    model = cls.load(str(path), device="cpu")
    model.nn2mip_info = info
    return model


def evaluate_policy(task: str, policy, episodes: int = 10, goals=None, seed: int = 0, steps: int | None = None,
                    settings: dict | None = None, out=None, force: bool = False, progress: bool = True,
                    name: str | None = None, env_kwargs: dict | None = None) -> dict:
    """Run ``policy`` for ``episodes`` episodes in the MPC loop (seeds ``seed, seed+1, ...``).

    The initial states and (when ``goals`` is None) the goals are those an MPC run with the
    same ``seed`` gets (:func:`nn2mip.control.mpc.run_episodes`), and the result has its
    format: ``{"meta", "episodes": [episode logs], "summary"}`` (``summary`` from
    :func:`nn2mip.control.mpc.summarize`, plus ``length_mean``: steps per episode, which
    is the return for CartPole). ``steps``: the episode length, default the task's
    ``episode_steps``. The policy's training settings (``policy.nn2mip_info``) are used
    unless ``settings`` overrides them. ``out``: a JSON path written after every episode.
    """
    from nn2mip.control.mpc import run_episodes
    from nn2mip.envs import make

    info = getattr(policy, "nn2mip_info", {})
    tname = _task_name(task)
    if info.get("task") not in (None, tname):
        raise RLBaselineError(f"this policy was trained on {info['task']!r}, not {tname!r}")
    base = RLSettings(**info["settings"]) if "settings" in info else TASK_SETTINGS[tname]
    s = _override(base, settings)
    env_kw = env_kwargs if env_kwargs is not None else info.get("env_kwargs", {})
    rl_env = RLTaskEnv(make(tname, **env_kw), s)
    planner = PolicyPlanner(policy, rl_env, name=name or info.get("algo", "rl"))
    meta = {"task": tname, "planner": planner.name, **{k: v for k, v in info.items() if k != "task"}}
    res = run_episodes(rl_env.task, planner, episodes=episodes, steps=steps or s.episode_steps, seed=seed,
                       goals=goals, out=out, force=force, meta=meta, progress=progress)
    res["summary"]["length_mean"] = float(np.mean([len(e["steps"]) for e in res["episodes"]]))
    if out is not None:
        from nn2mip.control.mpc import write_log
        write_log(out, res, force=True)
    return res


def _episode_rows(res: dict) -> list[dict]:
    """The per-episode final metrics of an evaluation (what tables need; not the step logs)."""
    return [{"seed": e["seed"], "length": len(e["steps"]), "metrics": e["metrics"],
             "initial_metrics": e["initial_metrics"]} for e in res["episodes"]]


def run_case(case: dict) -> dict:
    """Train and evaluate one RL baseline: a sweep case for :func:`nn2mip.experiments.sweep.run_sweep`.

    Case keys: ``task``, ``algo``, ``seed``; optional ``budget`` (default: the task's
    dataset size), ``episodes`` (10), ``eval_seed`` (0: the MPC runs' seeds and goals),
    ``policy_dir`` (save the SB3 zip there; an unfinished case that is run again overwrites
    its own file), ``settings``, ``env_kwargs`` (the task's, e.g. a sorting variation's
    ``{"n_colors": 2, "n_per_color": 2}``) and ``algo_kwargs``. Returns the training info, the
    evaluation summary and per-episode final metrics (JSON-able).
    """
    unknown = set(case) - {"task", "algo", "seed", "budget", "episodes", "eval_seed", "policy_dir", "settings",
                           "env_kwargs", "algo_kwargs"}
    if unknown:
        raise RLBaselineError(f"unknown RL case key(s) {sorted(unknown)}")
    policy = train_rl(case["task"], case["algo"], budget=case.get("budget"), seed=int(case.get("seed", 0)),
                      progress=False, settings=case.get("settings"), env_kwargs=case.get("env_kwargs"),
                      **(case.get("algo_kwargs") or {}))
    if case.get("policy_dir"):
        i = policy.nn2mip_info
        save_policy(policy, Path(case["policy_dir"]) / policy_filename(task_tag(i["task"], i["env_kwargs"]), i["algo"],
                                                                       i["seed"], i["budget"]), force=True)
    res = evaluate_policy(case["task"], policy, episodes=int(case.get("episodes", 10)),
                          seed=int(case.get("eval_seed", 0)), progress=False)
    return {"info": policy.nn2mip_info, "summary": res["summary"], "episodes": _episode_rows(res)}
