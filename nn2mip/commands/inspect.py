"""``nn2mip inspect``: show a model's IR before and after each pass, and the summary."""

from __future__ import annotations

import argparse

import numpy as np


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("inspect", help="show a model's IR before and after each pass",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", metavar="MODEL", help="an nn2mip checkpoint or a torch.export program (.pt2)")
    p.add_argument("--input-bounds", metavar="LO,HI|FILE.npy",
                   help="bounds of the concatenated input ('LO,HI' scalars or a .npy of shape (2, n)); default: "
                        "from the checkpoint's data ranges and action range when recorded")
    p.add_argument("--summary-only", action="store_true", help="print only the before/after summary")
    p.add_argument("--passes", metavar="PIPELINE", default="default",
                   help="the pass pipeline, run to a fixpoint: comma-separated pass names with optional options, "
                        "e.g. 'drop_zero,fold_identity,interval_bounds(reset=True)'; 'default' is the default "
                        "pipeline (default: %(default)s). Built-in passes: drop_zero, fold_identity, "
                        "interval_bounds, stable_relu, symbolic_bounds, lp_bounds, plus plugins' (nn2mip.passes)")
    p.set_defaults(func=run)


def run(args) -> int:
    from nn2mip.checkpoint import load_model
    from nn2mip.commands.export import parse_bounds
    from nn2mip.lowering import find_frontend
    from nn2mip.pipeline import PassManager, build_pipeline

    pipeline = build_pipeline(args.passes)  # a typo fails before the model loads
    model, _meta = load_model(args.model)
    fe = find_frontend(model)
    graph = fe.lower(model)
    if args.input_bounds is not None:
        lo, hi = parse_bounds(args.input_bounds, "--input-bounds", graph.input_size)
        graph.set_input_bounds(np.asarray(lo, float), np.asarray(hi, float))
    else:
        window = _meta_window_bounds(_meta, graph.input_size)
        if window is not None:
            print("input bounds from the checkpoint's metadata (data ranges + 10%, action range)")
            graph.set_input_bounds(*window)
    graph.lint()
    first = graph.copy()
    if not args.summary_only:
        print(f"== lowered by frontend {fe.name!r}")
    pm = PassManager(pipeline, record=not args.summary_only)
    with np.errstate(invalid="ignore"):  # interval arithmetic on infinite bounds
        graph, _ = pm.run(graph)
    if not args.summary_only:
        print(pm.format_log())
    print()
    print(graph.summary(before=first, title=f"summary of {args.model}"))
    if args.input_bounds is None and graph.summary().unbounded_relu:
        print("note: without --input-bounds ReLU units have no finite bounds; stable units cannot be found")
    return 0


def _meta_window_bounds(meta: dict, input_size: int):
    """Bounds of the history window from a checkpoint's metadata, or None."""
    from nn2mip.commands.export import _meta_bounds

    n, m, h = meta.get("obs_dim"), meta.get("action_dim"), int(meta.get("history") or 1)
    if n is None or m is None or h * (n + m) != input_size:
        return None
    sb = _meta_bounds(meta, int(n))
    alo, ahi = meta.get("action_low"), meta.get("action_high")
    if sb is None or alo is None or ahi is None:
        return None
    alo = np.broadcast_to(np.asarray(alo, float), (int(m),))
    ahi = np.broadcast_to(np.asarray(ahi, float), (int(m),))
    return np.concatenate([np.tile(sb[0], h), np.tile(alo, h)]), np.concatenate([np.tile(sb[1], h), np.tile(ahi, h)])
