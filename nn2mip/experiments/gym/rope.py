"""Rope closed loop: MIP-MPC vs MPPI on the rope spectrum models, beside PPO (paper Fig. 5, rope).

The machinery of ``examples/gym_closed_loop.py`` with rope's settings: the spectrum of
``examples/prediction_accuracy.py --quick`` (10,000 random pushes, MLP 2x128, schedule
36/24/18/15; its cached stages under ``runs/experiments/rope/quick/`` are reused, or made
now), MPC episodes of ``--steps`` pushes with MIP and MPPI at the same per-step time on the
models chosen with ``--models`` (spectrum indices, 0 the full model), and PPO trained for
``--rl-budget`` pushes (default: the model's 10,000; the paper omits PPO on rope for its
cost: this is a small-budget PPO). The return is minus the final mean keypoint distance.

    python examples/rope_control.py --quick       # a smoke run
    python examples/rope_control.py               # the committed scale

Writes ``results/closed_loop/rope[_quick].json`` and ``.png``; resumable like gym_closed_loop.py.
Every option of gym_closed_loop.py is accepted (they override the rope defaults below).
"""

from __future__ import annotations

import sys

from nn2mip.experiments.gym.closed_loop import main as closed_loop_main

# prediction_accuracy.py --quick's rope chain (so its cached spectrum is reused) and the closed-loop scale
ROPE = ["--transitions", "10000", "--hidden", "128,128", "--schedule", "36,24,18,15", "--epochs", "40",
        "--epochs-search", "10", "--epochs-per-round", "10", "--stage-dir", "quick",
        "--episodes", "5", "--steps", "5", "--horizon", "2", "--time-limit", "1.0", "--models", "0,1,4",
        "--solver-process"]  # CBC aborted once (malloc) on a rope MIP here: a crash must not end the run
ROPE_QUICK = ["--transitions", "400", "--hidden", "16,16", "--schedule", "8", "--epochs", "2",
              "--epochs-search", "1", "--epochs-per-round", "1", "--episodes", "1", "--steps", "2",
              "--horizon", "2", "--time-limit", "0.2", "--rl-budget", "64"]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "-h" in argv or "--help" in argv:
        print(__doc__)
    base = ROPE_QUICK if "--quick" in argv else ROPE
    return closed_loop_main(["--tasks", "rope"] + base + argv)  # later options win in argparse
