"""Sorting (the multi-object pushing task): the gated InteractionGNN chain and MIP-MPC vs MPPI on it."""
