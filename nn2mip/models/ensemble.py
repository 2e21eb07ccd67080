"""The mean of K dynamics models over the same window: one model, exact in the MIP.

An ensemble's mean prediction has a smaller error than its members' where their errors
are independent, and an optimiser (the MIP above all, which finds the best action under the
model's errors too) has less error to exploit. Each member keeps its own units, bounds and
binaries; the lowering joins them at the shared input and averages their outputs in one
affine node, so ``nn2mip.compile`` and every planner take the ensemble like any model.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import torch
from torch import nn

from nn2mip.errors import ShapeError, UnsupportedModelError
from nn2mip.ir import Graph
from nn2mip.models import register_model

_SHAPE = ("obs_dim", "action_dim", "history", "in_dim")


@register_model
class MeanEnsemble(nn.Module):
    """``y = (1/K) sum_k member_k(x)`` for K models of nn2mip's flat-window contract.

    Args:
        members: the models (registered nn2mip model classes, e.g. sparse
            :class:`~nn2mip.models.mlp.DynamicsMLP`), or their checkpoint specs
            ``{"class": name, "config": {...}}`` (what :meth:`config` stores; the weights come
            with the state dict). All must read the same window and predict the same state.
    """

    def __init__(self, members):
        super().__init__()
        members = list(members)
        if len(members) < 2:
            raise ShapeError(f"MeanEnsemble needs at least 2 members, got {len(members)}")
        self.members = nn.ModuleList(_build(m) for m in members)
        first = self.members[0]
        for i, m in enumerate(self.members):
            missing = [a for a in _SHAPE if getattr(m, a, None) is None]
            if not callable(getattr(m, "nn2mip_lower", None)):
                missing.append("nn2mip_lower")
            if missing:
                raise UnsupportedModelError(f"MeanEnsemble member {i} ({type(m).__name__}) has no {', '.join(missing)}: "
                                            "members must be flat-window dynamics models such as DynamicsMLP")
            for attr in _SHAPE:
                if getattr(m, attr) != getattr(first, attr):
                    raise ShapeError(f"MeanEnsemble member {i} has {attr}={getattr(m, attr)}, member 0 "
                                     f"{getattr(first, attr)}: members must read the same window")
        self.obs_dim, self.action_dim = first.obs_dim, first.action_dim
        self.history, self.in_dim = first.history, first.in_dim

    def config(self) -> dict:
        return {"members": [{"class": type(m).__name__, "config": m.config()} for m in self.members]}

    def relu_count(self) -> int:
        """ReLUs of all members together (each gets its own binaries in the MIP)."""
        return int(sum(m.relu_count() for m in self.members))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(x) for m in self.members]).mean(dim=0)

    def nn2mip_lower(self, name: str = "ensemble", **options) -> Graph:
        """One input ``x`` shared by every member's subgraph (nodes prefixed ``m{k}_``), then
        ``out = (1/K) sum_k m{k}_out``."""
        graph = Graph(name)
        graph.add_input("x", self.in_dim)
        k_count = len(self.members)
        weights = {}
        for k, member in enumerate(self.members):
            sub = member.nn2mip_lower(**options)
            if len(sub.inputs) != 1 or len(sub.outputs) != 1:
                raise UnsupportedModelError(f"MeanEnsemble member {k} lowers to {len(sub.inputs)} inputs and "
                                            f"{len(sub.outputs)} outputs; members need one of each")
            rename = {n: f"m{k}_{n}" for n in sub.nx.nodes}
            rename[sub.inputs[0]] = "x"
            _add_renamed(graph.nx, sub.nx, rename)
            weights[rename[sub.outputs[0]]] = np.eye(self.obs_dim) / k_count
        graph.set_outputs([graph.add_affine("out", weights)])
        return graph


def _add_renamed(base: nx.DiGraph, sub: nx.DiGraph, rename: dict) -> None:
    """Add ``sub``'s nodes and edges to ``base`` under ``rename`` (its input maps onto ``base``'s ``x``)."""
    base.add_nodes_from((rename[n], data) for n, data in sub.nodes(data=True) if data["op"] != "input")
    base.add_edges_from((rename[a], rename[b], data) for a, b, data in sub.edges(data=True))


def _build(member):
    if isinstance(member, nn.Module):
        return member
    if isinstance(member, dict) and {"class", "config"} <= set(member):
        import nn2mip.models.all  # noqa: F401  (registers the built-in classes)
        from nn2mip.models import registry

        if member["class"] not in registry:
            raise UnsupportedModelError(f"MeanEnsemble member class {member['class']!r} is not a registered "
                                        "nn2mip model class")
        return registry.get(member["class"])(**member["config"])
    raise ShapeError(f"MeanEnsemble members are models or {{'class', 'config'}} specs, got {type(member).__name__}")
