"""Helpers of the pushing tests: a toy system's planner setup and config, pushes near the T."""


import numpy as np

from nn2mip.experiments.push.config import Config


def toy_setup(env):
    return {"state_dim": env.obs_dim, "action_dim": env.action_dim, "history": 1,
            "action_low": env.action_low, "action_high": env.action_high, "action_values": None,
            "state_bounds": (env.state_low - 1.0, env.state_high + 1.0)}


def pushes_near_the_t(env, episodes, steps, seed=0):
    """Observations jittered around one T pose and pushes starting within 50 of its centre,
    up to 80 long: ``(obs (E, T+1, 8), actions (E, T, 4), centres (E*T, 2))``."""
    rng = np.random.default_rng(seed)
    obs = (np.tile(np.asarray(env.reset(seed=0)[0], float)[None, None], (episodes, steps + 1, 1))
           + rng.normal(0, 1, (episodes, steps + 1, 8)))
    centre = obs[:, :-1].reshape(-1, 8) @ env.center_map()[0].T
    start = centre + rng.uniform(-50, 50, centre.shape)
    actions = np.concatenate([start, start + rng.uniform(-80, 80, start.shape)], -1).reshape(episodes, steps, 4)
    return obs, actions, centre


def toy_config(episodes, solver_process=False):
    return Config(episodes=episodes, steps=2, horizon=2, time_limit=0.2, planners=("mip", "mppi"),
                     planner_options={"mppi": {"samples": 64}, "mip": {"warm_planner": "mppi", "warm_time": 0.05}},
                     solver_process=solver_process)
