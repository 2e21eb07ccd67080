"""``nn2mip export``: compile a model file into a horizon-unrolled MIP and write .mps / .lp."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nn2mip.commands.arguments import non_negative_count, positive_count
from nn2mip.errors import Nn2mipError, ShapeError

DESCRIPTION = """\
Compile a model file into a MIP unrolled over --horizon steps and write it as .mps or .lp, for
any MIP solver.

Without --initial the file holds the dynamics constraints with the initial state free inside
--state-bounds; without --goal it has no objective. Dimensions, history and bounds default to
the checkpoint's metadata (obs_dim, action_dim, history, the action range, the data ranges
widened by 10%) when it records them; 'nn2mip inspect MODEL' shows what it records."""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("export", help="compile a model file into a horizon-unrolled MIP (.mps / .lp)",
                              description=DESCRIPTION)
    p.add_argument("model", metavar="MODEL", help="an nn2mip checkpoint, a torch.export program (.pt2) or an ONNX model (.onnx)")
    p.add_argument("--horizon", type=positive_count, help="steps to unroll; omit for a plain network (--input-bounds)")
    p.add_argument("--state-dim", type=positive_count, help="state size (default: the checkpoint's obs_dim)")
    p.add_argument("--action-dim", type=positive_count, help="action size (default: the checkpoint's action_dim)")
    p.add_argument("--history", type=positive_count, help="history window h (default: the checkpoint's, else 1)")
    p.add_argument("--state-bounds", metavar="LO,HI|FILE.npy",
                   help="box of every state: 'LO,HI' scalars or a .npy of shape (2, state_dim)")
    p.add_argument("--action-bounds", metavar="LO,HI|FILE.npy", help="box of every action, as --state-bounds")
    p.add_argument("--action-values", metavar="V1,V2,...", help="discrete actions: the allowed values")
    p.add_argument("--input-bounds", metavar="LO,HI|FILE.npy", help="plain networks: bounds of the input")
    p.add_argument("--initial", metavar="Y0", help="initial state(s): comma list or .npy ((h, state_dim))")
    p.add_argument("--initial-actions", metavar="U", help="history > 1: past actions, comma list or .npy")
    p.add_argument("--goal", metavar="G", help="goal state: comma list or .npy ((state_dim,) or (H, state_dim))")
    p.add_argument("--norm", default="l1", choices=["l1", "linf", "l2sq"], help="distance to the goal")
    p.add_argument("--passes", default="default", choices=["default", "none"],
                   help="'default': the compiler's passes (the default); 'none': the naive build")
    p.add_argument("--solver", default="cbc", choices=["cbc", "highs", "gurobi"], help="backend that writes the file")
    p.add_argument("--max-size", type=non_negative_count, default=None, metavar="N",
                   help="refuse a program whose estimated size (nonzeros + bound-propagation coefficients, which "
                        "grow with the horizon squared) is past N (default 50,000,000; 0: no limit)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar while building")
    p.add_argument("--formulation", default="bigm", metavar="NAME",
                   help="ReLU formulation: 'bigm' (default) or 'ideal' (big-M plus the ideal-formulation cuts "
                        "separated at the root LP of the written problem); 'partition': big-M plus the "
                        "partition-based rows of Tsay et al. (2021); 'sos1' and 'gurobi-max' solve in "
                        "memory only (MPS/LP files drop SOS and general constraints)")
    p.add_argument("--approximate", metavar="NAME=TOL,...",
                   help="plain networks: compile tanh / sigmoid / softplus / silu as piecewise-linear interpolants "
                        "within TOL of the function (e.g. 'tanh=0.01,sigmoid=0.01'; nn2mip.smooth)")
    p.add_argument("--bound-budget", type=float, default=None, metavar="S",
                   help="seconds of LP bound tightening (on the network, or on the horizon steps' graphs) before "
                        "writing (default: none)")
    p.add_argument("--bound-scope", choices=("horizon", "step"), default="horizon",
                   help="with --horizon and --bound-budget: tighten each step over one LP of the whole unroll "
                        "('horizon', default) or over the step's window box ('step')")
    p.add_argument("--bound-method", choices=("lp", "milp"), default="lp",
                   help="with --bound-budget: 'lp' (default), or 'milp': then MIPs over the program so far for the "
                        "units left unstable, HiGHS' proven dual bounds only (nn2mip.program.milp_bounds)")
    p.add_argument("--bound-milp-time", type=float, default=None, metavar="S",
                   help="with --bound-method milp: seconds per bound MIP (default 0.5)")
    p.add_argument("-o", "--output", required=True, help="output path ending in .mps, .lp or .mps.gz")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(func=run)


def parse_vector(text: str, what: str) -> np.ndarray:
    """A comma list (``"0.1,2,-3"``) or a ``.npy`` file path -> float array."""
    if text is None:
        return None
    if text.endswith(".npy"):
        from nn2mip.data import load_npy

        return load_npy(Path(text), what)
    try:
        return np.array([float(v) for v in text.split(",") if v.strip()], dtype=float)
    except ValueError:
        raise ShapeError(f"{what}: expected a comma-separated list of numbers or a .npy file, got {text!r}") from None


def _finite(arr, what: str):
    """``arr`` (or None) if every entry is a finite number, else ShapeError naming the first bad one."""
    if arr is not None and not np.all(np.isfinite(arr)):
        i = int(np.argmax(~np.isfinite(np.ravel(arr))))
        raise ShapeError(f"{what}: entry {i} is {np.ravel(arr)[i]}; give finite numbers")
    return arr


def parse_bounds(text: str, what: str, size: int | None = None):
    """``"LO,HI"`` scalars or a .npy of shape (2, size) -> (lo, hi)."""
    if text is None:
        return None
    arr = parse_vector(text, what)
    if np.isnan(arr).any():
        raise ShapeError(f"{what}: NaN is not a bound; give numbers (-inf / inf for an unbounded side)")
    if arr.shape == (2,):
        return float(arr[0]), float(arr[1])
    if arr.ndim == 2 and arr.shape[0] == 2 and (size is None or arr.shape[1] == size):
        return arr[0], arr[1]
    raise ShapeError(f"{what} must be 'LO,HI' or a .npy of shape (2, {size or 'n'}), got shape {arr.shape}")


def _meta_bounds(meta: dict, n: int):
    rng = meta.get("data_ranges") or {}
    lo, hi = rng.get("obs_min"), rng.get("obs_max")
    if lo is None or hi is None or np.size(lo) != n:
        return None
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    w = np.maximum(hi - lo, 1e-6)
    return lo - 0.1 * w, hi + 0.1 * w


def run(args) -> int:
    import nn2mip
    from nn2mip.checkpoint import load_model

    model, meta = load_model(args.model)
    passes = None if args.passes == "none" else "default"
    if args.horizon is None:
        if args.input_bounds is None:
            raise Nn2mipError("give --horizon H (a dynamics model) or --input-bounds LO,HI (a plain network)")
        extra = {} if args.approximate is None else {"approximate": args.approximate}
        prog = nn2mip.compile(model, input_bounds=parse_bounds(args.input_bounds, "--input-bounds"), passes=passes,
                              solver=args.solver, formulation=args.formulation, bound_budget=args.bound_budget,
                              bound_method=args.bound_method, bound_milp_time=args.bound_milp_time, **extra)
        path = _write(prog, args)
        print(f"wrote {path}: network, {_stats(prog)}")
        return 0
    if args.approximate is not None:
        raise Nn2mipError("--approximate compiles plain networks (--input-bounds, no --horizon)")
    n = args.state_dim or meta.get("obs_dim") or meta.get("state_dim")
    m = args.action_dim or meta.get("action_dim")
    if n is None or m is None:
        raise Nn2mipError("--state-dim and --action-dim are needed (the model file does not record them)")
    n, m = int(n), int(m)
    h = int(args.history or meta.get("history") or 1)
    sb = parse_bounds(args.state_bounds, "--state-bounds", n) or _meta_bounds(meta, n)
    ab = parse_bounds(args.action_bounds, "--action-bounds", m)
    if ab is None and meta.get("action_low") is not None and meta.get("action_high") is not None:
        ab = (np.asarray(meta["action_low"], float), np.asarray(meta["action_high"], float))
    values = _finite(parse_vector(args.action_values, "--action-values"), "--action-values")
    initial = None
    if args.initial is not None:
        y0 = _finite(parse_vector(args.initial, "--initial"), "--initial")
        if y0.ndim == 1 and h > 1 and y0.size == h * n:
            y0 = y0.reshape(h, n)
        u = _finite(parse_vector(args.initial_actions, "--initial-actions"), "--initial-actions")
        if u is not None and u.ndim == 1 and h > 1:
            u = u.reshape(h - 1, m) if u.size == (h - 1) * m else u
        initial = (y0, u)
    from nn2mip.fileio import check_writable
    from nn2mip.sizing import DEFAULT_MAX_SIZE

    check_writable(args.output, args.force)  # before a long build
    goal = None if args.goal is None else _finite(parse_vector(args.goal, "--goal"), "--goal")
    max_size = DEFAULT_MAX_SIZE if args.max_size is None else (args.max_size or None)
    prog = nn2mip.compile(model, horizon=args.horizon, state_dim=n, action_dim=m, history=h, state_bounds=sb,
                          action_bounds=ab, action_values=None if values is None else list(values),
                          initial=initial, passes=passes, solver=args.solver, max_size=max_size,
                          progress=not args.no_progress and args.horizon >= 50,
                          formulation=args.formulation, bound_budget=args.bound_budget,
                          bound_scope=args.bound_scope, bound_method=args.bound_method,
                          bound_milp_time=args.bound_milp_time)
    if goal is not None:
        if goal.ndim == 1 and goal.size == args.horizon * n and goal.size != n:
            goal = goal.reshape(args.horizon, n)
        prog.minimize_distance(goal, norm=args.norm)
    path = _write(prog, args)
    print(f"wrote {path}: horizon {args.horizon}, {_stats(prog)}, binaries per step {prog.binaries_per_step}"
          + ("" if initial is not None else " (initial state free inside the state bounds)"))
    return 0


def _write(prog, args):
    from nn2mip.fileio import check_writable

    check_writable(args.output, args.force)  # before the cut loop's work
    prog.strengthen()  # the formulation's cuts (none for big-M) become rows of the file
    return prog.write(args.output, force=args.force)


def _stats(prog) -> str:
    s = prog.stats
    return f"{s['vars']} variables ({s['binaries']} binary), {s['rows']} rows, {s['nonzeros']} nonzeros"
