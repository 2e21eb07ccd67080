"""``nn2mip inspect``: what a model file holds (dimensions, task, normalisation, ReLUs, what
export and control will read from it), then its IR before and after each pass, and the summary."""

from __future__ import annotations

import numpy as np

DESCRIPTION = """\
Show what a model file holds and what 'nn2mip export' and 'nn2mip control' read from it: the
task, obs_dim, action_dim and history, the hidden widths and ReLU count, the normalisation,
the action range and the state bounds. Then the model's IR as lowered, after each compiler pass,
and a before/after summary (units by kind, binaries)."""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("inspect", help="show a model's dimensions and its IR before and after each pass",
                              description=DESCRIPTION)
    p.add_argument("model", metavar="MODEL", help="an nn2mip checkpoint, a torch.export program (.pt2) or an ONNX model (.onnx)")
    p.add_argument("--input-bounds", metavar="LO,HI|FILE.npy",
                   help="bounds of the concatenated input ('LO,HI' scalars or a .npy of shape (2, n)); default: "
                        "from the checkpoint's data ranges and action range when recorded")
    p.add_argument("--summary-only", action="store_true", help="print only the before/after summary")
    p.add_argument("--passes", metavar="PIPELINE", default="default",
                   help="the pass pipeline, run to a fixpoint: comma-separated pass names with optional options, "
                        "e.g. 'drop_zero,fold_identity,interval_bounds(reset=True)'; 'default' is the default "
                        "pipeline (default: %(default)s). Built-in passes: drop_zero, fold_identity, "
                        "interval_bounds, stable_relu, symbolic_bounds, lp_bounds, dominated_max, plus plugins' (nn2mip.passes)")
    p.add_argument("--approximate", metavar="NAME=TOL,...",
                   help="compile tanh / sigmoid / softplus / silu as piecewise-linear interpolants within TOL "
                        "(e.g. 'tanh=0.01'; needs --input-bounds) and show each approximated layer's error bound")
    p.set_defaults(func=run)


def run(args) -> int:
    from nn2mip.checkpoint import load_model
    from nn2mip.commands.export import parse_bounds
    from nn2mip.lowering import find_frontend
    from nn2mip.pipeline import PassManager, build_pipeline

    pipeline = build_pipeline(args.passes)  # a typo fails before the model loads
    model, _meta = load_model(args.model)
    fe = find_frontend(model)
    if args.approximate is not None:
        from nn2mip.errors import MissingBoundsError
        from nn2mip.lowering import _approximate_option

        if args.input_bounds is None:
            raise MissingBoundsError("--approximate needs --input-bounds LO,HI: the interpolants are built over "
                                     "the units' pre-activation bounds")
        spec = _approximate_option(fe, args.approximate, parse_bounds(args.input_bounds, "--input-bounds"))
        graph = fe.lower(model, approximate=spec)
    else:
        graph = fe.lower(model)
    print("\n".join(describe(args.model, model, _meta, graph)))
    print()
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
    from nn2mip.smooth import report_lines

    approx = report_lines(graph)
    if approx:
        print("approximated activations (piecewise-linear interpolants; max error = realised, tol = stated bound):")
        print("\n".join(approx))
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


