"""Qualitative closed-loop episodes (paper Fig. 5): one MIP-MPC episode per task, shown as frames.

The code and the options: :mod:`nn2mip.experiments.qualitative` (``--help``).

    python examples/qualitative.py --quick       # tiny models trained now, 2 pushes (a smoke run)
    python examples/qualitative.py               # the cached models, 10 pushes at 1 s (sorting 1.5 s)
"""

from nn2mip.experiments.qualitative import main

if __name__ == "__main__":
    from nn2mip.errors import run_script

    run_script(main, __file__)
