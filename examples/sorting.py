"""Object sorting (reference §4, Appendix "Object Sorting"): a GNN trained on 2 objects,
sparsified, and evaluated on 2-8 objects.

The code and the options: :mod:`nn2mip.experiments.sorting.train` (``--help``).
"""

from nn2mip.experiments.sorting.train import main

if __name__ == "__main__":
    main()
