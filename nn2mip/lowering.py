"""``nn2mip.lower``: pick a frontend, lower a model to IR, set bounds, run the passes."""

from __future__ import annotations

import inspect
import warnings
from pathlib import Path

import numpy as np

from nn2mip.errors import ShapeError, UnsupportedModelError
from nn2mip.ir import Graph

_SUPPORTED = ("supported models: an nn.Sequential of Linear/ReLU/Identity/Flatten/Dropout and gated "
              "activations (frontend torch_sequential), a torch.export.ExportedProgram of feed-forward "
              "ReLU code (torch_export), an nn2mip model class or any object with nn2mip_lower() "
              "(nn2mip_module), an nn2mip.ir.Graph, and plugin frontends")


def find_frontend(model, frontend: str | None = None):
    """The named frontend, or the first registered one that accepts ``model``.

    Raises :class:`~nn2mip.errors.UnsupportedModelError` saying what was passed, what is
    supported and how to get there (e.g. ``torch.export.export`` for other modules).
    """
    from nn2mip.frontends import registry

    if frontend is not None:
        return registry.get(frontend)
    for _, fe in registry.items():
        if fe.accepts(model):
            return fe
    raise UnsupportedModelError(_no_frontend_message(model, registry.names()))


def _no_frontend_message(model, names) -> str:
    what = f"{type(model).__module__}.{type(model).__qualname__}"
    if model is None:
        head = "model is None: pass a torch model, an exported program or an IR graph"
    elif isinstance(model, (str, Path)):
        head = (f"model is a path-like {type(model).__name__} ({str(model)!r}), not a model: load the file "
                "first with nn2mip.checkpoint.load_model(path) (checkpoints and torch.export .pt2 files)")
    else:
        head = f"no frontend accepts a {what}"
        try:
            import torch
            if isinstance(model, torch.nn.Module):
                head += (f" ({type(model).__name__} is a torch module but not an nn.Sequential): export it "
                         "first, ep = torch.export.export(model.eval(), (example_input,)), and lower ep, or "
                         "call nn2mip.lower(model, frontend='torch_export', example_inputs=(example_input,))")
        except ImportError:  # pragma: no cover - torch is a dependency
            pass
    return f"{head}. Frontends: {', '.join(names)}; {_SUPPORTED}."


