"""The affine pieces of a (sparsified) ReLU network, read off its compiled IR.

With ``r`` unstable ReLU units left, the network is affine on each region where the
activation pattern (which ReLUs are on) is constant. :func:`affine_pieces` enumerates the
``2^r`` patterns (so keep ``r`` small: this is for sparsified models), linearises the IR
under each (ReLU -> ID when on, Zero when off) and reads the output map and the ReLUs'
pre-activations as affine functions of the input. :func:`to_sympy` turns the pieces into a
``sympy.Piecewise`` with the region inequalities; :func:`region_agreement` compares a
partition with a reference one after matching pieces optimally.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from nn2mip.ir import ID, RELU, ZERO, Graph

MAX_RELUS = 16


@dataclass
class Piece:
    """One activation pattern: ``y = A x + c`` where ``sign(G x + h) == pattern`` (1 on, 0 off)."""

    pattern: tuple
    A: np.ndarray  # (out, in)
    c: np.ndarray  # (out,)
    G: np.ndarray  # (r, in): pre-activations of the ReLU units under this pattern
    h: np.ndarray  # (r,)


def relu_units(graph: Graph) -> list[tuple[str, int]]:
    """``(activation node, unit)`` of every ReLU unit in topological order."""
    return [(n, int(u)) for n in graph.topo() if graph.op(n) == "act"
            for u in np.flatnonzero(graph.node(n)["kinds"] == RELU)]


def _affine_of(f, n_in: int):
    """Read an affine map from a function on batches: f(x) = x @ A.T + c."""
    pts = np.vstack([np.zeros(n_in), np.eye(n_in)])
    v = f(pts)
    c = v[0]
    return (v[1:] - c).T, c


def affine_pieces(graph: Graph) -> list[Piece]:
    """All ``2^r`` activation patterns of ``graph``'s ReLU units with their affine maps."""
    units = relu_units(graph)
    if len(units) > MAX_RELUS:
        raise ValueError(f"the graph has {len(units)} ReLU units; enumerating 2^{len(units)} patterns is "
                         f"limited to {MAX_RELUS} units (sparsify further, or lower with input bounds so "
                         "stable units disappear)")
    n_in = graph.input_size
    pieces = []
    for pattern in itertools.product((1, 0), repeat=len(units)):
        lin = graph.copy()
        for (node, u), on in zip(units, pattern):
            k = lin.node(node)["kinds"].copy()
            k[u] = ID if on else ZERO
            lin.node(node)["kinds"] = k
        A, c = _affine_of(lin.evaluate, n_in)

        def pre(x, lin=lin):
            vals = lin.evaluate_all(x)
            return np.stack([vals[lin.parents(node)[0]][:, u] for node, u in units], axis=1) if units \
                else np.zeros((x.shape[0], 0))
        G, h = _affine_of(pre, n_in)
        pieces.append(Piece(tuple(pattern), A, c, G.reshape(len(units), n_in), h.reshape(len(units))))
    return pieces


def pattern_codes(graph: Graph, x) -> np.ndarray:
    """(N,) int: the activation pattern of each point, bits in :func:`relu_units` order (first = MSB)."""
    units = relu_units(graph)
    vals = graph.evaluate_all(x)
    code = np.zeros(np.asarray(x).shape[0], dtype=np.int64)
    for node, u in units:
        code = code * 2 + (vals[graph.parents(node)[0]][:, u] > 0)
    return code


def piece_code(piece: Piece) -> int:
    code = 0
    for b in piece.pattern:
        code = code * 2 + int(b)
    return code


def to_sympy(pieces: list[Piece], points=None, digits: int = 4, symbols=None):
    """A ``sympy.Piecewise`` of the pieces (output 0), coefficients rounded to ``digits``.

    With ``points`` (N, in), only patterns that occur at some point are kept (the others
    have empty regions in the domain).
    """
    import sympy as sp

    n_in = pieces[0].A.shape[1]
    xs = symbols or sp.symbols(" ".join(f"x{i + 1}" for i in range(n_in)))
    xs = xs if isinstance(xs, (tuple, list)) else (xs,)
    occurs = None
    if points is not None:
        occurs = set()
        for p in pieces:
            pre = points @ p.G.T + p.h
            on = np.array(p.pattern, bool)
            inside = np.all(np.where(on, pre > 0, pre <= 0), axis=1)
            if inside.any():
                occurs.add(p.pattern)

    def lin(row, const):
        return sum(sp.Float(round(float(a), digits), digits + 2) * x for a, x in zip(row, xs)) \
            + sp.Float(round(float(const), digits), digits + 2)

    args = []
    for p in pieces:
        if occurs is not None and p.pattern not in occurs:
            continue
        conds = [(lin(g, hh) > 0) if on else (lin(g, hh) <= 0) for g, hh, on in zip(p.G, p.h, p.pattern)]
        args.append((lin(p.A[0], p.c[0]), sp.And(*conds) if conds else sp.true))
    return sp.Piecewise(*args)


def region_agreement(reference, found) -> tuple[float, dict]:
    """Fraction of points whose piece matches, after optimally matching the found pieces to the
    reference ones (one-to-one; unmatched pieces count as wrong). Returns (fraction, mapping)."""
    reference, found = np.asarray(reference), np.asarray(found)
    ref_ids, f_ids = np.unique(reference), np.unique(found)
    conf = np.array([[np.sum((found == f) & (reference == r)) for r in ref_ids] for f in f_ids])
    best, best_map = -1, {}
    if len(f_ids) <= 8 and len(ref_ids) <= 8:
        k = min(len(f_ids), len(ref_ids))
        for fs in itertools.permutations(range(len(f_ids)), k) if len(f_ids) >= len(ref_ids) else [None]:
            if fs is None:
                break
            score = sum(conf[f, r] for r, f in enumerate(fs))
            if score > best:
                best, best_map = score, {int(f_ids[f]): int(ref_ids[r]) for r, f in enumerate(fs)}
        if len(f_ids) < len(ref_ids):
            for rs in itertools.permutations(range(len(ref_ids)), len(f_ids)):
                score = sum(conf[f, r] for f, r in enumerate(rs))
                if score > best:
                    best, best_map = score, {int(f_ids[f]): int(ref_ids[r]) for f, r in enumerate(rs)}
    else:  # greedy on the largest overlaps
        c = conf.astype(float).copy()
        best = 0
        for _ in range(min(c.shape)):
            f, r = np.unravel_index(np.argmax(c), c.shape)
            best += conf[f, r]
            best_map[int(f_ids[f])] = int(ref_ids[r])
            c[f, :] = -1
            c[:, r] = -1
    return float(best) / max(reference.size, 1), best_map