def describe(path, model, meta: dict, graph) -> list[str]:
    """Lines on what a loaded model file holds and what ``nn2mip export`` / ``control`` will read from
    it (``meta`` as :func:`nn2mip.checkpoint.load_model` returns it, ``graph`` the lowered IR)."""
    meta = dict(meta or {})
    from torch.export import ExportedProgram

    from nn2mip.frontends import onnx as onnx_frontend

    is_onnx = onnx_frontend.accepts(model)
    exported = isinstance(model, ExportedProgram) or is_onnx
    if is_onnx:
        kind = f"ONNX model (opset {onnx_frontend.opset(model)}{', from ' + model.producer_name if model.producer_name else ''})"
    else:
        kind = "torch.export program" if exported else f"nn2mip checkpoint of a {type(model).__name__}"
    rows = [("task", _task(meta))]
    needs = []  # the export options the metadata does not answer
    for key, flag in (("obs_dim", "--state-dim"), ("action_dim", "--action-dim")):
        if meta.get(key) is not None:
            rows.append((key, str(meta[key])))
        elif getattr(model, key, None) is not None:
            rows.append((key, f"{getattr(model, key)} (the model's; not in the metadata: export needs {flag})"))
            needs.append(flag)
        elif meta.get("task") != "supervised":
            rows.append((key, f"not recorded: export needs {flag}"))
            needs.append(flag)
    h = meta.get("history", getattr(model, "history", None))
    n, m = meta.get("obs_dim", getattr(model, "obs_dim", None)), meta.get("action_dim", getattr(model, "action_dim", None))
    if h is not None:
        window = f" (input: {h} x ({n} states + {m} actions) = {graph.input_size})" if n is not None and m is not None else ""
        rows.append(("history", f"{h}{window}"))
    elif meta.get("task") != "supervised":
        rows.append(("history", "not recorded: export assumes 1 (--history H)"))
    rows.append(("input, output", f"{graph.input_size}, {graph.output_size} numbers"))
    s = graph.summary()
    hidden = meta.get("hidden", getattr(model, "hidden", None))
    units = f"{s.relu} ReLU, {s.id} identity, {s.zero} zero units"
    rows.append(("hidden", f"{','.join(map(str, hidden))} ({units})" if hidden is not None else units))
    if "budget" in meta:
        err = meta.get("val_error")
        rows.append(("sparsified", f"ReLU budget {meta['budget']}"
                     + (f", validation error {err:.4g}" if isinstance(err, (int, float)) else "")))
    if hasattr(model, "residual"):
        rows.append(("residual", "yes: predicts y_t + f(x)" if model.residual else "no: predicts y_{t+1} = f(x)"))
    if getattr(model, "input_map", None) is not None:
        rows.append(("input frame", "a fixed linear input map (e.g. the object frame; exact in the MIP)"))
    rows.append(("normalisation", _normalisation(model, meta, exported)))
    rows.append(("actions", _actions(meta)))
    rows.append(("state bounds", _state_bounds(meta, n)))
    width = max(len(k) for k, _ in rows)
    lines = [f"{path}: {kind}"] + [f"  {k:<{width}}  {v}" for k, v in rows]
    extra = "".join(f" {f} N" for f in needs)
    lines.append(f"  {'use it with':<{width}}  nn2mip export {path} --horizon H{extra} -o plan.mps")
    if meta.get("task") not in (None, "supervised"):
        lines.append(f"  {'':<{width}}  nn2mip control {meta['task']} --model {path} -o log.json")
    return lines


def _task(meta) -> str:
    task = meta.get("task")
    if task is None:
        return "not recorded (nn2mip control needs the task the model was trained on)"
    if task == "supervised":
        return "none: a plain network fit on (X, Y) data (export it with --input-bounds)"
    return task + (f" (data: {meta['dataset']})" if meta.get("dataset") else "")


def _normalisation(model, meta, exported: bool) -> str:
    fitted = getattr(model, "normalization_fitted", None)
    if fitted is not None:
        if not bool(fitted):
            return "none fitted (identity): the network reads and predicts raw units"
        return ("fitted on the training data, kept in the model; the compiler folds it into the first and last "
                "layers, so the MIP works in raw units")
    if meta.get("task") == "supervised":
        return "folded into the first and last layers when saved: the network works in raw units"
    if exported:
        return "whatever the exported program computes: the MIP works in its input and output units"
    return "none in the model: the network reads and predicts raw units"


def _actions(meta) -> str:
    if meta.get("discrete_actions") is not None:
        return "discrete: " + ", ".join(f"{v:g}" for v in meta["discrete_actions"])
    lo, hi = meta.get("action_low"), meta.get("action_high")
    if lo is None or hi is None:
        return "range not recorded: export needs --action-bounds" if meta.get("task") != "supervised" else "-"
    lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
    if np.ptp(lo) == 0 and np.ptp(hi) == 0:
        return f"[{lo[0]:g}, {hi[0]:g}] each"
    return "[" + ", ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi)) + "]"


def _state_bounds(meta, n) -> str:
    if meta.get("task") == "supervised":
        lo, hi = meta.get("input_low"), meta.get("input_high")
        return "-" if lo is None else f"inputs seen in training: [{min(lo):.4g}, {max(hi):.4g}] (--input-bounds)"
    rng = meta.get("data_ranges") or {}
    if rng.get("obs_min") is None or rng.get("obs_max") is None or (n is not None and np.size(rng["obs_min"]) != n):
        return "no data ranges recorded: export needs --state-bounds"
    lo, hi = np.asarray(rng["obs_min"], float), np.asarray(rng["obs_max"], float)
    return (f"the data's ranges ([{lo.min():.4g}, {hi.max():.4g}] over all states) widened by 10%: "
            "export's and control's default")
