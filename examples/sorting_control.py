"""Object sorting (reference §4, Fig. 5): one GNN trained on 2 objects, MIP-MPC vs MPPI on 2-8 objects.

The code and the options: :mod:`nn2mip.experiments.sorting.control` (``--help``).

    python examples/sorting_control.py --quick     # a smoke run (< 1 min)
    python examples/sorting_control.py             # default sizes (see --help; about an hour on 2 cores)
"""

from nn2mip.experiments.sorting.control import main

if __name__ == "__main__":
    raise SystemExit(main())
