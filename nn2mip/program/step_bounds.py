"""Bounds per step under a time budget: ``compile(..., bound_budget=seconds)``.

After the default passes (interval and symbolic bounds through time, stable ReLUs) each
graph copy about to be emitted — the network once, or every horizon step once its window's
bounds are set (so in MPC after every ``set_initial`` re-tightening) — gets LP-based bound
tightening (:class:`nn2mip.passes.LpBounds`: two LPs per still-unstable ReLU over the
triangle relaxation of the layers before it) and stable-ReLU removal again. Tightened output
bounds flow into the next step's window box.

The budget is seconds per build: step ``t`` may spend what is left divided by the steps left
(early steps from a fixed initial state have few unstable units, so what they leave rolls
on). A step that runs out keeps the bounds it had (LpBounds stops between units); a budget of
0 (or None) runs no LP. :class:`BoundReport` says what the LPs did.

The LPs run on highspy by default (``bound_solver="highspy"``, warm-started: ~6 ms an LP on the
24-ReLU pushing steps) or on CBC through python-mip (``"cbc"``, ~20 ms an LP there, python-mip
re-solving from scratch). :class:`~nn2mip.control.mip.MIPPlanner` uses CBC: in its worker
process, which also runs python-mip's CBC, highspy's LPs hung past the worker's 60 s watchdog
(the qualitative push_t quick run, three times of three).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from nn2mip.errors import ShapeError
from nn2mip.ir import Graph


@dataclass
class BoundReport:
    """What per-step LP bound tightening did in one build: per step (``steps``) and summed.
    ``bigm_range`` is the sum of ``u - l`` over the ReLUs that need a binary (the big-M
    constants' spread) before and after the LPs; ``binaries`` the count of such ReLUs."""

    budget: float = 0.0
    seconds: float = 0.0
    lps: int = 0
    tightened: int = 0
    stabilised: int = 0
    stopped: int = 0
    binaries_before: int = 0
    binaries_after: int = 0
    bigm_range_before: float = 0.0
    bigm_range_after: float = 0.0
    steps: list = field(default_factory=list)
    #: ``bound_method="milp"`` (:mod:`nn2mip.program.milp_bounds`): "lp" or "milp"
    method: str = "lp"
    #: the MILP stage, summed over the steps (0 with ``method="lp"``): its seconds (part of
    #: ``seconds``), MIPs solved, MIPs stopped at the per-bound limit, units it tightened /
    #: stabilised, and binaries and big-M spread as the LP stage left them
    milp_seconds: float = 0.0
    mips: int = 0
    milp_timeouts: int = 0
    milp_tightened: int = 0
    milp_stabilised: int = 0
    lp_binaries_after: int = 0
    lp_bigm_range_after: float = 0.0

    def add(self, step: dict) -> None:
        self.steps.append(step)
        for key in ("seconds", "lps", "tightened", "stabilised", "binaries_before", "binaries_after",
                    "bigm_range_before", "bigm_range_after"):
            setattr(self, key, getattr(self, key) + step[key])
        self.stopped += int(step["stopped"] is not None)
        for key in MILP_KEYS:
            setattr(self, key, getattr(self, key) + step.get(key, 0))
        self.lp_binaries_after += step.get("lp_binaries_after", step["binaries_after"])
        self.lp_bigm_range_after += step.get("lp_bigm_range_after", step["bigm_range_after"])

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("budget", "seconds", "lps", "tightened", "stabilised", "stopped",
                                           "binaries_before", "binaries_after", "bigm_range_before",
                                           "bigm_range_after")}
        if self.method != "lp":
            d.update({k: getattr(self, k) for k in ("method", *MILP_KEYS, "lp_binaries_after",
                                                    "lp_bigm_range_after")})
        d["steps"] = list(self.steps)
        return d


#: the MILP stage's per-step record entries that :class:`BoundReport` sums
MILP_KEYS = ("milp_seconds", "mips", "milp_timeouts", "milp_tightened", "milp_stabilised")


