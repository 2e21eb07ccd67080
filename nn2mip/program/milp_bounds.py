"""MILP-based bound tightening (``compile(..., bound_budget=s, bound_method="milp")``).

The progressive tightening of MIPVerify (Tjeng, Xiao and Tedrake, ICLR 2019): after the LP
stage (:mod:`nn2mip.program.step_bounds`), the units are visited layer by layer while one
MIP of the program so far is grown: every affine unit a column with its row, every unstable
ReLU ``y = relu(z)`` its big-M rows with a binary ``d``
(``y >= 0, y >= z, y <= u d, y <= z - l (1 - d)``), stable units exact. Before a layer's
rows join, each of its units that feeds an unstable ReLU (and, with ``outputs=True``, every
output unit: the next state's bounds) is maximised and minimised over that MIP with a short
time limit, and only HiGHS' proven dual bound (``mip_dual_bound`` through highspy) is taken,
widened outward by ``tolerance``; never an incumbent, and never CBC's bound, which is false
when its time limit falls inside the root cut loop. The layer then joins the MIP with the
tightened bounds, so later layers (and later horizon steps) build on them.

Where it pays: a unit whose program so far has no binary gets no MIP (the LP stage solved
that program exactly, so a MIP cannot do better); the first layer of a step from a fixed
initial state is an affine map of the action box. The cost grows with the binaries before a
unit; the per-bound limit (``bound_milp_time``) and the build's budget bound it. A MIP that
stops at its limit still returns its proven dual bound, which is intersected with the LP
stage's (so bounds only tighten).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from nn2mip.errors import ShapeError, SolverError
from nn2mip.ir import ID, RELU, Graph
from nn2mip.passes.lp_bounds import LpBounds, _HighspyLP

METHODS = ("lp", "milp")
#: seconds per bound MIP when ``bound_milp_time`` is not given
DEFAULT_MILP_TIME = 0.5


def check_method(method: str) -> str:
    """``bound_method`` checked: ``"lp"`` or ``"milp"``."""
    if method not in METHODS:
        raise ShapeError(f"bound_method must be one of {METHODS} ('milp': the LP stage, then MIPs over the "
                         f"program so far for the units left unstable), got {method!r}")
    return method


def check_milp_time(seconds) -> float:
    """``bound_milp_time`` as seconds: finite and > 0 (None: the default)."""
    if seconds is None:
        return DEFAULT_MILP_TIME
    try:
        s = float(seconds)
    except (TypeError, ValueError):
        raise ShapeError(f"bound_milp_time must be seconds per bound MIP (a number > 0), got {seconds!r}") from None
    if not math.isfinite(s) or s <= 0:
        raise ShapeError(f"bound_milp_time must be finite seconds > 0 per bound MIP, got {seconds!r}")
    return s


class _HighspyMILP(_HighspyLP):
    """The growing program as a MIP on highspy; :meth:`optimum` returns HiGHS' proven dual bound."""

    def __init__(self, per_bound: float):
        super().__init__()
        # the LP backend's warm-start settings do not apply: every MIP starts with presolve
        self.h.setOptionValue("presolve", "choose")
        self.h.setOptionValue("simplex_strategy", 1)
        self.h.setOptionValue("mip_feasibility_tolerance", 1e-7)
        # only the dual bound counts: the sub-MIP heuristics (RENS, RINS), which look for
        # incumbents, took 3/4 of a 33-binary bound MIP's time here (2.4 s -> 0.7 s without them)
        self.h.setOptionValue("mip_heuristic_run_rens", False)
        self.h.setOptionValue("mip_heuristic_run_rins", False)
        self.per_bound = float(per_bound)
        self.binaries = 0
        self.solves = 0
        self.timeouts = 0

    def add_binaries(self, k: int) -> np.ndarray:
        idx = self.add_cols(np.zeros(k), np.ones(k))
        self.h.changeColsIntegrality(k, idx.astype(np.int32), np.ones(k, np.uint8))  # kInteger
        self.binaries += k
        return idx

    def optimum(self, cols, coefs, sense: int, time_left: float) -> float | None:
        """A proven bound on min (sense=+1) / max (sense=-1) of ``coefs @ x[cols]`` over the MIP
        within ``min(per_bound, time_left)`` seconds: HiGHS' dual bound, None when it has none."""
        hs = self._hs
        if self._last is not None:
            self.h.changeColsCost(len(self._last), self._last, np.zeros(len(self._last)))
        cols = np.asarray(cols, np.int32)
        self.h.changeColsCost(len(cols), cols, sense * np.asarray(coefs, float))
        self._last = cols
        self.h.setOptionValue("time_limit", max(min(self.per_bound, float(time_left)), 1e-3))
        if self.h.run() == hs.HighsStatus.kError and self.h.getModelStatus() == hs.HighsModelStatus.kNotset:
            self.h.setOptionValue("threads", 0)  # the process' scheduler runs another count (see _HighspyLP)
            if self.h.run() == hs.HighsStatus.kError:
                raise SolverError("HiGHS (highspy) refused to solve the bound-tightening MIP")
        self.solves += 1
        status = self.h.getModelStatus()
        if status == hs.HighsModelStatus.kTimeLimit:
            self.timeouts += 1
        elif status != hs.HighsModelStatus.kOptimal:
            return None  # infeasible (state bounds that cannot be met) or an error: keep the bounds
        dual = self.h.getInfo().mip_dual_bound  # a lower bound on min(sense * objective): proven
        if not np.isfinite(dual):
            return None
        return sense * dual


