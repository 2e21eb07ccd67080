"""The partition-based formulation of a ReLU (Tsay, Kronqvist, Thebelt and Misener,
"Partition-based formulations for mixed-integer optimization of trained ReLU neural
networks", NeurIPS 2021), written at emission on top of big-M.

For ``y = max(0, w.x + b)`` with ``x`` in the box ``[L, U]`` and the binary ``a`` (1 where the
unit is active), split the inputs into ``N`` sets ``S_1..S_N``. Each part ``v_n = sum_{S_n} w_i x_i``
has interval bounds ``l_n <= v_n <= u_n`` over the box, and an auxiliary ``p_n``, its active
share (``p_n = v_n`` when ``a = 1``, 0 when ``a = 0``)::

    y = sum_n p_n + b a
    a l_n <= p_n <= a u_n                        (per part)
    (1 - a) l_n <= v_n - p_n <= (1 - a) u_n      (per part)

At ``a = 1`` the parts are the ``v_n`` and ``y = w.x + b``; at ``a = 0`` every ``p_n`` is 0 and so
is ``y``. With big-M's ``y >= w.x + b`` and ``y >= 0`` (the paper's two sum rows, written once in
terms of the pre-activation) this is exact. ``N = 1`` is big-M with interval bounds; ``N`` equal
to the fan-in is the convex hull of the unit over the box (the ideal formulation, as an extended
formulation): ``N`` trades the relaxation's strength for ``N`` variables and ``4 N + 1`` rows.

nn2mip keeps big-M's rows (their ``l, u`` are the bound passes' pre-activation bounds, often
much tighter than the interval sums over the box that bound the parts): the LP relaxation is
the intersection of both, never weaker than big-M's. The box is the IR's bounds of the unit's
inputs as emitted (sound for every point the program admits: fixing inputs or the initial
state only narrows it).

Partitions (``strategy``): ``"sorted"`` (OMLT's default: inputs sorted by weight, split into
``N`` equal-size sets) or ``"random"`` (equal-size sets of a random permutation, ``seed``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mip
import numpy as np

from nn2mip.emit import _Rows, safe_name
from nn2mip.errors import Nn2mipError
from nn2mip.formulations.base import Formulation

STRATEGIES = ("sorted", "random")


class PartitionError(Nn2mipError, ValueError):
    """A bad partition option (``n`` below 1, an unknown strategy)."""


@dataclass
class PartUnit:
    """One unstable ReLU as the partition formulation sees it: output column ``y``, binary
    column ``a``, bias ``b``, input columns ``cols`` with weights ``w`` and their IR box
    ``[lo, hi]``; ``name`` is its emitted name."""

    name: str
    y: int
    a: int
    b: float
    cols: np.ndarray
    w: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def column_box(graph, rec, node: str) -> dict:
    """Model column index -> ``(lo, hi)`` from the IR bounds of ``node``'s parents (the
    inputs of its affine rows), intersected where one variable feeds it twice (an ID alias)."""
    box: dict = {}
    for p in graph.parents(node):
        V = rec.values[p][0]
        lb, ub = graph.node(p)["lb"], graph.node(p)["ub"]
        for j, v in enumerate(V):
            if v is None:
                continue
            old = box.get(v.idx)
            lo, hi = float(lb[j]), float(ub[j])
            box[v.idx] = (lo, hi) if old is None else (max(old[0], lo), min(old[1], hi))
    return box


def part_units(graph, rec) -> list:
    """The unstable ReLUs of one emitted graph copy (a record made with ``keep_rows=True``)
    whose pre-activation is an emitted affine row; a ReLU fed straight by an input has one
    input, and big-M is already its convex hull."""
    out = []
    for act, (units, bins) in rec.binaries.items():
        parent = rec.parents.get(act)
        if parent not in rec.affine:
            continue
        live, colidx, rows, bias = rec.affine[parent]
        where = {int(j): r for r, j in enumerate(live)}
        box = column_box(graph, rec, parent)
        V = rec.values[act][0]
        for j, a in zip(units, bins):
            r = where[int(j)]
            nz = np.flatnonzero(rows[r])
            cols = colidx[nz]
            lo = np.array([box[int(c)][0] for c in cols])
            hi = np.array([box[int(c)][1] for c in cols])
            out.append(PartUnit(V[j].name, V[j].idx, a.idx, float(bias[r]), cols, rows[r, nz], lo, hi))
    return out


def split(w: np.ndarray, n: int, strategy: str = "sorted", rng=None) -> list:
    """Index sets of the ``min(n, len(w))`` parts: equal sizes, of the weights sorted
    (``"sorted"``) or of a random permutation (``"random"``, from ``rng``)."""
    order = np.argsort(w, kind="stable") if strategy == "sorted" else rng.permutation(len(w))
    return [s for s in np.array_split(order, min(n, len(w))) if s.size]


def part_bounds(w, lo, hi):
    """Interval bounds ``(l, u)`` of ``sum w_i x_i`` over the box ``[lo, hi]``."""
    a, b = w * lo, w * hi
    return float(np.minimum(a, b).sum()), float(np.maximum(a, b).sum())


class Partition(Formulation):
    """Big-M plus the partition-based rows of Tsay et al. (2021) for every unstable ReLU fed
    by an affine row: ``n`` parts of its inputs, one auxiliary variable and four rows per part,
    and one row linking the parts to the output (module docstring).

    Args:
        n: parts per unit (at most its fan-in; 1 adds big-M with interval bounds again).
        strategy: ``"sorted"`` (inputs sorted by weight, equal-size parts, OMLT's default) or
            ``"random"`` (equal-size parts of a random permutation).
        seed: the random permutations' seed.
    """

    name = "partition"
    keeps_rows = True

    def __init__(self, n: int = 2, strategy: str = "sorted", seed: int = 0):
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise PartitionError(f"Partition(n=...) takes a whole number of parts >= 1, got {n!r}")
        if strategy not in STRATEGIES:
            raise PartitionError(f"unknown partition strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
        self.n, self.strategy, self.seed = int(n), strategy, int(seed)

    def __repr__(self):
        return f"Partition(n={self.n}, strategy={self.strategy!r}, seed={self.seed})"

    def extend(self, model, graph, record, prefix: str = "") -> int:
        units = part_units(graph, record)
        rng = np.random.default_rng(self.seed)
        rows = _Rows()
        aux = record.extra.setdefault(self.name, [])
        added = n_rows = 0
        for u in units:
            parts = split(u.w, self.n, self.strategy, rng)
            pvars, link_idx, link_val = [], [u.y], [1.0]
            for s, S in enumerate(parts):
                lo_s, hi_s = part_bounds(u.w[S], u.lo[S], u.hi[S])
                p = model.add_var(name=safe_name(f"{u.name}_p{s}"), lb=min(0.0, lo_s), ub=max(0.0, hi_s))
                pvars.append(p)
                aux.append((p, u.a, u.cols[S], u.w[S]))
                link_idx.append(p.idx)
                link_val.append(-1.0)
                base = safe_name(f"{u.name}_q{s}")
                # a l <= p <= a u, and (1 - a) l <= v - p <= (1 - a) u with v = w_S . x_S
                k = S.size
                idx = np.concatenate([[p.idx, u.a, p.idx, u.a], u.cols[S], [p.idx, u.a], u.cols[S], [p.idx, u.a]])
                val = np.concatenate([[1.0, -lo_s, 1.0, -hi_s], u.w[S], [-1.0, lo_s], u.w[S], [-1.0, hi_s]])
                starts = np.array([0, 2, 4, 4 + k + 2, 4 + 2 * (k + 2)])
                rows.extend(idx, val, starts, [mip.GREATER_OR_EQUAL, mip.LESS_OR_EQUAL] * 2,
                            [0.0, 0.0, lo_s, hi_s], [f"{base}_al", f"{base}_au", f"{base}_il", f"{base}_iu"])
            link_idx.append(u.a)
            link_val.append(-u.b)
            rows.extend(link_idx, link_val, [0, len(link_idx)], [mip.EQUAL], [0.0], [safe_name(f"{u.name}_psum")])
            added += len(pvars)
            n_rows += 4 * len(pvars) + 1
        rows.flush(model)
        record.n_vars += added
        record.n_rows += n_rows
        return added

    def complete_start(self, records, pairs: dict) -> None:
        for rec in records:
            for p, a, cols, w in rec.extra.get(self.name, ()):
                if a in pairs and all(int(c) in pairs for c in cols):
                    x = np.array([pairs[int(c)][1] for c in cols])
                    pairs[p.idx] = (p, float(pairs[a][1] * (w @ x)))


__all__ = ["Partition", "PartitionError", "STRATEGIES", "part_units", "split", "part_bounds"]
