"""Object sorting: PPO and SAC on exactly the starts of the MIP / MPPI closed loop.

The code and the options: :mod:`nn2mip.experiments.rl.sorting` (``--help``).

    python examples/sorting_vs_rl.py --train-only --algos ppo --variations 2x1,3x1,2x2,3x2,2x3,2x4  # ~2-4 min each
    python examples/sorting_vs_rl.py --train-only --algos sac --variations 2x1,2x2 --sac-budget 2x2=30000  # ~1 h
    python examples/sorting_vs_rl.py --variations 2x1,3x1,2x2,3x2,2x3,2x4 --sac-budget 2x2=30000 --no-train
    python examples/sorting_vs_rl.py ... --control results/sorting/relu8_h1_40episodes/control.json --name sorting_same_starts_h1_40
    python examples/sorting_vs_rl.py --quick --out OUT                       # smoke test (tiny policies)
"""

from nn2mip.experiments.rl.sorting import main

if __name__ == "__main__":
    raise SystemExit(main())
