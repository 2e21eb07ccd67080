"""Dead unit elimination: drop units whose value never reaches an output.

Three steps, each preserving the function the graph computes:

1. *Constant folding.* A ZERO unit is the constant 0, and an affine unit whose incoming
   weights are all zero is the constant ``bias``; an activation of a constant is a
   constant. Every affine consumer absorbs such constants into its bias, so the
   constant's outgoing columns become zero.
2. *Liveness*, backwards from the outputs: a unit is live when it is an output unit, or
   a live affine unit reads it with a nonzero weight, or a live activation unit reads it.
   An activation layer must keep exactly its parent's units (the IR maps unit ``i`` to
   unit ``i``), so both keep the union of what they need — unless the activation can move
   to its own copy of the parent rows it reads (:func:`split_parents`, when that duplicates
   no row).
3. *Shrinking*: dead units are sliced out of every matrix, bias, bound and kind vector;
   nodes left with no units (or no path to an output) are removed, and so are edges whose
   matrix became all zero.

Inputs and graph outputs keep their sizes. Bounds stay valid: every surviving unit
computes the same value as before.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from nn2mip.ir import ZERO, Graph, apply_activation, max_candidates, nnz, used_cols, used_rows, zero_cols
from nn2mip.pipeline import Pass


def fold_constants(graph: Graph) -> bool:
    """Absorb constant units (ZERO units, affine units without inputs) into consumers' biases."""
    changed = False
    const: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # node -> (mask, values)
    for n in graph.topo():
        d = graph.node(n)
        size = d["size"]
        if d["op"] == "input":
            # inputs are never folded, even when lb == ub: bounds change per horizon step
            const[n] = (np.zeros(size, bool), np.zeros(size))
        elif d["op"] == "affine":
            rows_nonzero = np.zeros(size, bool)
            for p in graph.parents(n):
                W = graph.weight(p, n)
                cmask, cval = const[p]
                if cmask.any():
                    cols = W[:, cmask]
                    if nnz(cols):
                        d["bias"] = d["bias"] + cols @ cval[cmask]
                        W = graph.nx.edges[p, n]["W"] = zero_cols(W, cmask)
                        changed = True
                rows_nonzero |= used_rows(W)
            const[n] = (~rows_nonzero, d["bias"].copy())
        elif d["op"] == "max":
            # a max of constants stays a node (emission evaluates it); its units are not folded
            const[n] = (np.zeros(size, bool), np.zeros(size))
        else:
            (p,) = graph.parents(n)
            pmask, pval = const[p]
            mask = pmask | (d["kinds"] == ZERO)
            const[n] = (mask, np.where(mask, apply_activation(d["kinds"], pval[None, :])[0], 0.0))
    return changed


def consumer_need(graph: Graph, n: str, but: str | None = None) -> np.ndarray:
    """Units of ``n`` that its children (except ``but``) or the graph outputs read."""
    need = np.full(graph.node(n)["size"], n in graph.outputs)
    for c in graph.children(n):
        if c == but:
            continue
        if graph.op(c) == "affine":
            need |= used_cols(graph.weight(n, c))
        elif graph.op(c) == "max":
            need |= _max_reads(graph, c, consumer_need(graph, c))
        else:
            need |= (graph.node(c)["kinds"] != ZERO) & consumer_need(graph, c)
    return need


def _max_reads(graph: Graph, m: str, live: np.ndarray) -> np.ndarray:
    """Units of max node ``m``'s parent that its ``live`` windows read (their candidates)."""
    d = graph.node(m)
    (p,) = graph.parents(m)
    ptr, idx = d["ptr"], d["idx"]
    cand = max_candidates(graph.node(p)["lb"], graph.node(p)["ub"], ptr, idx)
    out = np.zeros(graph.node(p)["size"], bool)
    out[idx[cand & np.repeat(live, np.diff(ptr))]] = True
    return out


def split_parents(graph: Graph) -> bool:
    """Give an activation its own copy of the parent rows it needs, when that frees units.

    An activation must keep all its parent's units. When the parent affine ``p`` keeps
    rows for other consumers that the activation ``a`` does not read (e.g. the rows of
    ``a``'s folded ID units, now read by an affine skip), ``a`` would keep dead units. If
    the rows ``a`` needs and the rows the others need are disjoint, ``a`` moves to a new
    affine node holding just its rows (no new nonzeros) and the dead units can go.
    """
    changed = False
    for a in graph.topo():
        if graph.op(a) != "act" or a in graph.outputs:
            continue
        (p,) = graph.parents(a)
        if graph.op(p) != "affine" or p in graph.outputs:
            continue
        need_a = (graph.node(a)["kinds"] != ZERO) & consumer_need(graph, a)
        other = consumer_need(graph, p, but=a)
        if not other.any() or (need_a & other).any() or not need_a.any():
            continue
        d = graph.node(p)
        name = graph.fresh(f"{p}:part")
        graph.nx.add_node(name, op="affine", size=int(need_a.sum()), bias=d["bias"][need_a].copy(),
                          lb=d["lb"][need_a].copy(), ub=d["ub"][need_a].copy())
        for q in graph.parents(p):
            graph.nx.add_edge(q, name, W=graph.weight(q, p)[need_a].copy())
        da = graph.node(a)
        da["size"] = int(need_a.sum())
        da["kinds"], da["lb"], da["ub"] = da["kinds"][need_a], da["lb"][need_a], da["ub"][need_a]
        for c in graph.children(a):
            if graph.op(c) == "affine":
                e = graph.nx.edges[a, c]
                e["W"] = e["W"][:, need_a]
        graph.nx.remove_edge(p, a)
        graph.nx.add_edge(name, a)
        changed = True
    return changed


