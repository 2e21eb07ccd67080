"""Closed-loop data aggregation (DAgger-style) for model-based control.

A planner asks its model about the states and actions it chooses, and an optimiser (the MIP
above all) finds exactly the actions where the model is wrong in its favour: on pushing, the
MIP repeated a push the model promised would move the T and the simulator did not (the
``--diagnose`` replays). Random or region data cover those states only by chance. Aggregation closes the
loop the usual way (Ross et al. 2011's DAgger; the "on-policy data" of model-based RL):

1. run the planners in closed loop on fresh goals (seeds of their own, never the evaluation
   goals), in turn, so each planner's choices enter the data alike;
2. from every state they visit, start ``branches`` episodes: the planned action plus Gaussian
   noise, then ``env.sample_action`` pushes (the task's data distribution) — the neighbourhood
   of what the planners chose, where the model must be right for the plan to hold;
3. return everything as episodes of the dataset's fixed length, ready to append to the
   training data (``nn2mip.data.save_dataset``) and train or polish the model on.

An episode that ends early (the goal reached) is filled up to ``steps`` with
``env.sample_action`` pushes, so every episode has the dataset's length.
"""

from __future__ import annotations

import time

import numpy as np

from nn2mip.control.mpc import run_episode

# goal seeds of aggregation episodes: far from the evaluation goals (push_experiment uses 1000 + k)
AGGREGATE_SEED_OFFSET = 500_000


def _require_set_state(env) -> None:
    if not callable(getattr(env, "set_state", None)):
        raise TypeError(f"{getattr(env, 'name', type(env).__name__)}: closed-loop data aggregation restarts the "
                        "simulator at visited states and needs env.set_state(obs); this task has none "
                        "(push_t has it)")


def _continue(env, rng, obs_list: list, act_list: list, steps: int) -> None:
    """Fill an episode up to ``steps`` actions with the task's own sampled actions."""
    while len(act_list) < steps:
        a = np.asarray(env.sample_action(rng), float)
        obs, *_ = env.step(a)
        act_list.append(a)
        obs_list.append(np.asarray(obs, float))


def branch_episode(env, state, first_action, steps: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """One episode of ``steps`` actions from ``state``: ``first_action`` (clipped to the action
    box) then ``env.sample_action`` pushes. Returns ``(obs (steps + 1, obs_dim), actions
    (steps, action_dim))``."""
    _require_set_state(env)
    obs0 = np.asarray(env.set_state(state), float)
    a = np.clip(np.asarray(first_action, float), env.action_low, env.action_high)
    obs, *_ = env.step(a)
    obs_list, act_list = [obs0, np.asarray(obs, float)], [a]
    _continue(env, rng, obs_list, act_list, steps)
    return np.array(obs_list), np.array(act_list)


def closed_loop_data(env, planners: dict, episodes: int, steps: int, seed: int = 0, branches: int = 4,
                     noise: float = 10.0, progress: bool = True, say=print) -> tuple[np.ndarray, np.ndarray, dict]:
    """Aggregate closed-loop data of ``planners`` on ``env`` (see the module doc).

    Args:
        env: a task env with ``set_state(obs)`` (restart at a visited state) and ``sample_action``.
        planners: ``{name: planner}``; episode ``k`` uses planner ``k mod len(planners)``.
        episodes: closed-loop episodes in all; goal ``k`` is drawn with seed
            ``AGGREGATE_SEED_OFFSET + seed + k``.
        steps: pushes per episode (the dataset's episode length).
        branches: noisy branch episodes started at every visited state (0: none).
        noise: standard deviation of the Gaussian noise on the planned action's coordinates.

    Returns ``(obs (E, steps + 1, obs_dim), actions (E, steps, action_dim), meta)``, the
    closed-loop episodes first, ``E = episodes + branches * (planned steps)``, at most
    ``episodes * (1 + steps * branches)`` (an episode that reaches its goal early has fewer
    planned steps to branch from); ``meta`` holds
    the settings, per planner its episodes and mean final distance, and the seconds taken.
    """
    if episodes < 1 or steps < 1 or branches < 0 or noise < 0:
        raise ValueError(f"closed-loop data: need episodes >= 1, steps >= 1, branches >= 0 and noise >= 0; got "
                         f"episodes={episodes}, steps={steps}, branches={branches}, noise={noise}")
    if not planners:
        raise ValueError("closed-loop data: give at least one planner")
    _require_set_state(env)
    names = list(planners)
    rng = np.random.default_rng([seed, AGGREGATE_SEED_OFFSET])
    loop_obs, loop_act, br_obs, br_act = [], [], [], []
    finals: dict = {n: [] for n in names}
    t0 = time.perf_counter()
    for k in range(episodes):
        name = names[k % len(names)]
        seen: list = []
        log = run_episode(env, planners[name], steps=steps, seed=AGGREGATE_SEED_OFFSET + seed + k, observations=seen)
        acts = [np.asarray(r["action"], float) for r in log["steps"]]
        finals[name].append(float(log["metrics"]["distance"]))
        planned = list(acts)
        if len(acts) < steps:  # the goal was reached: the task's own pushes fill the episode up
            _continue(env, rng, seen, acts, steps)
        loop_obs.append(np.array(seen))
        loop_act.append(np.array(acts))
        for t, a in enumerate(planned):
            for _ in range(branches):
                o, u = branch_episode(env, seen[t], a + rng.normal(0.0, noise, a.shape), steps, rng)
                br_obs.append(o)
                br_act.append(u)
        if progress:
            say(f"closed-loop data: episode {k + 1}/{episodes} ({name}) distance "
                f"{log['initial_metrics']['distance']:.1f} -> {log['metrics']['distance']:.1f}, "
                f"{time.perf_counter() - t0:.0f} s")
    obs = np.array(loop_obs + br_obs, dtype=np.float32)
    actions = np.array(loop_act + br_act, dtype=np.float32)
    meta = {"collection": "nn2mip.control.aggregate.closed_loop_data (closed-loop episodes + noisy branches)",
            "aggregation": {"planners": names, "episodes": episodes, "steps": steps, "branches": branches,
                            "noise": noise, "seed": seed, "goal_seed_offset": AGGREGATE_SEED_OFFSET,
                            "closed_loop_episodes": len(loop_obs), "branch_episodes": len(br_obs),
                            "final_distance_mean": {n: float(np.mean(v)) for n, v in finals.items() if v},
                            "seconds": time.perf_counter() - t0}}
    return obs, actions, meta
