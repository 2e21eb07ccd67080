"""``nn2mip demo``: the main job end to end (see :mod:`nn2mip.experiments.demo`)."""

from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser("demo", help="run the main job end to end on the embedded CBC solver",
                       description="collect data -> train a ReLU dynamics model -> sparsify it -> compile it into "
                                   "a MIP -> closed-loop MIP-MPC beside MPPI at the same time per step, on a CPU "
                                   "in a few minutes, ending with a report, a PNG and a GIF. The default task is "
                                   "object sorting (where this project's runs put the MIP ahead of MPPI); "
                                   "'nn2mip demo push' runs pushing (the two about even), 'nn2mip demo pwa' the "
                                   "sparsifier's piecewise-affine recovery.")
    p.add_argument("which", nargs="?", default="sorting", choices=["sorting", "push", "pwa"],
                   help="sorting: object sorting with a graph network (default); push: pushing a T; "
                        "pwa: piecewise-affine recovery")
    p.add_argument("--quick", action="store_true", help="a smaller run (well under a minute; what CI runs)")
    p.add_argument("--out", default=None, help="output folder (default runs/demo, runs/demo_push or results/pwa)")
    p.add_argument("--solver", default="cbc", choices=["cbc", "highs", "gurobi"])
    p.add_argument("--force", action="store_true", help="overwrite the demo's files in a --out that holds files")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    progress = not args.no_progress
    if args.which == "pwa":
        from nn2mip.experiments.demo import small_model_threads
        from nn2mip.sparsify.pwa_demo import run as run_pwa

        with small_model_threads(1):
            run_pwa(quick=args.quick, out_dir=args.out or "results/pwa", progress=progress, force=args.force)
        return 0
    if args.which == "push":
        from nn2mip.experiments.demo import run_push_demo

        run_push_demo(args.out or "runs/demo_push", quick=args.quick, force=args.force, solver=args.solver,
                      progress=progress)
        return 0
    from nn2mip.experiments.demo import run_sorting_demo

    run_sorting_demo(args.out or "runs/demo", quick=args.quick, force=args.force, solver=args.solver,
                     progress=progress)
    return 0
