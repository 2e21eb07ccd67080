"""Pushing with obstacles in closed loop: the MIP with exact obstacle constraints vs MPPI, CEM and
GD with a tuned penalty, at equal per-step time, on the same goals (push_t_obstacles).

The code and the options: :mod:`nn2mip.experiments.obstacles` (``--help``).

    python examples/push_obstacles.py -o results/push_obstacles --goals 40 [--quick]
"""

from nn2mip.experiments.obstacles import main

if __name__ == "__main__":
    from nn2mip.errors import run_script

    run_script(main, __file__)
