"""Rope closed loop: MIP-MPC vs MPPI on the rope spectrum models, beside PPO (paper Fig. 5, rope).

The code and the options: :mod:`nn2mip.experiments.gym.rope` (``--help``).

    python examples/rope_control.py --quick       # a smoke run
    python examples/rope_control.py               # the committed scale
"""

import sys

from nn2mip.experiments.gym.rope import main

if __name__ == "__main__":
    sys.exit(main())
