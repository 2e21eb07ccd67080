"""``nn2mip verify``: certify a classifier's predictions over l-inf balls around inputs."""

from __future__ import annotations

from pathlib import Path

from nn2mip.commands.arguments import number, positive_number

DESCRIPTION = """\
For each input in --input (one input or a batch along the first axis), compute the minimum
margin of the predicted class (or --label) over the l-inf ball of radius --epsilon around it,
intersected with the valid input range --clip: the smallest logit_label - max_other logit (or
- logit_target with --target) any input in the ball reaches. One MIP per other class, compiled
by nn2mip and solved exactly, or to the best proven bound within --time-limit.

Each input ends verified (a proven lower bound of the margin above 0), counterexample (an input
in the ball whose margin is below 0 in the model's own runtime: onnxruntime for .onnx, torch
for torch models; saved as .npy under --out) or unknown. Prints a table; --out DIR also writes
DIR/verify.json (the summary) and DIR/counterexample_<i>.npy."""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("verify", help="certify a classifier's predictions over epsilon-balls (a MIP each)",
                              description=DESCRIPTION)
    p.add_argument("model", metavar="MODEL", help="an ONNX model (.onnx), a torch.export program (.pt2) or an nn2mip "
                                                 "checkpoint; its output is the logits")
    p.add_argument("--input", required=True, metavar="X.npy", help="one input or a batch (first axis), flat or in "
                                                                   "the model's input shape")
    p.add_argument("--epsilon", required=True, type=positive_number, help="radius of the ball (> 0)")
    p.add_argument("--norm", default="linf", help="the ball's norm; only linf")
    p.add_argument("--label", metavar="Y|Y1,Y2,..|FILE.npy",
                   help="the class to certify, one for all inputs or one per input (default: the predicted class)")
    p.add_argument("--target", type=int, metavar="K", help="only the margin against class K")
    p.add_argument("--clip", metavar="LO,HI", help="valid input range the ball is intersected with, e.g. 0,1")
    p.add_argument("--time-limit", type=positive_number, default=60.0,
                   help="seconds of solving per input, all its classes together")
    p.add_argument("--solver", default="cbc", choices=["cbc", "highs", "gurobi"], help="MIP solver")
    p.add_argument("--tol", type=number(0.0), default=1e-6,
                   help="a proven lower bound must exceed this for 'verified'")
    p.add_argument("--complete", action="store_true",
                   help="solve every class even after a counterexample (the exact minimum margin)")
    p.add_argument("--decide", action="store_true",
                   help="settle each status sooner: each MIP only over points with margin <= --tol, so an "
                        "infeasible one proves its class (lower bound reported as --tol, not the exact minimum)")
    p.add_argument("--out", metavar="DIR", help="write DIR/verify.json and the counterexamples as .npy")
    p.add_argument("--force", action="store_true", help="overwrite files in --out")
    p.set_defaults(func=run)


def _labels(text):
    import numpy as np

    from nn2mip.commands.export import parse_vector
    from nn2mip.errors import ShapeError

    if text is None:
        return None
    arr = parse_vector(text, "--label")
    if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)) or np.any(arr < 0):
        raise ShapeError(f"--label: expected class indices (whole numbers >= 0), got {text!r}")
    arr = arr.astype(int).reshape(-1)
    return int(arr[0]) if arr.size == 1 else arr


def _outputs(out, n_inputs: int, force: bool):
    """The files --out will hold, refused before any work when one exists without --force."""
    from nn2mip.fileio import check_writable

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file; give a folder")
    check_writable(out / "verify.json", force)
    stale = sorted(out.glob("counterexample_*.npy")) if out.is_dir() else []
    if stale and not force:
        raise FileExistsError(f"{stale[0]} exists; pass --force to overwrite the files in {out}")
    return out


def run(args) -> int:
    import json
    import sys

    import numpy as np

    from nn2mip.commands.export import parse_bounds
    from nn2mip.data import load_npy
    from nn2mip.fileio import atomic_path, to_jsonable
    from nn2mip.verification import COUNTEREXAMPLE, verify

    clip = parse_bounds(args.clip, "--clip") if args.clip is not None else None
    labels = _labels(args.label)
    x = load_npy(Path(args.input), "--input", "an array of inputs")
    out = _outputs(args.out, len(x), args.force) if args.out else None

    def progress(cert):  # a batch can take minutes: one line per input on stderr
        print(f"nn2mip: input {cert.index}: {cert.status} ({cert.solve_seconds:.1f} s)", file=sys.stderr, flush=True)

    res = verify(args.model, x, args.epsilon, args.norm, label=labels, target=args.target, clip=clip,
                 time_limit=args.time_limit, solver=args.solver, tol=args.tol, complete=args.complete,
                 decide=args.decide, progress=progress)
    print(res.table())
    if out is not None:
        summary = res.summary()
        for cert, entry in zip(res.certificates, summary["inputs"]):
            if cert.status == COUNTEREXAMPLE:
                path = out / f"counterexample_{cert.index}.npy"
                with atomic_path(path, force=args.force) as tmp:
                    np.save(tmp, cert.counterexample)
                entry["counterexample_file"] = path.name
        summary["model"] = str(args.model)
        with atomic_path(out / "verify.json", force=args.force) as tmp:
            tmp.write_text(json.dumps(to_jsonable(summary), indent=1) + "\n")
        print(f"wrote {out / 'verify.json'}" + (f" and {res.counts[COUNTEREXAMPLE]} counterexample file(s)"
                                                if res.counts[COUNTEREXAMPLE] else ""))
    return 0
