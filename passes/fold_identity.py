"""Fold identity units and merge chains of affine maps.

Three rewrites, each preserving the function:

1. *Whole non-ReLU layers.* An activation layer with no RELU unit (only ID and ZERO)
   is the linear map ``diag(kind == ID)``: it becomes an affine node of the same name.
2. *The identity part of mixed layers.* The ID units of ``a = act(p)`` equal ``p``'s
   units, so every affine consumer ``c`` of ``a`` reads those columns from ``p``'s rows
   directly. When ``p`` is an affine node whose ID rows serve only ``a``, the rows move
   into a new affine node ``p_id`` (no new nonzeros) that ``c`` reads; otherwise ``c``
   reads ``p`` itself. The ID units of ``a`` are then unused and :mod:`drop_zero`
   removes them (with ``p``'s rows). ID units are always folded this way, except those
   of an activation that is itself a graph output (its size is fixed).
3. *Affine chains.* An edge ``p -> c`` between two affine nodes is inlined:
   ``c`` reads ``p``'s parents through ``W_pc @ W_qp`` and absorbs ``W_pc @ b_p``.

The nonzero rule: merging dense maps can grow the weight count (a bottleneck
``64 -> 1 -> 64`` has 128 nonzeros; its product has 4096). An inlining is done only when
``nnz(new edges) <= max_growth * nnz(what it replaces)``, where the replaced part counts
the edge ``p -> c``, the edges into ``c`` it adds to, and the rows of ``p`` that only ``c``
used (they die). The default ``max_growth=1.0`` never grows the nonzero count; pass
``float("inf")`` to merge every chain (an all-ID network becomes one affine map).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from nn2mip.ir import ID, RELU, Graph, nnz, same_storage, used_cols, zero_cols
from nn2mip.passes.drop_zero import consumer_need
from nn2mip.pipeline import Pass


def acts_to_affine(graph: Graph) -> bool:
    """Turn activation layers without RELU units into affine nodes ``diag(kind == ID) @ x``."""
    changed = False
    for n in graph.topo():
        d = graph.node(n)
        if d["op"] != "act" or np.any(d["kinds"] == RELU):
            continue
        (p,) = graph.parents(n)
        diag = (d["kinds"] == ID).astype(float)
        # a wide layer (past a convolution) gets a sparse diagonal, never a size x size block
        D = sp.csr_array(sp.diags_array(diag)) if d["size"] > 512 else np.diag(diag)
        d["op"] = "affine"
        d["bias"] = np.zeros(d["size"])
        del d["kinds"]
        graph.nx.edges[p, n]["W"] = D
        changed = True
    return changed


def _rows_used_by_others(graph: Graph, p: str, but: str) -> np.ndarray:
    """Units of ``p`` read by children other than ``but`` (all of them when ``p`` is an output)."""
    return consumer_need(graph, p, but=but)


def _add_weight(graph: Graph, src: str, dst: str, W: np.ndarray) -> None:
    if graph.nx.has_edge(src, dst):
        old = graph.weight(src, dst)
        graph.nx.edges[src, dst]["W"] = same_storage(old + W, old, W)
    else:
        graph.nx.add_edge(src, dst, W=W)


def redirect_identity(graph: Graph) -> bool:
    """Make consumers of ID units read the parent's rows instead (rewrite 2)."""
    changed = False
    for a in graph.topo():
        d = graph.node(a)
        if d["op"] != "act":
            continue
        idm = d["kinds"] == ID
        readers = [c for c in graph.children(a)
                   if graph.op(c) == "affine" and used_cols(graph.weight(a, c))[idm].any()]
        if not readers:
            continue
        (p,) = graph.parents(a)
        src = p
        if (graph.op(p) == "affine" and a not in graph.outputs
                and not np.any(_rows_used_by_others(graph, p, a) & idm)):
            src = _split_rows(graph, p, idm)
        for c in readers:
            Wac = graph.weight(a, c)
            if src == p:
                W = zero_cols(Wac, ~idm)  # the ID columns, in p's unit order (a's units are p's)
            else:
                W = Wac[:, idm].copy()
            _add_weight(graph, src, c, W)
            graph.nx.edges[a, c]["W"] = zero_cols(Wac, idm)
        changed = True
    return changed


def _split_rows(graph: Graph, p: str, rows: np.ndarray) -> str:
    """A new affine node computing ``p``'s ``rows`` (same parents, weights, bias, bounds)."""
    d = graph.node(p)
    name = graph.fresh(f"{p}:id")
    graph.nx.add_node(name, op="affine", size=int(rows.sum()), bias=d["bias"][rows].copy(),
                      lb=d["lb"][rows].copy(), ub=d["ub"][rows].copy())
    for q in graph.parents(p):
        graph.nx.add_edge(q, name, W=graph.weight(q, p)[rows].copy())
    return name


def _nnz(W) -> int:
    return nnz(W)


def try_inline(graph: Graph, p: str, c: str, max_growth: float) -> bool:
    """Inline the affine edge ``p -> c`` when the nonzero rule allows it."""
    Wpc = graph.weight(p, c)
    used = used_cols(Wpc)
    dying = used & ~_rows_used_by_others(graph, p, c)
    new, old = {}, _nnz(Wpc)
    for q in graph.parents(p):
        Wqp = graph.weight(q, p)
        M = same_storage(Wpc[:, used] @ Wqp[used], Wpc, Wqp)
        old += _nnz(Wqp[dying])
        if graph.nx.has_edge(q, c):
            Wqc = graph.weight(q, c)
            old += _nnz(Wqc)
            M = same_storage(M + Wqc, M, Wqc)
        new[q] = M
    if sum(_nnz(M) for M in new.values()) > max_growth * old:
        return False
    d = graph.node(c)
    d["bias"] = d["bias"] + Wpc[:, used] @ graph.node(p)["bias"][used]
    graph.nx.remove_edge(p, c)
    for q, M in new.items():
        if graph.nx.has_edge(q, c):
            graph.nx.edges[q, c]["W"] = M
        else:
            graph.nx.add_edge(q, c, W=M)
    return True


def merge_affine_chains(graph: Graph, max_growth: float) -> bool:
    """Inline affine parents into affine children, in topological order (rewrite 3)."""
    changed = False
    for c in graph.topo():
        if graph.op(c) != "affine":
            continue
        rejected: set[str] = set()
        while True:
            cand = [p for p in graph.parents(c) if graph.op(p) == "affine" and p not in rejected]
            if not cand:
                break
            for p in cand:
                if try_inline(graph, p, c, max_growth):
                    changed = True
                else:
                    rejected.add(p)
    return changed


@dataclass
class FoldIdentity(Pass):
    """Fold ID units into affine skips and merge consecutive affine maps (see module doc)."""

    name: ClassVar[str] = "fold_identity"
    #: inline an affine edge only if the new nonzeros are at most this factor times the
    #: nonzeros they replace; ``float("inf")`` merges every affine chain
    max_growth: float = 1.0
    #: also merge affine -> affine chains (rewrite 3); ID units are folded regardless
    merge_chains: bool = True

    def run(self, graph: Graph):
        changed = acts_to_affine(graph)
        changed |= redirect_identity(graph)
        if self.merge_chains:
            changed |= merge_affine_chains(graph, self.max_growth)
        return graph, changed