@dataclass
class MilpBounds(LpBounds):
    """Tighten pre-activation bounds with MIPs over the program so far (see the module doc).

    ``time_limit`` bounds the run, ``per_bound`` each MIP. :attr:`stats` holds, besides
    :class:`~nn2mip.passes.LpBounds`' keys (``lps`` counts the MIPs), ``timeouts`` (MIPs that
    stopped at ``per_bound``; their dual bound still counts) and ``skipped`` (units whose
    program so far has no binary)."""

    name: ClassVar[str] = "milp_bounds"
    solver: str = "highspy"
    per_bound: float = DEFAULT_MILP_TIME
    #: outward widening of every dual bound, relative: v -/+ tolerance * (1 + |v|) (the MIP's
    #: integrality tolerance lets a binary sit 1e-7 off, a big-M of ~10 times that)
    tolerance: float = 1e-5

    def __post_init__(self):
        if self.solver != "highspy":
            raise SolverError("MILP bound tightening runs on highspy only: its mip_dual_bound is proven, while "
                              "CBC's bound is false when its time limit falls inside the root cut loop")
        check_milp_time(self.per_bound)

    def new_lp(self):
        return _HighspyMILP(self.per_bound)

    def tighten_on(self, lp, graph: Graph, inputs: dict | None = None, outputs: bool = False):
        self._skipped = 0
        t0, solves, timeouts = time.perf_counter(), lp.solves, lp.timeouts
        graph, changed, col = super().tighten_on(lp, graph, inputs=inputs, outputs=outputs)
        self.stats.update(skipped=self._skipped, timeouts=lp.timeouts - timeouts, mips=lp.solves - solves,
                          seconds=time.perf_counter() - t0)
        return graph, changed, col

    def _tighten(self, lp, d: dict, i: int, terms, left, stats, both: bool = False) -> bool:
        if lp.binaries == 0:  # the program so far is an LP: the LP stage's bound is its optimum
            self._skipped += 1
            return False
        return super()._tighten(lp, d, i, terms, left, stats, both=both)

    def _add_act(self, lp, graph: Graph, n: str, col: dict) -> np.ndarray:
        d = graph.node(n)
        (p,) = graph.parents(n)
        pc = col[p]
        lo_, u = graph.node(p)["lb"], graph.node(p)["ub"]
        k = d["kinds"]
        relu = (k == RELU) & (lo_ < 0) & (u > 0) & (pc >= 0) & np.isfinite(lo_) & np.isfinite(u)
        if (k == RELU)[(lo_ < 0) & (u > 0) & (pc >= 0) & ~relu].any():
            return super()._add_act(lp, graph, n, col)  # an unbounded unit: big-M cannot write it
        out = np.full(d["size"], -1, dtype=np.int64)
        alias = (k == ID) | ((k == RELU) & (lo_ >= 0))
        out[alias] = pc[alias]
        idx = np.flatnonzero(relu)
        if idx.size == 0:
            return out
        y = lp.add_cols(np.zeros(idx.size), u[idx])
        b = lp.add_binaries(idx.size)
        out[idx] = y
        starts, cols, vals, lo, hi = [], [], [], [], []
        for j, i in enumerate(idx):
            z, l_, u_ = int(pc[i]), float(lo_[i]), float(u[i])
            for row, bounds in (([(y[j], 1.0), (z, -1.0)], (0.0, np.inf)),                 # y >= z
                                ([(y[j], 1.0), (b[j], -u_)], (-np.inf, 0.0)),              # y <= u d
                                ([(y[j], 1.0), (z, -1.0), (b[j], -l_)], (-np.inf, -l_))):  # y <= z - l (1 - d)
                starts.append(len(cols))
                cols += [int(c) for c, _ in row]
                vals += [v for _, v in row]
                lo.append(bounds[0])
                hi.append(bounds[1])
        lp.add_rows(np.asarray(lo), np.asarray(hi), starts, np.asarray(cols), np.asarray(vals))
        return out


