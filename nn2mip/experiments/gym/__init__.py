"""Gymnasium tasks (CartPole, Reacher) and rope: MPC on sparsified models against RL baselines."""
