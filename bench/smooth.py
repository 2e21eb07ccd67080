"""Smooth activations as interpolants (``approximate=``): size and accuracy against the tolerance.

Per network and tolerance: the ReLUs (binaries) the interpolants add, their pieces, the largest
realised per-layer error (from ``graph.meta["approximations"]``, always <= tol), the compile
time, the network output's largest deviation from torch on 2000 random inputs of the box (the
layer errors compound through the weights), and the solved MIP at 3 fixed inputs against the
interpolant (exactness; must be ~1e-9) and against torch.

Networks: 4->32->32->1 MLPs with tanh, sigmoid and SiLU hidden activations (seed 0, float64),
inputs in ``[-1, 1]^4``; tolerances 0.1, 0.03, 0.01, 0.003.

    python bench/smooth.py -o /tmp/smooth.json        # ~2 min on a shared core
    python bench/smooth.py --quick
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch
from torch import nn

import nn2mip

ACTS = {"tanh": nn.Tanh, "sigmoid": nn.Sigmoid, "silu": nn.SiLU}


def net(kind: str, sizes=(4, 32, 32, 1), seed: int = 0) -> nn.Sequential:
    torch.manual_seed(seed)
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), ACTS[kind]()]
    return nn.Sequential(*layers[:-1]).double().eval()


def run_one(kind: str, tol: float, points: int) -> dict:
    model = net(kind)
    t0 = time.perf_counter()
    prog = nn2mip.compile(model, input_bounds=(-1, 1), approximate={kind: tol})
    build = time.perf_counter() - t0
    recs = prog.graph.meta["approximations"]
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (2000, 4))
    with torch.no_grad():
        ref = model(torch.as_tensor(X)).numpy()
    dev = float(np.abs(prog.graph.evaluate(X) - ref).max())
    exact, vs_torch = [], []
    for x in X[:points]:
        prog.fix_inputs(x)
        sol = prog.solve(tolerances={"integer_tol": 1e-9, "infeas_tol": 1e-9})
        out = np.asarray(sol.outputs, float)
        exact.append(float(np.abs(out - prog.graph.evaluate(x)).max()))
        with torch.no_grad():
            vs_torch.append(float(np.abs(out - model(torch.as_tensor(x[None])).numpy()[0]).max()))
    return {"activation": kind, "tolerance": tol, "binaries": int(prog.stats["binaries"]),
            "relus": sum(r["relus"] for r in recs), "pieces": sum(r["pieces"] for r in recs),
            "max_layer_error": max(r["max_error"] for r in recs), "build_s": round(build, 3),
            "output_dev_vs_torch": dev, "mip_vs_interpolant": max(exact), "mip_vs_torch": max(vs_torch)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output")
    ap.add_argument("--quick", action="store_true", help="tanh only, two tolerances, one point")
    args = ap.parse_args(argv)
    kinds = ["tanh"] if args.quick else list(ACTS)
    tols = [0.1, 0.01] if args.quick else [0.1, 0.03, 0.01, 0.003]
    nn2mip.compile(net("tanh", (2, 2, 1)), input_bounds=(-1, 1), approximate={"tanh": 0.1})  # imports, warm
    rows = [run_one(k, t, 1 if args.quick else 3) for k in kinds for t in tols]
    out = {"bench": "smooth", "python": platform.python_version(), "torch": torch.__version__, "rows": rows}
    text = json.dumps(out, indent=1)
    print(text)
    if args.output:
        with open(args.output, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
