"""Frontend for models that lower themselves: any object with ``nn2mip_lower(**options)``.

A third-party model whose structure should reach the IR exactly (folded normalisation,
skips, shared weights) rather than through tracing implements ``nn2mip_lower`` and needs no
frontend of its own; nn2mip's own model classes have their frontends beside this one.
"""

from __future__ import annotations

from nn2mip.ir import Graph

name = "nn2mip_module"


def accepts(model) -> bool:
    return callable(getattr(model, "nn2mip_lower", None))


def lower(model, **options) -> Graph:
    graph = model.nn2mip_lower(**options)
    if not isinstance(graph, Graph):
        raise TypeError(f"{type(model).__name__}.nn2mip_lower must return an nn2mip.ir.Graph, "
                        f"returned {type(graph).__name__}")
    return graph
