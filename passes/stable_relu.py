"""Stable ReLU removal: a ReLU whose pre-activation is provably >= 0 is the identity,
one provably <= 0 is zero. Such units get no binary in the MIP."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from nn2mip.ir import ID, RELU, ZERO, Graph, activation_bounds
from nn2mip.pipeline import Pass


@dataclass
class StableRelu(Pass):
    name: ClassVar[str] = "stable_relu"

    def run(self, graph: Graph):
        changed = False
        for n in graph.topo():
            d = graph.node(n)
            if d["op"] != "act":
                continue
            (p,) = graph.parents(n)
            lb, ub = graph.node(p)["lb"], graph.node(p)["ub"]
            k = d["kinds"]
            to_id = (k == RELU) & (lb >= 0)
            to_zero = (k == RELU) & (ub <= 0)
            if to_id.any() or to_zero.any():
                k = k.copy()
                k[to_id] = ID
                k[to_zero] = ZERO
                d["kinds"] = k
                d["lb"], d["ub"] = activation_bounds(k, lb, ub)
                changed = True
        return graph, changed
