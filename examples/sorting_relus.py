"""Sorting closed loop vs the ReLUs of the GNN (paper Fig. 6's x-axis), MIP and MPPI.

The code and the options: :mod:`nn2mip.experiments.sorting.relus` (``--help``).

    python examples/sorting_relus.py results/sorting/relu8_h1_40episodes/control.json results/sorting/relu16/control.json \
"""

import sys

from nn2mip.experiments.sorting.relus import main

if __name__ == "__main__":
    sys.exit(main())