def liveness(graph: Graph) -> dict[str, np.ndarray]:
    """Per node, a boolean mask of the units that must stay."""
    order = graph.topo()
    outputs = set(graph.outputs)
    live = {}
    for n in reversed(order):
        d = graph.node(n)
        mask = np.full(d["size"], n in outputs or d["op"] == "input")
        for c in graph.children(n):
            if graph.op(c) == "affine":
                W = graph.weight(n, c)
                mask |= used_cols(W[live[c]])
            elif graph.op(c) == "max":
                mask |= _max_reads(graph, c, live[c])
            else:
                mask |= live[c]
        live[n] = mask
    # an activation keeps exactly its parent's units (unit i reads unit i)
    for n in order:
        if graph.op(n) == "act":
            (p,) = graph.parents(n)
            live[n] = live[p]
    return live


def shrink(graph: Graph, live: dict[str, np.ndarray]) -> bool:
    """Slice dead units out of the graph; remove empty nodes and all-zero edges."""
    changed = False
    outputs, inputs = set(graph.outputs), set(graph.inputs)
    for n in graph.topo():
        if n in inputs or n in outputs or live[n].all():
            continue
        changed = True
        if not live[n].any():
            graph.nx.remove_node(n)
            continue
        keep = live[n]
        d = graph.node(n)
        d["size"] = int(keep.sum())
        d["lb"], d["ub"] = d["lb"][keep], d["ub"][keep]
        if d["op"] == "affine":
            d["bias"] = d["bias"][keep]
            for p in graph.parents(n):
                e = graph.nx.edges[p, n]
                e["W"] = e["W"][keep]
        elif d["op"] == "max":
            _keep_windows(d, keep)
        else:
            d["kinds"] = d["kinds"][keep]
        for c in graph.children(n):
            if graph.op(c) == "affine":
                e = graph.nx.edges[n, c]
                e["W"] = e["W"][:, keep]
            elif graph.op(c) == "max":
                _renumber_windows(graph, c, n, keep)
    for n in list(graph.nx.nodes):
        if graph.op(n) != "affine":
            continue
        parents = graph.parents(n)
        for p in parents:
            if not nnz(graph.weight(p, n)) and len(graph.parents(n)) > 1:
                graph.nx.remove_edge(p, n)
                changed = True
        if not graph.parents(n):
            # an output whose units are all constants: keep it attached (lint wants a parent)
            anchor = graph.inputs[0]
            graph.nx.add_edge(anchor, n, W=np.zeros((graph.node(n)["size"], graph.node(anchor)["size"])))
    return changed


def _keep_windows(d: dict, keep: np.ndarray) -> None:
    """Keep the windows ``keep`` of max node data ``d``."""
    ptr, idx = d["ptr"], d["idx"]
    lens = np.diff(ptr)
    d["idx"] = idx[np.repeat(keep, lens)]
    d["ptr"] = np.concatenate([[0], np.cumsum(lens[keep])]).astype(np.int64)


def _renumber_windows(graph: Graph, m: str, p: str, keep: np.ndarray) -> None:
    """Parent ``p`` of max node ``m`` keeps only its units ``keep``: drop from every window the
    elements that went (non-candidates, or windows that die with ``m``'s own shrink) and
    renumber the rest."""
    d = graph.node(m)
    new = np.cumsum(keep) - 1
    ptr, idx = d["ptr"], d["idx"]
    ok = keep[idx]
    lens = np.add.reduceat(ok.astype(np.int64), ptr[:-1])
    if np.any(lens == 0):
        # a window whose elements all went is dead (liveness keeps a live window's candidates):
        # give it a placeholder element; m's own shrink removes it
        empty = np.flatnonzero(lens == 0)
        first = np.flatnonzero(keep)[0] if keep.any() else 0
        ok[ptr[empty]] = True
        idx = idx.copy()
        idx[ptr[empty]] = first
        lens[empty] = 1
        new = new.copy()
        new[first] = 0
    d["idx"] = new[idx[ok]].astype(np.int64)
    d["ptr"] = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)


@dataclass
class DropZero(Pass):
    """Remove ZERO units, constant units and every unit whose value never reaches an output."""

    name: ClassVar[str] = "drop_zero"
    #: fold constant units (ZERO units, affine units without inputs) into consumers' biases
    fold_constants: bool = True

    def run(self, graph: Graph):
        changed = fold_constants(graph) if self.fold_constants else False
        changed |= split_parents(graph)
        changed |= shrink(graph, liveness(graph))
        return graph, changed