def _check_options(fe, model, options: dict) -> None:
    """Unknown frontend options are an error naming the accepted ones, not silently dropped."""
    try:
        sig = inspect.signature(fe.lower)
    except (TypeError, ValueError):  # builtins / C callables: let the call decide
        return
    if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return
    accepted = [n for n, p in list(sig.parameters.items())[1:] if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise TypeError(f"frontend {getattr(fe, 'name', fe)!r} does not take option(s) {unknown}; "
                        f"its options: {accepted or 'none'}")


def lower(model, input_bounds=None, *, frontend: str | None = None, passes="default",
          debug: bool = False, approximate=None, **options) -> Graph:
    """Lower a torch model (or an IR graph) to an optimised :class:`~nn2mip.ir.Graph`.

    Args:
        model: an ``nn.Sequential``, a ``torch.export.ExportedProgram``, an nn2mip model, or a Graph.
        input_bounds: ``(lo, hi)`` of the concatenated input (scalars broadcast); needed
            for ReLU units to become emittable and for stable-unit removal.
        frontend: force a frontend by name instead of the first that accepts the model.
        passes: ``"default"``; ``None`` (no passes, interval bounds only: the naive build); a
            string of registered pass names, ``"drop_zero,fold_identity,interval_bounds"``,
            with options as ``"interval_bounds(reset=True)"``; or a list of names and Pass
            objects (:func:`nn2mip.pipeline.build_pipeline`). Run to a fixpoint.
        debug: lint and check the function after every pass.
        approximate: ``{"tanh": tol, "sigmoid": tol, "softplus": tol, "silu": tol}`` (any
            subset): those activations become piecewise-linear interpolants within ``tol`` of
            the function over each unit's pre-activation bounds, which come from
            ``input_bounds`` (:mod:`nn2mip.smooth`; ``graph.meta["approximations"]`` records the
            realised errors). None (default): they are refused. Frontends torch_export, onnx
            and torch_sequential take it.
        options: forwarded to the frontend (e.g. ``input_size=`` for torch_sequential,
            ``decompose=`` for torch_export).

    Raises:
        UnsupportedModelError: no frontend accepts the model, or a layer/op is not
            supported (the message names it, where it is, and what is supported).
        ShapeError: ``input_bounds`` do not match the model's input size.
        RegistryError: an unknown frontend or pass name (the message lists the known ones).
        PipelineError: a ``passes`` string that does not parse, or an unknown pass option.
    """
    if isinstance(model, Graph):
        if options:
            raise TypeError(f"options {sorted(options)} are frontend options; a Graph needs none")
        graph = model.copy()
    else:
        fe = find_frontend(model, frontend)
        _check_options(fe, model, options)
        if approximate is not None:
            options["approximate"] = _approximate_option(fe, approximate, input_bounds)
        graph = fe.lower(model, **options)
        if not isinstance(graph, Graph):
            raise UnsupportedModelError(f"frontend {getattr(fe, 'name', fe)!r} returned a "
                                        f"{type(graph).__name__}, not an nn2mip.ir.Graph")
    if input_bounds is not None:
        set_bounds(graph, input_bounds)
    graph.lint()
    return run_passes(graph, passes, debug=debug)


def _approximate_option(fe, approximate, input_bounds):
    """The checked ``approximate=`` spec carrying the input bounds, for a frontend that takes it."""
    from nn2mip.smooth import as_spec

    spec = as_spec(approximate, input_bounds)
    try:
        takes = "approximate" in inspect.signature(fe.lower).parameters
    except (TypeError, ValueError):
        takes = False
    if not takes:
        raise UnsupportedModelError(f"frontend {getattr(fe, 'name', fe)!r} does not approximate smooth activations; "
                                    "approximate= works with the torch_export, onnx and torch_sequential frontends")
    return spec


def set_bounds(graph: Graph, input_bounds) -> None:
    """Set ``(lo, hi)`` on the graph's concatenated input, with a clear error on a size mismatch."""
    try:
        lo, hi = input_bounds
    except (TypeError, ValueError):
        raise ShapeError("input_bounds must be a pair (lo, hi) of scalars or arrays") from None
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = graph.input_size
    for label, a in (("lower", lo), ("upper", hi)):
        if a.ndim > 1 or (a.ndim == 1 and a.size not in (1, n)):
            sizes = ", ".join(f"{i}({graph.node(i)['size']})" for i in graph.inputs)
            raise ShapeError(f"input_bounds {label} has shape {a.shape}, but the model takes {n} inputs "
                             f"(concatenation of {sizes}); pass scalars or arrays of length {n}")
    graph.set_input_bounds(lo, hi)


def run_passes(graph: Graph, passes="default", debug: bool = False) -> Graph:
    """Run a pass pipeline to a fixpoint: ``"default"``, ``None`` (interval bounds only), or a
    spec of :func:`nn2mip.pipeline.build_pipeline` (names in a string or list, Pass objects)."""
    from nn2mip.pipeline import PassManager, build_pipeline

    if passes is None:
        from nn2mip.passes import IntervalBounds
        passes = [IntervalBounds()]  # bounds only: the naive build still needs big-M constants
    else:
        passes = build_pipeline(passes)
    graph, _ = PassManager(passes, debug=debug).run(graph)
    if getattr(graph, "meta", {}).get("unsound_bounds"):
        # data-derived bounds (paper §3.5) can cut off states the model can reach: say so every time
        warnings.warn(f"graph {graph.name!r} uses UNSOUND bounds: {graph.meta.get('unsound_reason', 'data_bounds')}; "
                      "the MIP may exclude reachable states", UnsoundBoundsWarning, stacklevel=3)
    return graph


class UnsoundBoundsWarning(UserWarning):
    """Bounds that are not proven (e.g. from data) were used to build the IR."""
