"""Memory of compiling a conv net, against its nonzeros: does it grow like the nonzeros?

Model (random weights): conv 3x3, 8 channels -> relu -> max-pool 2 -> conv 3x3, 8 channels
-> relu -> linear 10, on a 1-channel ``S x S`` image in the box [0, 1]. For each ``S`` (28 and
56 by default) a fresh child process exports the model with ``torch.export`` (not measured),
then measures ``nn2mip.compile(...)`` (lowering, the default passes, emission into CBC):

* ``peak_traced_mb``: the peak of Python and numpy/scipy allocations (``tracemalloc``), which
  holds every IR matrix, bound vector and back-substitution block;
* ``rss_growth_mb``: the growth of the process's peak resident size over the compile
  (``resource.getrusage``), which also counts torch's and CBC's own memory;
* ``ir_nonzeros`` (edge-matrix nonzeros), ``units`` (IR units), the MIP's ``vars``, ``rows``,
  ``nonzeros`` and ``binaries``;
* ``dense_edge_mb``: what the edge matrices would take stored dense (rows x columns x 8 bytes),
  the figure a dense lowering would need at least.

The last line (``{"case": "scaling"}``) gives, for the largest size over the smallest, the
ratio of each memory figure next to the ratio of nonzeros and of the dense size.

    python bench/conv_memory.py                 # sizes 28 and 56
    python bench/conv_memory.py --sizes 28 56 84
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time


def child(size: int, seed: int) -> dict:
    import tracemalloc

    import numpy as np
    import scipy.sparse as sp
    import torch
    from torch import nn

    import nn2mip

    torch.manual_seed(seed)
    side = ((size - 2) // 2 - 2)
    model = nn.Sequential(nn.Conv2d(1, 8, 3), nn.ReLU(), nn.MaxPool2d(2), nn.Conv2d(8, 8, 3), nn.ReLU(),
                          nn.Flatten(), nn.Linear(8 * side * side, 10)).double().eval()
    ep = torch.export.export(model, (torch.zeros(1, 1, size, size, dtype=torch.float64),))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    t0 = time.perf_counter()
    prog = nn2mip.compile(ep, input_bounds=(0.0, 1.0))
    seconds = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    g = prog.graph
    edges = [g.weight(p, n) for n in g.topo() if g.op(n) == "affine" for p in g.parents(n)]
    x = np.random.default_rng(seed).uniform(0, 1, size * size)
    with torch.no_grad():
        want = model(torch.tensor(x.reshape(1, 1, size, size))).numpy().ravel()
    s = g.summary()
    return dict(case="compile", size=size, seconds=round(seconds, 2), peak_traced_mb=round(peak / 2**20, 2),
                rss_growth_mb=round((rss1 - rss0) / 1024, 1), ir_nonzeros=s.nonzeros,
                units=int(sum(g.node(n)["size"] for n in g.topo())), sparse_edges=sum(sp.issparse(W) for W in edges),
                dense_edges=sum(not sp.issparse(W) for W in edges),
                dense_edge_mb=round(sum(W.shape[0] * W.shape[1] for W in edges) * 8 / 2**20, 1),
                binaries=prog.stats["binaries"], vars=prog.stats["vars"], rows=prog.stats["rows"],
                mip_nonzeros=prog.stats["nonzeros"], ir_matches_torch=bool(np.allclose(g.evaluate(x), want,
                                                                                       atol=1e-9)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[28, 56])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.seed)))
        return
    print(json.dumps(dict(case="machine", python=platform.python_version(), cpus=os.cpu_count(),
                          platform=platform.platform())))
    rows = []
    for size in args.sizes:
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        out = subprocess.run([sys.executable, __file__, "--child", str(size), "--seed", str(args.seed)],
                             capture_output=True, text=True, env=env, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]))
    a, b = rows[0], rows[-1]
    print(json.dumps(dict(case="scaling", sizes=[a["size"], b["size"]],
                          peak_traced_ratio=round(b["peak_traced_mb"] / a["peak_traced_mb"], 2),
                          rss_growth_ratio=round(b["rss_growth_mb"] / max(a["rss_growth_mb"], 1e-9), 2),
                          ir_nonzeros_ratio=round(b["ir_nonzeros"] / a["ir_nonzeros"], 2),
                          mip_nonzeros_ratio=round(b["mip_nonzeros"] / a["mip_nonzeros"], 2),
                          units_ratio=round(b["units"] / a["units"], 2),
                          dense_edge_ratio=round(b["dense_edge_mb"] / a["dense_edge_mb"], 2),
                          traced_bytes_per_mip_nonzero=[round(r["peak_traced_mb"] * 2**20 / r["mip_nonzeros"])
                                                        for r in (a, b)])))


if __name__ == "__main__":
    main()
