"""Passes and the pass manager.

A pass is a small dataclass with a ``name`` and its options as fields; ``run(graph)``
returns ``(graph, changed)`` (it may modify the graph in place and return it). The
:class:`PassManager` runs a pipeline of passes to a fixpoint; with ``debug=True`` it
lints after every pass and checks on random points inside the input bounds that the
graph still computes the same function (compare torch.fx's pass manager).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from nn2mip.errors import PassError
from nn2mip.ir import Graph


class Pass:
    """Base class of IR passes. Subclasses are dataclasses; options are their fields."""

    name: ClassVar[str] = "pass"

    def run(self, graph: Graph) -> tuple[Graph, bool]:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, graph: Graph) -> tuple[Graph, bool]:
        return self.run(graph)


def random_points(graph: Graph, n: int = 64, seed: int = 0, scale: float = 3.0) -> np.ndarray:
    """Points inside the input bounds (infinite sides replaced by +-scale).

    A quarter of them are corners of the box: interval bounds are attained there, so a
    pass that mislabels a unit as stable is most likely caught at a corner.
    """
    rng = np.random.default_rng(seed)
    lb, ub = graph.input_bounds()
    lo = np.where(np.isfinite(lb), lb, np.where(np.isfinite(ub), ub - 2 * scale, -scale))
    hi = np.where(np.isfinite(ub), ub, lo + 2 * scale)
    pts = rng.uniform(lo, hi, size=(n, lo.size))
    corners = n // 4
    pts[:corners] = np.where(rng.random((corners, lo.size)) < 0.5, lo, hi)
    return pts


def check_same_function(before: Graph, after: Graph, points: np.ndarray, what: str, rtol=1e-7, atol=1e-7):
    y0, y1 = before.evaluate(points), after.evaluate(points)
    if y0.shape != y1.shape or not np.allclose(y0, y1, rtol=rtol, atol=atol):
        err = np.max(np.abs(y0 - y1)) if y0.shape == y1.shape else f"shape {y0.shape} -> {y1.shape}"
        raise PassError(f"{what} changed the function the graph computes (max difference {err})")


@dataclass
class PassRecord:
    """One pass application in a :class:`PassManager` run (``PassManager.log``)."""

    iteration: int
    name: str
    changed: bool
    summary: object  # nn2mip.ir.Summary after the pass
    seconds: float
    ir: str | None = None  # str(graph) after the pass, when the manager records

    def __str__(self) -> str:
        flag = "changed" if self.changed else "no change"
        s = self.summary
        return (f"[{self.iteration}] {self.name:<16} {flag:<9} {self.seconds * 1e3:8.1f} ms  "
                f"nodes {s.nodes}, relu {s.relu}, id {s.id}, zero {s.zero}, binaries {s.binaries}, "
                f"nonzeros {s.nonzeros}")


@dataclass
class PassManager:
    """Run ``passes`` in order, repeatedly, until none reports a change.

    Args:
        passes: the pipeline, e.g. ``nn2mip.passes.default_passes()``.
        max_iterations: rounds of the whole pipeline at most (a fixpoint usually needs 2-3).
        debug: after every pass, lint the graph and check on random points inside the
            input bounds that it computes the same function; a pass that breaks it raises
            :class:`~nn2mip.errors.PassError` naming the pass. When a pass recorded
            ``graph.meta["check_points"]`` (data-derived bounds hold only on the data),
            those points are used instead.
        record: keep ``str(graph)`` before the run (:attr:`initial_ir`) and after each pass
            in :attr:`log` — what ``nn2mip inspect`` prints (:meth:`format_log`).
        check_points: how many random points the debug check uses.
    """

    passes: list = field(default_factory=list)
    max_iterations: int = 20
    debug: bool = False
    record: bool = False
    check_points: int = 64
    log: list = field(default_factory=list)  # PassRecord entries, in order
    initial_ir: str | None = None
    initial_summary: object = None

    def run(self, graph: Graph) -> tuple[Graph, bool]:
        any_change = False
        random = random_points(graph, n=self.check_points) if self.debug else None
        self.initial_summary = graph.summary()
        if self.record:
            self.initial_ir = str(graph)
        for it in range(self.max_iterations):
            changed_this_round = False
            for p in self.passes:
                before = graph.copy() if self.debug else None
                t0 = time.perf_counter()
                graph, changed = p.run(graph)
                dt = time.perf_counter() - t0
                self.log.append(PassRecord(it, p.name, bool(changed), graph.summary(), dt,
                                           str(graph) if self.record else None))
                if self.debug:
                    _debug_check(p, before, graph, random)
                changed_this_round |= changed
            any_change |= changed_this_round
            if not changed_this_round:
                break
        return graph, any_change

    def format_log(self, ir: bool = True) -> str:
        """The run as text: the IR before, then each pass (with the IR after it if it changed)."""
        lines = []
        if self.initial_summary is not None:
            s = self.initial_summary
            lines.append(f"before passes: nodes {s.nodes}, relu {s.relu}, id {s.id}, zero {s.zero}, "
                         f"binaries {s.binaries}, nonzeros {s.nonzeros}")
        if ir and self.initial_ir:
            lines.append(self.initial_ir)
        for rec in self.log:
            lines.append(str(rec))
            if ir and rec.changed and rec.ir:
                lines.append(rec.ir)
        return "\n".join(lines)


def _debug_check(p, before: Graph, after: Graph, random: np.ndarray) -> None:
    from nn2mip.errors import IRLintError

    try:
        after.lint()
    except IRLintError as exc:
        raise PassError(f"pass {p.name!r} left a broken graph: {exc}") from exc
    meta = getattr(after, "meta", {}) or {}
    points = meta.get("check_points", random)
    check_same_function(before, after, points, f"pass {p.name!r}")
