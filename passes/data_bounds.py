"""Data-derived bounds — UNSOUND by design, as in the paper.

Each non-input node's bounds become the range of its values over a dataset of inputs,
widened by ``margin`` times the range (plus ``abs_margin``) and intersected with the
bounds already there. These bounds are usually far tighter than sound ones, so many more
ReLUs become stable and get no binary — but an input outside the data's hull can drive a
unit beyond them: the MIP then no longer represents the network there, and may cut off
feasible (even optimal) plans or mis-predict states. The pass records this in
``graph.meta["unsound_bounds"] = True`` (with the reason under
``graph.meta["unsound_reason"]``) so ``compile`` can warn, and stores a sample of the data
in ``graph.meta["check_points"]``: the only points where the pass manager's debug check
can expect later passes (stable ReLU removal) to preserve the function.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from nn2mip.errors import ShapeError
from nn2mip.ir import Graph, activation_bounds
from nn2mip.pipeline import Pass


@dataclass
class DataBounds(Pass):
    """UNSOUND: bounds from the min/max of every node over ``data`` (N x input_size), widened.

    Args:
        data: the inputs the network will see, concatenated like ``graph.evaluate`` takes them.
        margin: widening on each side, as a fraction of the observed range.
        abs_margin: extra absolute widening (keeps constant units from zero-width bounds).
        include_inputs: also bound the input nodes by the data (by default the user's input
            bounds stay: they define the MIP's domain).
        max_check_points: how many data rows ``graph.meta["check_points"]`` keeps (0: none).
    """

    name: ClassVar[str] = "data_bounds"
    data: np.ndarray = field(default=None, repr=False)
    margin: float = 0.05
    abs_margin: float = 1e-6
    include_inputs: bool = False
    max_check_points: int = 256

    def __post_init__(self):
        if self.data is None:
            raise ShapeError("DataBounds needs data=: an (N, input_size) array of network inputs")
        self.data = np.atleast_2d(np.asarray(self.data, dtype=float))
        if self.data.shape[0] == 0:
            raise ShapeError("DataBounds got an empty dataset (0 rows)")
        if self.margin < 0 or self.abs_margin < 0:
            raise ShapeError(f"DataBounds margins must be >= 0, got margin={self.margin}, "
                             f"abs_margin={self.abs_margin}")

    def run(self, graph: Graph):
        if self.data.shape[1] != graph.input_size:
            raise ShapeError(f"DataBounds data has {self.data.shape[1]} columns but graph {graph.name!r} "
                             f"takes {graph.input_size} inputs")
        lb, ub = graph.input_bounds()
        outside = np.any((self.data < lb - 1e-9 * (1 + np.abs(lb))) | (self.data > ub + 1e-9 * (1 + np.abs(ub))),
                         axis=1)
        if outside.any():
            raise ShapeError(f"DataBounds: {int(outside.sum())} of {len(self.data)} data rows lie outside the "
                             f"graph's input bounds (first: row {int(np.argmax(outside))}); widen input_bounds "
                             "or drop those rows")
        vals = graph.evaluate_all(self.data)
        changed = False
        for n in graph.topo():
            d = graph.node(n)
            if d["op"] == "input" and not self.include_inputs:
                continue
            if d["op"] == "act":
                (p,) = graph.parents(n)
                lo, hi = activation_bounds(d["kinds"], graph.node(p)["lb"], graph.node(p)["ub"])
            else:
                v = vals[n]
                vmin, vmax = v.min(axis=0), v.max(axis=0)
                pad = self.margin * (vmax - vmin) + self.abs_margin
                lo, hi = vmin - pad, vmax + pad
            new_lb, new_ub = np.maximum(lo, d["lb"]), np.minimum(hi, d["ub"])
            tol = 1e-9 * (1 + np.abs(new_lb))
            changed |= bool(np.any(new_lb > d["lb"] + tol) or np.any(new_ub < d["ub"] - tol))
            d["lb"], d["ub"] = new_lb, new_ub
        meta = graph.meta
        meta["unsound_bounds"] = True
        meta["unsound_reason"] = (f"data_bounds: bounds from {self.data.shape[0]} data points with margin "
                                  f"{self.margin}; inputs outside the data may exceed them")
        if self.max_check_points > 0:
            meta["check_points"] = self.data[: self.max_check_points].copy()
        else:  # the debug check falls back to random points, and flags passes that rely on these bounds
            meta.pop("check_points", None)
        return graph, changed
