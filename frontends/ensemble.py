"""Frontend for :class:`nn2mip.models.ensemble.MeanEnsemble`: the members side by side.

One input ``x`` shared by every member's subgraph (nodes prefixed ``m{k}_``), then
``out = (1/K) sum_k m{k}_out`` in one affine node. Each member keeps its own units, bounds
and binaries. A member is lowered by the frontend of its class: a
:class:`~nn2mip.models.mlp.DynamicsMLP`, or any object with ``nn2mip_lower()``.
"""

from __future__ import annotations

import networkx as nx
import numpy as np

from nn2mip.errors import UnsupportedModelError
from nn2mip.frontends import dynamics_mlp, nn2mip_module
from nn2mip.ir import Graph
from nn2mip.models.ensemble import MeanEnsemble

name = "ensemble"
MEMBER_FRONTENDS = (dynamics_mlp, nn2mip_module)


def accepts(model) -> bool:
    return isinstance(model, MeanEnsemble)


def lower(model, name: str = "ensemble", **options) -> Graph:
    """Frontend entry point: :func:`lower_ensemble`."""
    return lower_ensemble(model, name, **options)


def lower_ensemble(model: MeanEnsemble, name: str = "ensemble", **options) -> Graph:
    """Lower a :class:`~nn2mip.models.ensemble.MeanEnsemble` (``options`` go to every member's frontend)."""
    graph = Graph(name)
    graph.add_input("x", model.in_dim)
    k_count = len(model.members)
    weights = {}
    for k, member in enumerate(model.members):
        sub = _lower_member(k, member, options)
        if len(sub.inputs) != 1 or len(sub.outputs) != 1:
            raise UnsupportedModelError(f"MeanEnsemble member {k} lowers to {len(sub.inputs)} inputs and "
                                        f"{len(sub.outputs)} outputs; members need one of each")
        rename = {n: f"m{k}_{n}" for n in sub.nx.nodes}
        rename[sub.inputs[0]] = "x"
        _add_renamed(graph.nx, sub.nx, rename)
        weights[rename[sub.outputs[0]]] = np.eye(model.obs_dim) / k_count
    graph.set_outputs([graph.add_affine("out", weights)])
    return graph


def _lower_member(k: int, member, options: dict) -> Graph:
    for fe in MEMBER_FRONTENDS:
        if fe.accepts(member):
            return fe.lower(member, **options)
    raise UnsupportedModelError(f"MeanEnsemble member {k} is a {type(member).__name__}, which no member frontend "
                                "lowers: members must be DynamicsMLP models (or objects with nn2mip_lower())")


def _add_renamed(base: nx.DiGraph, sub: nx.DiGraph, rename: dict) -> None:
    """Add ``sub``'s nodes and edges to ``base`` under ``rename`` (its input maps onto ``base``'s ``x``)."""
    base.add_nodes_from((rename[n], data) for n, data in sub.nodes(data=True) if data["op"] != "input")
    base.add_edges_from((rename[a], rename[b], data) for a, b, data in sub.edges(data=True))
