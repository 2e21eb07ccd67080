"""Closed loop on CartPole-v1 and Reacher vs ReLUs, beside PPO / SAC (paper Appendix A, B; Fig. 5).

The code and the options: :mod:`nn2mip.experiments.gym.closed_loop` (``--help``).

    python examples/gym_closed_loop.py --quick                 # a smoke run, about a minute
    python examples/gym_closed_loop.py                         # the committed scale (see --help)
"""

from nn2mip.experiments.gym.closed_loop import main

if __name__ == "__main__":
    from nn2mip.errors import run_script

    run_script(main, __file__)
