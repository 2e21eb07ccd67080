"""Pushing: PPO and SAC on exactly the goals of the MIP-MPC closed-loop comparison.

The code and the options: :mod:`nn2mip.experiments.rl.push` (``--help``).

    python examples/push_vs_rl.py                 # results/rl/push_same_goals.{json,png}
    python examples/push_vs_rl.py --quick --ppo P.zip --algos ppo --run RUN --out OUT   # smoke test, 2 goals
"""

from nn2mip.experiments.rl.push import main

if __name__ == "__main__":
    raise SystemExit(main())