def check_budget(budget) -> float:
    """``bound_budget`` as seconds (None -> 0); a ShapeError for a negative, NaN or infinite one."""
    if budget is None:
        return 0.0
    try:
        b = float(budget)
    except (TypeError, ValueError):
        raise ShapeError(f"bound_budget must be seconds (a number >= 0) or None, got {budget!r}") from None
    if not math.isfinite(b) or b < 0:
        raise ShapeError(f"bound_budget must be finite seconds >= 0 (0 or None: no LP bounds), got {budget!r}")
    return b


def bigm_spread(graph: Graph) -> tuple[int, float]:
    """ReLUs that need a binary, and the sum of their pre-activation widths ``u - l``."""
    count, spread = 0, 0.0
    for n in graph.topo():
        if graph.op(n) != "act":
            continue
        needs, _ = graph.binary_relus(n)
        d = graph.node(graph.parents(n)[0])
        count += int(needs.sum())
        spread += float(np.sum((d["ub"] - d["lb"])[needs]))
    return count, spread


def _start_record(graph: Graph) -> dict:
    """A step's record before its LPs: binaries and big-M spread as they are."""
    b0, r0 = bigm_spread(graph)
    return dict(seconds=0.0, lps=0, tightened=0, stabilised=0, stopped=None, binaries_before=b0,
                binaries_after=b0, bigm_range_before=r0, bigm_range_after=r0)


def _finish_record(rec: dict, graph: Graph, stats: dict, t0: float) -> None:
    """Fill ``rec`` in from the LpBounds run's ``stats`` and the tightened ``graph``."""
    b1, r1 = bigm_spread(graph)
    rec.update(seconds=time.perf_counter() - t0, lps=stats["lps"], tightened=stats["tightened"],
               stabilised=stats["stabilised"], stopped=stats["stopped"], binaries_after=b1, bigm_range_after=r1)


def lp_tighten(graph: Graph, seconds: float, solver: str = "highspy") -> tuple[Graph, dict]:
    """Run LpBounds (its LPs on ``solver``) for at most ``seconds`` (then StableRelu) on ``graph``;
    returns the graph and the step's record (``lps``, ``tightened``, ``stabilised``, ``stopped``,
    widths)."""
    from nn2mip.passes import LpBounds, StableRelu

    rec = _start_record(graph)
    b0 = rec["binaries_before"]
    if seconds <= 0 or b0 == 0:
        rec["stopped"] = "budget" if seconds <= 0 and b0 else None
        return graph, rec
    t0 = time.perf_counter()
    lp = LpBounds(time_limit=seconds, progress=False, solver=solver)
    with np.errstate(invalid="ignore"):
        graph, changed = lp.run(graph)
        if changed:
            graph, _ = StableRelu().run(graph)
    _finish_record(rec, graph, lp.stats, t0)
    return graph, rec


SCOPES = ("horizon", "step")


def check_scope(scope: str) -> str:
    """``bound_scope`` checked: ``"horizon"`` or ``"step"``."""
    if scope not in SCOPES:
        raise ShapeError(f"bound_scope must be one of {SCOPES}, got {scope!r}")
    return scope


