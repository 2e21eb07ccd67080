"""``nn2mip.lower``: pick a frontend, lower a model to IR, set bounds, run the passes."""

from __future__ import annotations

import numpy as np

from nn2mip.errors import UnsupportedModelError
from nn2mip.ir import Graph


def find_frontend(model, frontend: str | None = None):
    """The named frontend, or the first registered one that accepts ``model``."""
    from nn2mip.frontends import registry

    if frontend is not None:
        return registry.get(frontend)
    for _, fe in registry.items():
        if fe.accepts(model):
            return fe
    raise UnsupportedModelError(
        f"no frontend accepts a {type(model).__module__}.{type(model).__name__}; frontends: "
        f"{', '.join(registry.names())}. An nn.Sequential of Linear/ReLU/gated units, a "
        "torch.export.ExportedProgram, or an nn2mip model class are supported; export other "
        "feed-forward code with torch.export.export(model, (example_input,)).")


def lower(model, input_bounds=None, *, frontend: str | None = None, passes="default",
          debug: bool = False, **options) -> Graph:
    """Lower a torch model (or an IR graph) to an optimised :class:`~nn2mip.ir.Graph`.

    Args:
        model: an ``nn.Sequential``, a ``torch.export.ExportedProgram``, an nn2mip model, or a Graph.
        input_bounds: ``(lo, hi)`` of the concatenated input (scalars broadcast); needed
            for ReLU units to become emittable and for stable-unit removal.
        frontend: force a frontend by name instead of the first that accepts the model.
        passes: ``"default"``, ``None`` (no passes: the naive build), or a list of passes.
        debug: lint and check the function after every pass.
        options: forwarded to the frontend.
    """
    if isinstance(model, Graph):
        graph = model.copy()
    else:
        graph = find_frontend(model, frontend).lower(model, **options)
    if input_bounds is not None:
        lo, hi = input_bounds
        graph.set_input_bounds(np.asarray(lo, float), np.asarray(hi, float))
    graph.lint()
    return run_passes(graph, passes, debug=debug)


def run_passes(graph: Graph, passes="default", debug: bool = False) -> Graph:
    from nn2mip.pipeline import PassManager

    if passes is None:
        from nn2mip.passes import IntervalBounds
        passes = [IntervalBounds()]  # bounds only: the naive build still needs big-M constants
    elif passes == "default":
        from nn2mip.passes import default_passes
        passes = default_passes()
    graph, _ = PassManager(list(passes), debug=debug).run(graph)
    return graph
