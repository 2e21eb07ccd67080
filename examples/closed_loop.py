"""Closed-loop MPC across a spectrum of sparsified models (paper §4.3, Fig. 5).

The code and the options: :mod:`nn2mip.experiments.closed_loop` (``--help``).

    python examples/closed_loop.py runs/push/spectrum -o results/closed_loop_push [--quick]
"""

from nn2mip.experiments.closed_loop import main

if __name__ == "__main__":
    from nn2mip.errors import run_script

    run_script(main, __file__)
