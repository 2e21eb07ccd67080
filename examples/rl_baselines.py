"""RL baselines at the model-based pipeline's interaction budget (paper §4.3 and Appendices A-B).

The code and the options: :mod:`nn2mip.experiments.rl.baselines` (``--help``).

    python examples/rl_baselines.py --quick
    python examples/rl_baselines.py                       # the paper's budgets, 3 seeds
    python examples/rl_baselines.py --model-based --cartpole-spectrum runs/cartpole/spectrum
"""

from nn2mip.experiments.rl.baselines import main

if __name__ == "__main__":
    raise SystemExit(main())
