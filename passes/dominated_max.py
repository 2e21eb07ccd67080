"""Dominated max elements: drop from each max window the elements that can never be its max.

An element ``j`` of a window whose upper bound is below another element's lower bound
(``u_j < max_k l_k``) is never the maximum, so it needs no binary (:func:`nn2mip.ir.max_candidates`
is the one definition, emission applies it too). The pass rewrites the windows to their
candidates, so the IR shows what the MIP will hold; a max node whose every window is left with
one element is the selection ``y_i = x_{j_i}`` and becomes an affine node (a sparse 0/1
matrix, no binary). The function is unchanged for every input in the bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from nn2mip.ir import Graph, max_candidates
from nn2mip.pipeline import Pass


def drop_dominated(graph: Graph) -> bool:
    """Shrink every max node's windows to their candidates; return whether any changed."""
    changed = False
    for n in graph.topo():
        d = graph.node(n)
        if d["op"] != "max":
            continue
        (p,) = graph.parents(n)
        pd = graph.node(p)
        ptr, idx = d["ptr"], d["idx"]
        cand = max_candidates(pd["lb"], pd["ub"], ptr, idx)
        lens = np.add.reduceat(cand.astype(np.int64), ptr[:-1])
        if np.all(lens == 1):  # a selection: an affine node with a 0/1 sparse matrix
            W = sp.csr_array((np.ones(d["size"]), (np.arange(d["size"]), idx[cand])),
                             shape=(d["size"], pd["size"]))
            d["op"] = "affine"
            d["bias"] = np.zeros(d["size"])
            del d["ptr"], d["idx"]
            graph.nx.edges[p, n]["W"] = W
            changed = True
        elif not cand.all():
            d["idx"] = idx[cand]
            d["ptr"] = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
            changed = True
    return changed


@dataclass
class DominatedMax(Pass):
    """Drop dominated max-window elements; single-element windows need no binary (module doc)."""

    name: ClassVar[str] = "dominated_max"

    def run(self, graph: Graph):
        return graph, drop_dominated(graph)
