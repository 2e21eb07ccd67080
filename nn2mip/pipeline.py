"""Passes, pass pipelines from names, and the pass manager.

A pass is a small dataclass with a ``name`` and its options as fields; ``run(graph)``
returns ``(graph, changed)`` (it may modify the graph in place and return it). Passes are
registered by name (:data:`nn2mip.passes.registry`, plugins through the entry-point group
``nn2mip.passes``), so :func:`build_pipeline` makes a pipeline from a string such as
``"drop_zero,fold_identity,interval_bounds(reset=True)"``. The :class:`PassManager` runs a
pipeline of passes to a fixpoint; with ``debug=True`` it lints after every pass and checks
on random points inside the input bounds that the graph still computes the same function
(compare torch.fx's pass manager).
"""

from __future__ import annotations

import ast
import dataclasses
import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from nn2mip.errors import PassError, PipelineError, RegistryError
from nn2mip.ir import Graph
from nn2mip.registry import passes as registry


class Pass:
    """Base class of IR passes. Subclasses are dataclasses; options are their fields."""

    name: ClassVar[str] = "pass"

    def run(self, graph: Graph) -> tuple[Graph, bool]:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, graph: Graph) -> tuple[Graph, bool]:
        return self.run(graph)


#: the name in a pipeline spec that stands for the default pipeline
DEFAULT = "default"
#: the default pipeline ``nn2mip.lower`` runs, by registered pass name
#: (``nn2mip.passes.default_passes()`` builds it)
DEFAULT_PIPELINE = ("drop_zero", "fold_identity", "interval_bounds", "stable_relu", "symbolic_bounds",
                    "dominated_max")


def build_pipeline(spec) -> list:
    """A list of pass objects from a pipeline spec.

    ``spec`` is a string of comma-separated entries, or a list of entries; an entry is

    - a registered pass name: ``"interval_bounds"`` (the pass with its default options);
    - a name with options as Python literals: ``"interval_bounds(reset=True)"``,
      ``"lp_bounds(max_units=50, time_limit=2.0)"``;
    - ``"default"``: the default pipeline (``nn2mip.passes.default_passes()``) in its place;
    - a :class:`Pass` object (or a Pass subclass, built with its default options), in a list.

    So ``build_pipeline("drop_zero,fold_identity,interval_bounds")`` equals
    ``[DropZero(), FoldIdentity(), IntervalBounds()]``. Raises
    :class:`~nn2mip.errors.RegistryError` for an unknown name (listing the registered
    passes) and :class:`~nn2mip.errors.PipelineError` for bad syntax or options.
    """
    if isinstance(spec, str):
        entries = _split_entries(spec)
        if not entries:
            raise PipelineError(f"passes={spec!r} names no pass; give pass names, e.g. "
                                "'drop_zero,interval_bounds', or passes=None for the naive build")
    else:
        try:
            entries = list(spec)  # a list, a tuple, any iterable of entries
        except TypeError:
            raise PipelineError("passes must be a string of pass names or a list of passes, got a "
                                f"{type(spec).__name__}") from None
    out = []
    for entry in entries:
        if isinstance(entry, str):
            out.extend(_build_entry(entry.strip(), spec))
        elif isinstance(entry, type) and issubclass(entry, Pass):
            out.append(entry())
        elif callable(getattr(entry, "run", None)) and isinstance(getattr(entry, "name", None), str):
            out.append(entry)
        else:
            raise PipelineError(f"pipeline entry {entry!r} is not a pass: give a pass name, a "
                                "'name(key=value)' string or a Pass object")
    return out


def _split_entries(text: str) -> list[str]:
    """Split at the commas outside brackets and quotes."""
    entries, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            entries.append(text[start:i])
            start = i + 1
    entries.append(text[start:])
    return [e.strip() for e in entries if e.strip()]


def _build_entry(entry: str, spec) -> list:
    name, paren, rest = entry.partition("(")
    name = name.strip()
    options = _parse_options(entry, rest) if paren else {}
    if name == DEFAULT:
        if options:
            raise PipelineError(f"pipeline entry {entry!r}: 'default' takes no options")
        return [registry.get(n)() for n in DEFAULT_PIPELINE]
    try:
        cls = registry.get(name)
    except RegistryError as exc:
        raise RegistryError(f"passes={spec!r}: {exc} (or 'default')") from None
    fields = [f.name for f in dataclasses.fields(cls) if f.init] if dataclasses.is_dataclass(cls) else []
    unknown = sorted(set(options) - set(fields))
    if unknown:
        raise PipelineError(f"pass {name!r} has no option(s) {', '.join(unknown)}; its options: "
                            f"{', '.join(fields) or 'none'}")
    try:
        return [cls(**options)]
    except (TypeError, ValueError) as exc:
        raise PipelineError(f"pipeline entry {entry!r}: {exc}") from None


def _parse_options(entry: str, rest: str) -> dict:
    """``key=value, ...)`` (the text after the name's parenthesis) as a dict of literals."""
    usage = "write options as name(key=value, ...) with Python literal values, e.g. interval_bounds(reset=True)"
    try:
        call = ast.parse(f"f({rest}", mode="eval").body
    except SyntaxError:
        raise PipelineError(f"pipeline entry {entry!r} does not parse: {usage}") from None
    if (not isinstance(call, ast.Call) or not isinstance(call.func, ast.Name) or call.args
            or any(k.arg is None for k in call.keywords)):
        raise PipelineError(f"pipeline entry {entry!r}: {usage}")
    options = {}
    for kw in call.keywords:
        try:
            options[kw.arg] = ast.literal_eval(kw.value)
        except (ValueError, TypeError, SyntaxError):
            raise PipelineError(f"pipeline entry {entry!r}: option {kw.arg} is not a literal; {usage}") from None
    return options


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
