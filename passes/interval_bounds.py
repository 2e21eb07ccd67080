"""Sound interval bound propagation: an interpreter that annotates every node's bounds.

For ``y = W x + b`` the tightest box is ``b + W+ lb - W- ... ``: lower ``b + W+ @ lb + W- @ ub``
and upper ``b + W+ @ ub + W- @ lb`` (``W+``/``W-`` the positive/negative parts). Bounds are
widened outward by a relative 1e-9 so float rounding never makes them unsound.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from nn2mip.ir import Graph, activation_bounds, pos_neg, window_max
from nn2mip.pipeline import Pass

_OUTWARD = 1e-9


def interval_affine(W: np.ndarray, lb: np.ndarray, ub: np.ndarray):
    """Bounds of ``W @ x`` for ``lb <= x <= ub`` (no bias); infinite bounds handled, no NaN.
    ``W`` dense or ``scipy.sparse``."""
    Wp, Wn = pos_neg(W)
    lb_f = np.where(np.isfinite(lb), lb, 0.0)
    ub_f = np.where(np.isfinite(ub), ub, 0.0)
    lo = Wp @ lb_f + Wn @ ub_f
    hi = Wp @ ub_f + Wn @ lb_f
    if sp.issparse(W):
        # a nonzero weight meeting an infinite bound makes that side infinite: count them
        lb_inf, ub_inf = (~np.isfinite(lb)).astype(float), (~np.isfinite(ub)).astype(float)
        Pp, Pn = (Wp != 0).astype(float), (Wn != 0).astype(float)
        lo_inf = (Pp @ lb_inf + Pn @ ub_inf) > 0
        hi_inf = (Pp @ ub_inf + Pn @ lb_inf) > 0
        return np.where(lo_inf, -np.inf, lo), np.where(hi_inf, np.inf, hi)
    # a nonzero weight meeting an infinite bound makes that side infinite
    lo_inf = ((Wp > 0) & ~np.isfinite(lb)[None, :]).any(1) | ((Wn < 0) & ~np.isfinite(ub)[None, :]).any(1)
    hi_inf = ((Wp > 0) & ~np.isfinite(ub)[None, :]).any(1) | ((Wn < 0) & ~np.isfinite(lb)[None, :]).any(1)
    return np.where(lo_inf, -np.inf, lo), np.where(hi_inf, np.inf, hi)


def widen(lb: np.ndarray, ub: np.ndarray):
    return lb - _OUTWARD * (1.0 + np.abs(lb)), ub + _OUTWARD * (1.0 + np.abs(ub))


def node_interval(graph: Graph, n: str):
    """Interval bounds ``(lo, hi)`` of node ``n`` (affine or act) from its parents' current
    bounds, widened outward for rounding; the node's own bounds are not used."""
    d = graph.node(n)
    if d["op"] == "affine":
        lo, hi = d["bias"].copy(), d["bias"].copy()
        for p in graph.parents(n):
            pl, pu = interval_affine(graph.weight(p, n), graph.node(p)["lb"], graph.node(p)["ub"])
            lo, hi = lo + pl, hi + pu
        return widen(lo, hi)
    (p,) = graph.parents(n)
    if d["op"] == "max":  # exact: the max of the parents' boxes
        return window_max(graph.node(p)["lb"], d["ptr"], d["idx"]), window_max(graph.node(p)["ub"], d["ptr"], d["idx"])
    return activation_bounds(d["kinds"], graph.node(p)["lb"], graph.node(p)["ub"])


def propagate(graph: Graph, reset: bool = False) -> bool:
    """Annotate every non-input node with interval bounds; return whether any tightened.

    Without ``reset`` the new bounds are intersected with the ones already there (which
    may come from LP tightening or data); with ``reset`` only the input bounds are kept.
    """
    changed = False
    for n in graph.topo():
        d = graph.node(n)
        if d["op"] == "input":
            continue
        lo, hi = node_interval(graph, n)
        if not reset:
            lo, hi = np.maximum(lo, d["lb"]), np.minimum(hi, d["ub"])
        # tightening counts as a change only beyond a relative tolerance; inf - inf is no change
        with np.errstate(invalid="ignore"):
            tighter_lo = np.isfinite(lo) & (lo > d["lb"] + 1e-9 * (1 + np.abs(lo)))
            tighter_hi = np.isfinite(hi) & (hi < d["ub"] - 1e-9 * (1 + np.abs(hi)))
        if (tighter_lo.any() or tighter_hi.any()
                or (reset and not (np.array_equal(lo, d["lb"]) and np.array_equal(hi, d["ub"])))):
            changed = True
        d["lb"], d["ub"] = lo, hi
    return changed


@dataclass
class IntervalBounds(Pass):
    """Propagate sound interval bounds from the input bounds through the graph."""

    name: ClassVar[str] = "interval_bounds"
    reset: bool = False

    def run(self, graph: Graph):
        return graph, propagate(graph, reset=self.reset)
