"""Pushing (Push-T): MIP-MPC vs MPPI, CEM and gradient descent on sparsified dynamics models,
with the push trust region (paper §4.2-4.3, Figs. 4b and 5). The stages, their options and
their outputs: ``python examples/push_experiment.py --help`` (the code:
:mod:`nn2mip.experiments.push`).

    python examples/push_experiment.py --quick          # a few minutes, small everything
    python examples/push_experiment.py                  # 50k pushes, 3x128, 36/24/18/15 ReLUs
"""

from nn2mip.experiments.push.cli import main

if __name__ == "__main__":
    main()
