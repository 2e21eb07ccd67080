"""The SOS1 complementarity formulation against big-M on CBC, in the same run.

Per random ReLU net (seeds 0..N-1) and sense (maximise / minimise the output over the input
box), each formulation on a freshly compiled program with the same solver settings (CBC,
``integer_tol`` 1e-8, the smallest a CBC solve with SOS sets accepts; gap 0, 60 s limit): the
status, objective, CPU seconds of the solve (CBC runs single-threaded in-process), and whether
the optima agree (1e-6). Reported as the ratio of CPU seconds sos1 / big-M per problem, and
their geometric mean.

    python bench/sos1.py -o /tmp/sos1.json            # ~5 min on a shared core
    python bench/sos1.py --quick
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time

import numpy as np
import torch
from torch import nn

import nn2mip

TOL = {"integer_tol": 1e-8, "infeas_tol": 1e-9}


def net(seed: int, sizes) -> nn.Sequential:
    torch.manual_seed(seed)
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1]).double().eval()


def solve(model, formulation: str, sense: int, limit: float) -> dict:
    prog = nn2mip.compile(model, input_bounds=(-1, 1), formulation=formulation)
    prog.model.objective = sense * prog.outputs[0]
    c0 = time.process_time()
    sol = prog.solve(tolerances=TOL, gap=0.0, time_limit=limit)
    return {"status": sol.status, "objective": sol.objective, "cpu_s": round(time.process_time() - c0, 3),
            "binaries": int(prog.stats["binaries"]), "rows": int(prog.stats["rows"])}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output")
    ap.add_argument("--quick", action="store_true", help="2 seeds of a 3-8-8-1 net")
    ap.add_argument("--time-limit", type=float, default=60.0)
    args = ap.parse_args(argv)
    sizes, seeds = ((3, 8, 8, 1), range(2)) if args.quick else ((4, 16, 16, 1), range(6))
    rows, ratios = [], []
    for seed in seeds:
        model = net(seed, sizes)
        for sense in (1, -1):
            big = solve(model, "bigm", sense, args.time_limit)
            sos = solve(model, "sos1", sense, args.time_limit)
            both = big["status"] == sos["status"] == "optimal"
            agree = both and abs(big["objective"] - sos["objective"]) <= 1e-6 * (1 + abs(big["objective"]))
            ratio = sos["cpu_s"] / max(big["cpu_s"], 1e-3)
            if both:
                ratios.append(ratio)
            rows.append({"seed": seed, "sense": sense, "bigm": big, "sos1": sos, "optima_agree": agree,
                         "cpu_ratio_sos1_over_bigm": round(ratio, 3)})
    geo = math.exp(float(np.mean(np.log(ratios)))) if ratios else None
    out = {"bench": "sos1", "net": list(sizes), "solver": "cbc", "tolerances": TOL, "python": platform.python_version(),
           "rows": rows, "geomean_cpu_ratio_sos1_over_bigm": geo,
           "all_optima_agree": all(r["optima_agree"] for r in rows)}
    text = json.dumps(out, indent=1)
    print(text)
    if args.output:
        with open(args.output, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
