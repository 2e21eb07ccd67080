"""Baselines the paper compares MIP-MPC with.

* :mod:`nn2mip.baselines.rl`: model-free PPO and SAC (stable-baselines3, the ``rl`` extra)
  at the model-based pipeline's interaction budget: :func:`~nn2mip.baselines.rl.train_rl`,
  :func:`~nn2mip.baselines.rl.evaluate_policy`.
* :mod:`nn2mip.baselines.model_based_ppo`: PPO trained inside a learned CartPole dynamics
  model and evaluated in the real CartPole-v1 (paper Appendix B).

Nothing here imports stable-baselines3 until a function needs it.
"""

from nn2mip.baselines import rl
from nn2mip.baselines.rl import ALGOS, TASK_SETTINGS, evaluate_policy, load_policy, train_rl

__all__ = ["train_rl", "evaluate_policy", "load_policy", "run_case", "ALGOS", "TASK_SETTINGS"]


def run_case(case: dict) -> dict:
    """One baseline case for :func:`nn2mip.experiments.sweep.run_sweep`: ``algo`` ``"ppo"``/``"sac"`` go to
    :func:`nn2mip.baselines.rl.run_case`, ``"mb_ppo"`` (with ``task: "cartpole"``) to
    :func:`nn2mip.baselines.model_based_ppo.run_case`."""
    if case.get("algo") == "mb_ppo":
        from nn2mip.baselines import model_based_ppo

        if case.get("task", "cartpole") != "cartpole":
            raise rl.RLBaselineError(f"model-based PPO is implemented for CartPole only; got task {case['task']!r}")
        return model_based_ppo.run_case({k: v for k, v in case.items() if k not in ("algo", "task")})
    return rl.run_case(case)