class HorizonLP:
    """One LP relaxation of the whole unroll, grown step by step (``bound_scope="horizon"``).

    The per-step LPs of :func:`lp_tighten` see a step's window as a box, so they cannot know
    that the states it holds are functions of the same actions: over a pushing horizon they
    tightened nothing. Here step ``t``'s graph joins one LP whose columns are the plan's actions
    (their boxes), the fixed initial window (columns fixed at its values) and every earlier
    step's units with their triangle rows, its window wired to those columns; its unstable
    units and its outputs (the next state, intersected with ``state_bounds``) are tightened
    over that LP. This is the LP relaxation of the big-M MIP of steps ``0..t`` (without the
    cost and any extra constraints), so every bound it proves holds for the MIP.
    """

    def __init__(self, solver: str = "highspy"):
        from nn2mip.passes import LpBounds

        self.solver = solver
        self.lp = LpBounds(solver=solver).new_lp()
        self._cols: dict = {}  # the last step's LP column per unit and node (for refine)

    def columns(self, lo, hi) -> np.ndarray:
        """Fresh columns in ``[lo, hi]`` (``lo == hi``: fixed values)."""
        return self.lp.add_cols(np.asarray(lo, float), np.asarray(hi, float))

    def tighten(self, graph: Graph, window: np.ndarray, seconds: float) -> tuple[Graph, dict, np.ndarray]:
        """Tighten ``graph`` (one step, its window's columns ``window``) for at most ``seconds``;
        returns the graph, the step's record (as :func:`lp_tighten`'s) and its outputs' columns."""
        from nn2mip.passes import LpBounds, StableRelu

        rec = _start_record(graph)
        inputs, start = {}, 0
        for node in graph.inputs:
            size = graph.node(node)["size"]
            inputs[node] = window[start:start + size]
            start += size
        t0 = time.perf_counter()
        # with no time left the step still joins the LP (later steps need its columns)
        lp = LpBounds(time_limit=max(seconds, 0.0) if seconds > 0 else None, max_units=None if seconds > 0 else 0,
                      progress=False, solver=self.solver)
        with np.errstate(invalid="ignore"):
            graph, changed, col = lp.tighten_on(self.lp, graph, inputs=inputs, outputs=True)
            if changed:
                graph, _ = StableRelu().run(graph)
        self._cols = col
        _finish_record(rec, graph, lp.stats, t0)
        if seconds <= 0:
            rec["stopped"] = "budget"
        out = np.concatenate([col[o] for o in graph.outputs])
        return graph, rec, out

    def refine(self, graph: Graph) -> None:
        """Bring the last step's rows up to ``graph``'s bounds once a later stage (the MILP one,
        :mod:`nn2mip.program.milp_bounds`) tightened them: the affine units' columns get the new
        boxes, and every ReLU that had triangle rows gets the new triangle's upper row (or
        ``y = z`` / ``y = 0`` where it turned stable). The old rows stay: they are looser, not
        wrong, so later steps' LPs see the tighter relaxation."""
        col = self._cols
        rows_lo, rows_hi, starts, cols, vals = [], [], [], [], []
        for n in graph.topo():
            d = graph.node(n)
            if n not in col or d["op"] == "input":
                continue
            c = col[n]
            if d["op"] == "act":
                (p,) = graph.parents(n)
                pc, lo, hi = col[p], graph.node(p)["lb"], graph.node(p)["ub"]
                for i in np.flatnonzero((c >= 0) & (pc >= 0) & (c != pc)):  # a ReLU with its own column
                    if hi[i] <= 0:
                        self.lp.set_bounds(c[[i]], [0.0], [0.0])
                        continue
                    starts.append(len(cols))
                    cols += [int(c[i]), int(pc[i])]
                    if lo[i] >= 0:  # y - z = 0
                        vals += [1.0, -1.0]
                        rows_lo.append(0.0)
                        rows_hi.append(0.0)
                    elif np.isfinite(lo[i]) and np.isfinite(hi[i]):  # (u - l) y - u z <= -u l
                        vals += [float(hi[i] - lo[i]), float(-hi[i])]
                        rows_lo.append(-np.inf)
                        rows_hi.append(float(-hi[i] * lo[i]))
                    else:
                        starts.pop()
                        del cols[-2:]
            elif d["op"] != "max":
                keep = c >= 0
                if keep.any():
                    self.lp.set_bounds(c[keep], d["lb"][keep], d["ub"][keep])
        if starts:
            self.lp.add_rows(np.asarray(rows_lo), np.asarray(rows_hi), starts, np.asarray(cols), np.asarray(vals))

    def bound_outputs(self, cols: np.ndarray, lo, hi) -> None:
        """State constraints on a step's output columns (the constant-0 ones need none)."""
        keep = cols >= 0
        if keep.any():
            self.lp.set_bounds(cols[keep], np.asarray(lo, float)[keep], np.asarray(hi, float)[keep])


__all__ = ["MILP_KEYS", "SCOPES", "BoundReport", "HorizonLP", "bigm_spread", "check_budget", "check_scope", "lp_tighten"]
