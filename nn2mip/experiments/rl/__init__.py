"""The planners against reinforcement-learning policies (PPO, SAC, model-based PPO) on the same starts."""
