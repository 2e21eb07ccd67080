"""Passes and the pass manager.

A pass is a small dataclass with a ``name`` and its options as fields; ``run(graph)``
returns ``(graph, changed)`` (it may modify the graph in place and return it). The
:class:`PassManager` runs a pipeline of passes to a fixpoint; with ``debug=True`` it
lints after every pass and checks on random points inside the input bounds that the
graph still computes the same function (compare torch.fx's pass manager).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from nn2mip.errors import PassError
from nn2mip.ir import Graph


class Pass:
    """Base class of IR passes. Subclasses are dataclasses; options are their fields."""

    name: ClassVar[str] = "pass"
    #: a pass that only tightens bounds or relabels provably-stable units may be run per
    #: horizon step after the initial state changes; structural ones run once.
    bounds_only: ClassVar[bool] = False

    def run(self, graph: Graph) -> tuple[Graph, bool]:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, graph: Graph) -> tuple[Graph, bool]:
        return self.run(graph)


def random_points(graph: Graph, n: int = 64, seed: int = 0, scale: float = 3.0) -> np.ndarray:
    """Points inside the input bounds (infinite sides replaced by +-scale)."""
    rng = np.random.default_rng(seed)
    lb, ub = graph.input_bounds()
    lo = np.where(np.isfinite(lb), lb, np.where(np.isfinite(ub), ub - 2 * scale, -scale))
    hi = np.where(np.isfinite(ub), ub, lo + 2 * scale)
    return rng.uniform(lo, hi, size=(n, lo.size))


def check_same_function(before: Graph, after: Graph, points: np.ndarray, what: str, rtol=1e-7, atol=1e-7):
    y0, y1 = before.evaluate(points), after.evaluate(points)
    if y0.shape != y1.shape or not np.allclose(y0, y1, rtol=rtol, atol=atol):
        err = np.max(np.abs(y0 - y1)) if y0.shape == y1.shape else f"shape {y0.shape} -> {y1.shape}"
        raise PassError(f"{what} changed the function the graph computes (max difference {err})")


@dataclass
class PassManager:
    """Run ``passes`` in order, repeatedly, until none reports a change."""

    passes: list = field(default_factory=list)
    max_iterations: int = 20
    debug: bool = False
    log: list = field(default_factory=list)  # (iteration, pass name, changed, summary) records

    def run(self, graph: Graph) -> tuple[Graph, bool]:
        any_change = False
        points = random_points(graph) if self.debug else None
        for it in range(self.max_iterations):
            changed_this_round = False
            for p in self.passes:
                before = graph.copy() if self.debug else None
                graph, changed = p.run(graph)
                self.log.append((it, p.name, changed, graph.summary()))
                if self.debug:
                    graph.lint()
                    check_same_function(before, graph, points, f"pass {p.name!r}")
                changed_this_round |= changed
            any_change |= changed_this_round
            if not changed_this_round:
                break
        return graph, any_change
