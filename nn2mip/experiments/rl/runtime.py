"""What every RL comparison does first: parse its command line, one torch thread, and a clear
refusal when stable-baselines3 is not installed."""

from __future__ import annotations

import sys


def rl_args(parse, argv):
    """``parse(argv)`` with torch on one thread; None (the reason printed on stderr, the caller
    exits with 2) when stable-baselines3 is missing."""
    import torch

    from nn2mip.baselines.rl import sb3_missing

    args = parse(argv)
    torch.set_num_threads(1)
    if (missing := sb3_missing()) is not None:
        print(missing, file=sys.stderr)
        return None
    return args
