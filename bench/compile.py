"""Compile benchmark: build time and MIP size of horizon-unrolled programs, naive vs default.

Model: an MLP 12 -> 256 -> 256 -> 256 -> 8 (state 8, action 4, history 1) with random
weights — dense (768 ReLUs) and sparsified by randomly fixing units to ID / Zero so that
36 / 24 / 18 / 15 ReLUs remain. For each model and horizon (1 / 5 / 10 / 20) it builds
the naive program (``passes=None``: no passes, static box bounds at every step) and the
default one (structural passes, bounds through time from the fixed initial state) in
the same run, then solves each with a short time limit. OMLT (Pyomo, ReluBigMFormulation)
builds the same network H times side by side when it is installed (bench env only:
``pip install omlt pyomo``).

Prints one JSON object per line: ``{"case": "build", ...}`` per build, ``{"case":
"compare", ...}`` per (model, horizon) with the ratios, and a first ``{"case": "machine"}``.

    python bench/compile.py            # full run (minutes)
    python bench/compile.py --quick    # dense + one sparse model, horizons 1 and 10
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np
import torch
from torch import nn

import nn2mip

SIZES = [12, 256, 256, 256, 8]
STATE, ACTION = 8, 4


class Gate(nn.Module):
    """Per-unit kinds (0 relu, 1 id, 2 zero), as the sparsifier produces."""

    def __init__(self, kinds):
        super().__init__()
        self.register_buffer("kinds", torch.as_tensor(kinds, dtype=torch.int64))

    def forward(self, x):
        k = self.kinds
        return torch.where(k == 0, torch.relu(x), torch.where(k == 1, x, torch.zeros_like(x)))

    def nn2mip_unit_kinds(self):
        return self.kinds.tolist()


def make_model(relus: int | None, seed: int = 0) -> nn.Sequential:
    """The benchmark MLP; ``relus`` ReLU units left in all (None: dense), the rest ID or Zero."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    hidden = SIZES[1:-1]
    layers = []
    if relus is not None:
        # spread the ReLUs over the layers, the others half identity, half zero
        per = np.full(len(hidden), relus // len(hidden))
        per[: relus % len(hidden)] += 1
    for i, (a, b) in enumerate(zip(SIZES[:-1], SIZES[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(hidden):
            if relus is None:
                layers.append(nn.ReLU())
            else:
                kinds = rng.choice([1, 2], size=b)
                kinds[rng.choice(b, size=per[i], replace=False)] = 0
                layers.append(Gate(kinds))
    return nn.Sequential(*layers).double().eval()


def build(model, horizon, passes, y0, goal, threads, time_limit, repeat=1):
    times = []
    for _ in range(max(1, repeat)):  # the minimum of a few builds: this machine is shared and noisy
        t0 = time.perf_counter()
        prog = nn2mip.compile(model, horizon=horizon, state_dim=STATE, action_dim=ACTION, state_bounds=(-1, 1),
                              action_bounds=(-1, 1), initial=y0, passes=passes)
        times.append(time.perf_counter() - t0)
    build_s = min(times)
    prog.minimize_distance(goal, norm="l1")
    stats = prog.stats
    sol = prog.solve(time_limit=time_limit, threads=threads)
    return {"build_s": round(build_s, 4), **stats, "binaries_per_step": prog.binaries_per_step,
            "solve_s": round(sol.seconds, 3), "status": sol.status,
            "objective": None if not np.isfinite(sol.objective) else sol.objective,
            "gap": None if not np.isfinite(sol.gap) else sol.gap}


def omlt_build(model: nn.Sequential, horizon: int):
    """Build ``horizon`` OMLT blocks of the network (box input bounds), linked state to state."""
    import pyomo.environ as pyo
    from omlt import OmltBlock
    from omlt.neuralnet import NetworkDefinition, ReluBigMFormulation
    from omlt.neuralnet.layer import DenseLayer, InputLayer

    linears = [m for m in model if isinstance(m, nn.Linear)]
    gates = [m for m in model if not isinstance(m, nn.Linear)]
    t0 = time.perf_counter()
    m = pyo.ConcreteModel()
    m.steps = pyo.Block(range(horizon))
    for t in range(horizon):
        net = NetworkDefinition(scaled_input_bounds={i: (-1.0, 1.0) for i in range(SIZES[0])})
        prev = InputLayer([SIZES[0]])
        net.add_layer(prev)
        for k, lin in enumerate(linears):
            W = lin.weight.detach().numpy().T
            b = lin.bias.detach().numpy()
            act = "relu" if k < len(gates) else "linear"
            layer = DenseLayer(prev.output_size, [W.shape[1]], weights=W, biases=b, activation=act)
            net.add_layer(layer)
            net.add_edge(prev, layer)
            prev = layer
        m.steps[t].nn = OmltBlock()
        m.steps[t].nn.build_formulation(ReluBigMFormulation(net))
    m.link = pyo.ConstraintList()
    for t in range(horizon - 1):
        for i in range(STATE):
            m.link.add(m.steps[t + 1].nn.inputs[i] == m.steps[t].nn.outputs[i])
    return time.perf_counter() - t0


def machine() -> dict:
    import mip
    info = {"case": "machine", "python": platform.python_version(), "platform": platform.platform(),
            "cpus": os.cpu_count(), "torch": torch.__version__, "numpy": np.__version__, "mip": mip.__version__,
            "nn2mip": nn2mip.__version__}
    try:
        import omlt
        import pyomo
        info["omlt"], info["pyomo"] = omlt.__version__, pyomo.__version__
    except ImportError as exc:
        info["omlt"] = f"not installed ({exc.name}); pip install omlt pyomo"
    return info


def emit(obj):
    print(json.dumps(obj), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="dense + one sparse model, horizons 1 and 10")
    ap.add_argument("--time-limit", type=float, default=None, help="solve time limit per build (s)")
    ap.add_argument("--no-solve", action="store_true", help="build only")
    ap.add_argument("--no-omlt", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=1, help="builds per case; the minimum time is reported")
    ap.add_argument("--horizons", type=str, default=None, help="comma list, e.g. 10 (overrides the defaults)")
    ap.add_argument("--models", type=str, default=None, help="comma list of ReLU counts or 'dense', e.g. dense,36")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    info = machine()
    emit(info)
    have_omlt = not args.no_omlt and "not installed" not in str(info["omlt"])
    horizons = [1, 10] if args.quick else [1, 5, 10, 20]
    variants = [None, 36] if args.quick else [None, 36, 24, 18, 15]
    if args.horizons:
        horizons = [int(h) for h in args.horizons.split(",")]
    if args.models:
        variants = [None if v == "dense" else int(v) for v in args.models.split(",")]
    time_limit = args.time_limit if args.time_limit is not None else (2.0 if args.quick else 5.0)
    if args.no_solve:
        time_limit = 1e-3
    rng = np.random.default_rng(args.seed)
    y0 = rng.uniform(-0.5, 0.5, STATE)
    goal = rng.uniform(-0.5, 0.5, STATE)
    # warm-up: the first compile pays imports and first-call costs that are not build time
    build(make_model(36, args.seed), 1, "default", y0, goal, 1, 1e-3)
    for relus in variants:
        model = make_model(relus, args.seed)
        name = "dense768" if relus is None else f"sparse{relus}"
        for H in horizons:
            rows = {}
            for label, passes in (("naive", None), ("default", "default")):
                r = build(model, H, passes, y0, goal, 1, time_limit, args.repeat)
                rows[label] = r
                emit({"case": "build", "model": name, "horizon": H, "build": label, "seed": args.seed,
                      "time_limit_s": time_limit, "repeat": args.repeat, **r})
            cmp_ = {"case": "compare", "model": name, "horizon": H,
                    "binaries_naive": rows["naive"]["binaries"], "binaries_default": rows["default"]["binaries"],
                    "binaries_removed": rows["naive"]["binaries"] - rows["default"]["binaries"],
                    "binaries_removed_pct": round(100 * (1 - rows["default"]["binaries"]
                                                         / max(rows["naive"]["binaries"], 1)), 1),
                    "build_s_naive": rows["naive"]["build_s"], "build_s_default": rows["default"]["build_s"]}
            # OMLT's layers have one activation per layer (no per-unit ID / Zero): dense only
            if have_omlt and relus is None:
                try:
                    o = omlt_build(model, H)
                    cmp_["omlt_build_s"] = round(o, 3)
                    cmp_["speedup_vs_omlt"] = round(o / rows["default"]["build_s"], 2)
                    cmp_["speedup_vs_omlt_naive"] = round(o / rows["naive"]["build_s"], 2)
                except Exception as exc:  # OMLT is optional: report, do not stop the benchmark
                    cmp_["omlt_error"] = f"{type(exc).__name__}: {exc}"
            emit(cmp_)
    return 0


if __name__ == "__main__":
    sys.exit(main())
