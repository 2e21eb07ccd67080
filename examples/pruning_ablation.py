"""Our sparsifier vs L1 channel pruning at the same ReLU counts (paper Appendix C).

The code and the options: :mod:`nn2mip.experiments.ablation` (``--help``).

    python examples/pruning_ablation.py --quick
    python examples/pruning_ablation.py --quick --closed-loop
    python examples/pruning_ablation.py                # the paper's sizes (hours)
    python examples/pruning_ablation.py --tasks push_t --spectrum runs/push_exp/spectrum         --data runs/push_exp/push_t.npz --name push_exp --closed-loop --protocol push_experiment
"""

from nn2mip.experiments.ablation import main

if __name__ == "__main__":
    raise SystemExit(main())
