"""``nn2mip demo``: the main job end to end (see :mod:`nn2mip.demo`)."""

from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser("demo", help="run the main job end to end on the embedded CBC solver",
                       description="collect pushing data -> train -> sparsify -> compile -> closed-loop MIP-MPC "
                                   "(vs MPPI), on a CPU in minutes. 'nn2mip demo pwa' runs the PWA recovery "
                                   "example of the sparsifier instead.")
    p.add_argument("which", nargs="?", default="push", choices=["push", "pwa"],
                   help="push: the pushing pipeline (default); pwa: piecewise-affine recovery")
    p.add_argument("--quick", action="store_true", help="a smaller run (about a minute; what CI runs)")
    p.add_argument("--out", default=None, help="output folder (default runs/demo or results/pwa)")
    p.add_argument("--solver", default="cbc", choices=["cbc", "highs", "gurobi"])
    p.add_argument("--force", action="store_true", help="overwrite an earlier run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import torch

    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))
    if args.which == "pwa":
        from nn2mip.sparsify.pwa_demo import run as run_pwa

        run_pwa(quick=args.quick, out_dir=args.out or "results/pwa", progress=not args.no_progress, force=args.force)
        return 0
    from nn2mip.demo import run_push_demo

    run_push_demo(args.out or "runs/demo", quick=args.quick, force=args.force, solver=args.solver,
                  progress=not args.no_progress)
    return 0
