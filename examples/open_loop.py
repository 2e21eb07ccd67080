"""Open-loop planning across a spectrum of sparsified models (paper §4.2, Fig. 4b).

The code and the options: :mod:`nn2mip.experiments.open_loop` (``--help``).

    python examples/open_loop.py runs/push/spectrum -o results/open_loop_push [--quick]
"""

from nn2mip.experiments.open_loop import main

if __name__ == "__main__":
    from nn2mip.errors import run_script

    run_script(main, __file__)
