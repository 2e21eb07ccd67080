"""Root LP bounds of the partition formulation against big-M, with and without LP bounds: random
4->32->32->1 ReLU nets (seeds 0-2, ``bench/formulations.py``'s), maximise the output over
[-1, 1]^4. Per formulation the LP relaxation's bound (lower is tighter), rows and binaries.

    python bench/partition_lp.py -o results/formulations/partition_lp_bounds.json     # ~1 min
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import mip

import nn2mip
from nn2mip.formulations import Partition
from nn2mip.solvers.cbc import _quiet_stdout

sys.path.insert(0, str(Path(__file__).resolve().parent))
from formulations import random_net  # noqa: E402

VARIANTS = [("bigm", "bigm"), ("partition_n2_sorted", Partition(2)), ("partition_n2_random", Partition(2, "random")),
            ("partition_n4_sorted", Partition(4)), ("partition_n32_hull", Partition(32))]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=float, default=30.0, help="bound_budget of the '+lp' rows (seconds)")
    ap.add_argument("-o", "--output")
    args = ap.parse_args(argv)
    out = {}
    for seed in range(3):
        row = {}
        for name, f in VARIANTS:
            for bb in (None, args.budget):
                prog = nn2mip.compile(random_net(seed), input_bounds=(-1, 1), formulation=f, bound_budget=bb)
                prog.model.objective = mip.maximize(prog.outputs[0] + 0)
                with _quiet_stdout():
                    st = prog.model.optimize(relax=True)
                assert st == mip.OptimizationStatus.OPTIMAL
                row[name + ("" if bb is None else "+lp")] = {"lp_bound": round(prog.model.objective_value, 5),
                                                             "rows": prog.stats["rows"],
                                                             "binaries": prog.stats["binaries"]}
        out[str(seed)] = row
    text = json.dumps(out, indent=1)
    print(text)
    if args.output:
        Path(args.output).write_text(text)


if __name__ == "__main__":
    main()
