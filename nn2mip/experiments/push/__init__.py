"""Pushing (Push-T): MIP-MPC vs MPPI, CEM and gradient descent on sparsified dynamics models,
with the push trust region (paper §4.2-4.3, Figs. 4b and 5). :mod:`~nn2mip.experiments.push.cli`
holds the stages' overview and the command line (``examples/push_experiment.py``)."""