class HorizonMILP:
    """One MIP of the whole unroll, grown step by step (``bound_scope="horizon"``): the
    counterpart of :class:`~nn2mip.program.step_bounds.HorizonLP` with binaries. Its columns
    are the plan's actions (their boxes; discrete actions relaxed to them), the fixed initial
    window and every earlier step's units with their big-M rows: the big-M MIP of steps
    ``0..t`` without the cost and extra constraints, so every bound it proves holds for the
    program."""

    def __init__(self, per_bound: float):
        self.per_bound = check_milp_time(per_bound)
        self.lp = MilpBounds(per_bound=self.per_bound).new_lp()

    def columns(self, lo, hi) -> np.ndarray:
        return self.lp.add_cols(np.asarray(lo, float), np.asarray(hi, float))

    def tighten(self, graph: Graph, window: np.ndarray, seconds: float) -> tuple[Graph, dict, np.ndarray]:
        """Tighten ``graph`` (one step, its window's columns ``window``) for at most ``seconds``;
        returns the graph, the MILP stage's stats and its outputs' columns."""
        from nn2mip.passes import StableRelu

        inputs, start = {}, 0
        for node in graph.inputs:
            size = graph.node(node)["size"]
            inputs[node] = window[start:start + size]
            start += size
        # with no time left the step still joins the MIP (later steps need its columns)
        mb = MilpBounds(per_bound=self.per_bound, time_limit=seconds if seconds > 0 else None,
                        max_units=None if seconds > 0 else 0, progress=False)
        with np.errstate(invalid="ignore"):
            graph, changed, col = mb.tighten_on(self.lp, graph, inputs=inputs, outputs=True)
            if changed:
                graph, _ = StableRelu().run(graph)
        out = np.concatenate([col[o] for o in graph.outputs])
        return graph, mb.stats, out

    def bound_outputs(self, cols: np.ndarray, lo, hi) -> None:
        keep = cols >= 0
        if keep.any():
            self.lp.set_bounds(cols[keep], np.asarray(lo, float)[keep], np.asarray(hi, float)[keep])


def milp_tighten(graph: Graph, seconds: float, per_bound: float) -> tuple[Graph, dict]:
    """:class:`MilpBounds` on ``graph`` alone (its inputs a box) for at most ``seconds``, then
    StableRelu; returns the graph and the stage's stats (``bound_scope="step"``, networks)."""
    from nn2mip.passes import StableRelu

    if seconds <= 0:
        return graph, dict(lps=0, units=0, tightened=0, stabilised=0, seconds=0.0, stopped="budget", skipped=0,
                           timeouts=0, mips=0)
    mb = MilpBounds(per_bound=per_bound, time_limit=seconds, progress=False)
    with np.errstate(invalid="ignore"):
        graph, changed = mb.run(graph)
        if changed:
            graph, _ = StableRelu().run(graph)
    return graph, mb.stats


def add_milp_record(rec: dict, graph: Graph, stats: dict) -> None:
    """Extend a step's LP-stage record (:mod:`nn2mip.program.step_bounds`) by the MILP stage's
    ``stats``: its entries (``MILP_KEYS``), the LP stage's binaries and spread kept as
    ``lp_*_after``, the totals after both stages, and ``seconds`` covering both."""
    from nn2mip.program.step_bounds import bigm_spread

    b1, r1 = bigm_spread(graph)
    rec.update(lp_binaries_after=rec["binaries_after"], lp_bigm_range_after=rec["bigm_range_after"],
               binaries_after=b1, bigm_range_after=r1, milp_seconds=stats["seconds"], mips=stats["mips"],
               milp_timeouts=stats["timeouts"], milp_tightened=stats["tightened"],
               milp_stabilised=stats["stabilised"], milp_skipped=stats["skipped"], milp_stopped=stats["stopped"])
    rec["seconds"] += stats["seconds"]


__all__ = ["DEFAULT_MILP_TIME", "add_milp_record", "METHODS", "HorizonMILP", "MilpBounds", "check_method", "check_milp_time",
           "milp_tighten"]
