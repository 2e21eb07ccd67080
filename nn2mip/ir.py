"""The IR: a piecewise-linear network as a ``networkx.DiGraph`` of layers.

The IR knows nothing about solvers (compare OMLT's network definition). Four node ops:

``input``
    a vector fed from outside; ``size`` units.
``affine``
    ``y = sum_p W_p @ x_p + b`` over its parents ``p``. Each in-edge carries its matrix
    ``W`` of shape ``(size, parent_size)``; the node carries ``bias`` of shape ``(size,)``.
    Several parents express skips (a residual ``y_t + f(x)``, or the identity part of a
    mixed layer) without copying units.
``act``
    an element-wise activation of its single parent, one *kind* per unit:
    ``RELU``, ``ID`` (identity) or ``ZERO``. A layer may mix the three kinds, which is
    what the sparsifier produces.
``max``
    ``y_i = max_{j in window_i} x_j`` over a window of units of its single parent (max
    pooling). The windows are stored flat, CSR style: node attributes ``ptr`` (``size + 1``
    offsets) and ``idx`` (parent unit indices), window ``i`` being
    ``idx[ptr[i]:ptr[i + 1]]``; every window is non-empty.

Edge matrices are dense ``numpy`` arrays or ``scipy.sparse`` CSR arrays (convolutions and
pooling: a 3x3 kernel on a 28x28 image has 9 nonzeros per row, not 784); every consumer
takes both, through the helpers below (:func:`nnz`, :func:`used_cols`, :func:`pos_neg`, ...).

Every node carries per-unit bounds ``lb`` and ``ub`` of its *output* (``-inf``/``+inf``
when unknown). The pre-activation bounds of an ``act`` node are its parent's bounds.
``graph.outputs`` is an ordered list of node names; the network's output is the
concatenation of their values. ``graph.inputs`` is the ordered list of input nodes.

The IR evaluates itself with numpy (:meth:`Graph.evaluate`), the oracle every pass is
tested against.
"""

from __future__ import annotations

import copy as _copy
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import scipy.sparse as sp

from nn2mip.errors import IRLintError, ShapeError

RELU, ID, ZERO = 0, 1, 2
KIND_NAMES = {RELU: "relu", ID: "id", ZERO: "zero"}
KIND_CODES = {v: k for k, v in KIND_NAMES.items()}
OPS = ("input", "affine", "act", "max")


# ---------------------------------------------------------------------------- edge matrices
def is_sparse(W) -> bool:
    """Whether an edge matrix is a ``scipy.sparse`` matrix (stored as a CSR array)."""
    return sp.issparse(W)


def as_weight(W):
    """An edge matrix as the IR stores it: a float 2-D numpy array, or a canonical float CSR
    array (duplicates summed, explicit zeros dropped) for sparse input."""
    if sp.issparse(W):
        W = sp.csr_array(W, dtype=float, copy=True)
        W.sum_duplicates()
        W.eliminate_zeros()
        return W
    return np.atleast_2d(np.asarray(W, dtype=float))


def nnz(W) -> int:
    """Nonzero entries of an edge matrix."""
    if sp.issparse(W):
        return int(np.count_nonzero(W.data))
    return int(np.count_nonzero(W))


def dense(W) -> np.ndarray:
    """An edge matrix as a dense numpy array (only for matrices known to be small)."""
    return W.toarray() if sp.issparse(W) else np.asarray(W)


def _used(W, axis: int) -> np.ndarray:
    """Per column (``axis=0``) or row (``axis=1``): whether it has a nonzero entry."""
    if sp.issparse(W):
        out = np.zeros(W.shape[1 - axis], bool)
        c = sp.coo_array(W)
        out[(c.col if axis == 0 else c.row)[c.data != 0]] = True
        return out
    return np.any(W != 0, axis=axis)


def used_cols(W) -> np.ndarray:
    """Per column: whether it has a nonzero entry."""
    return _used(W, 0)


def used_rows(W) -> np.ndarray:
    """Per row: whether it has a nonzero entry."""
    return _used(W, 1)


def pos_neg(W):
    """``(W+, W-)``: the positive and negative parts, of the same storage as ``W``."""
    if sp.issparse(W):
        return W.maximum(0).tocsr(), W.minimum(0).tocsr()
    return np.maximum(W, 0.0), np.minimum(W, 0.0)


def zero_cols(W, mask):
    """``W`` with the columns ``mask`` (boolean) set to zero; a new matrix."""
    if sp.issparse(W):
        return as_weight(W @ sp.diags_array((~np.asarray(mask)).astype(float)))
    W = W.copy()
    W[:, mask] = 0.0
    return W


def same_storage(M, *like):
    """``M`` (a product or sum of edge matrices) sparse when one of ``like`` is, else dense."""
    if any(sp.issparse(W) for W in like):
        return as_weight(sp.csr_array(M) if not sp.issparse(M) else M)
    return np.asarray(M.toarray() if sp.issparse(M) else M, dtype=float)


# ---------------------------------------------------------------------------- max windows
def window_max(values: np.ndarray, ptr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``out[..., i] = max(values[..., idx[ptr[i]:ptr[i+1]]])`` (every window non-empty)."""
    return np.maximum.reduceat(values[..., idx], ptr[:-1], axis=-1)


def max_candidates(plb, pub, ptr, idx) -> np.ndarray:
    """Per entry of ``idx``: whether that element can be its window's maximum under the parent
    bounds ``[plb, pub]``. An element whose upper bound is below another element's lower bound
    never is (it is *dominated*); ties are kept. At least one element per window survives (the
    one of largest lower bound). NaN bounds prove nothing: such elements survive."""
    plb, pub = np.asarray(plb, float), np.asarray(pub, float)
    best_lb = np.maximum.reduceat(plb[idx], ptr[:-1])
    rep = np.repeat(best_lb, np.diff(ptr))
    return ~(pub[idx] < rep)


def max_binaries(plb, pub, ptr, idx):
    """``(binaries, unbounded)`` of a max node: the binaries exact emission needs (one per
    candidate of a window with two or more candidates) and how many of those windows have an
    infinite candidate bound (emission refuses them)."""
    cand = max_candidates(plb, pub, ptr, idx)
    count = np.add.reduceat(cand.astype(np.int64), ptr[:-1])
    multi = count >= 2
    fin = np.isfinite(np.asarray(plb, float)[idx]) & np.isfinite(np.asarray(pub, float)[idx])
    bad = np.add.reduceat((cand & ~fin).astype(np.int64), ptr[:-1]) > 0
    return int(count[multi].sum()), int((multi & bad).sum())


def as_kinds(kinds, size: int | None = None) -> np.ndarray:
    """Normalise a kind spec (a str, codes, or names) to an int8 vector."""
    if isinstance(kinds, str):
        if size is None:
            raise ShapeError("a single kind name needs the layer size")
        kinds = [kinds] * size
    arr = np.asarray([KIND_CODES[k] if isinstance(k, str) else int(k) for k in np.ravel(kinds)],
                     dtype=np.int8)
    if size is not None and arr.shape != (size,):
        raise ShapeError(f"kinds has {arr.size} entries, the layer has {size} units")
    if arr.size and (arr.min() < 0 or arr.max() > 2):
        raise ShapeError(f"unit kinds must be 0 (relu), 1 (id) or 2 (zero), got {sorted(set(arr))}")
    return arr


def activation_bounds(kinds: np.ndarray, lb: np.ndarray, ub: np.ndarray):
    """Output bounds of an activation layer given its pre-activation bounds."""
    out_lb = np.where(kinds == RELU, np.maximum(lb, 0.0), np.where(kinds == ID, lb, 0.0))
    out_ub = np.where(kinds == RELU, np.maximum(ub, 0.0), np.where(kinds == ID, ub, 0.0))
    return out_lb, out_ub


def binary_relus(kinds: np.ndarray, lb: np.ndarray, ub: np.ndarray):
    """Which units of an activation layer need a big-M binary, given its pre-activation bounds.

    The one definition the summary, the GNN binaries table and emission share. Returns
    ``(needs, unbounded)``, boolean per unit:

    * ``needs``: a ReLU unit that is not provably stable, i.e. ``lb < 0 < ub``. A ReLU with
      ``lb >= 0`` is the identity and one with ``ub <= 0`` the constant 0, whatever the other
      bound (infinite included): emission gives them no binary. A NaN bound proves nothing, so
      such a unit counts as unstable.
    * ``unbounded``: the units of ``needs`` with an infinite (or NaN) bound: big-M cannot emit
      them (:func:`nn2mip.emit.check_emittable` raises, naming the node and the fix).
    """
    lb, ub = np.asarray(lb, float), np.asarray(ub, float)
    needs = (np.asarray(kinds) == RELU) & ~(lb >= 0) & ~(ub <= 0)
    return needs, needs & ~(np.isfinite(lb) & np.isfinite(ub))


def apply_activation(kinds: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Evaluate an activation layer on a batch ``x`` of shape (N, size)."""
    return np.where(kinds == RELU, np.maximum(x, 0.0), np.where(kinds == ID, x, 0.0))


@dataclass
class Summary:
    """Counts of a graph: units by kind, and the binaries emission would create."""

    nodes: int
    inputs: int
    outputs: int
    affine_units: int
    relu: int
    id: int
    zero: int
    unstable_relu: int  # RELU units with finite pre-activation bounds lb < 0 < ub: one binary each
    unbounded_relu: int  # RELU units with lb < 0 < ub and an infinite bound: emission refuses them
    nonzeros: int
    before: "Summary | None" = field(default=None, repr=False)
    title: str = ""
    max_units: int = 0  # outputs of max (pooling) nodes
    max_binaries: int = 0  # one per undominated candidate of a window with two or more (:func:`max_binaries`)

    @property
    def binaries(self) -> int:
        """ReLU units that need a binary (:func:`binary_relus`: lb < 0 < ub) plus the max
        nodes' binaries. With no ``unbounded_relu`` this is the number of binaries emission
        creates."""
        return self.unstable_relu + self.unbounded_relu + self.max_binaries

    def _rows(self):
        return [("nodes", self.nodes), ("input units", self.inputs), ("output units", self.outputs),
                ("affine units", self.affine_units), ("relu units", self.relu), ("id units", self.id),
                ("zero units", self.zero), ("binaries", self.binaries),
                ("unbounded relu", self.unbounded_relu), ("weights (nonzeros)", self.nonzeros)] + (
                    [("max units", self.max_units), ("max binaries", self.max_binaries)]
                    if self.max_units or (self.before is not None and self.before.max_units) else [])

    def __str__(self) -> str:
        rows = self._rows()
        lines = [self.title] if self.title else []
        if self.before is None:
            lines += [f"  {k:<20} {v:>10}" for k, v in rows]
        else:
            lines.append(f"  {'':<20} {'before':>10} {'after':>10}")
            for (k, v0), (_, v1) in zip(self.before._rows(), rows):
                lines.append(f"  {k:<20} {v0:>10} {v1:>10}")
        return "\n".join(lines)


class Graph:
    """A piecewise-linear network: see the module docstring for the node ops."""

    def __init__(self, name: str = "net"):
        self.name = name
        self.nx = nx.DiGraph()
        self.inputs: list[str] = []
        self.outputs: list[str] = []
        #: free-form facts passes record about the graph, e.g. ``meta["unsound_bounds"]``
        #: (set by data-derived bounds, so ``compile`` can warn that the MIP may cut off
        #: feasible behaviour).
        self.meta: dict = {}
        self._counter = 0

    # ------------------------------------------------------------------ building
    def fresh(self, prefix: str) -> str:
        """A node name starting with ``prefix`` that is not used yet."""
        while True:
            self._counter += 1
            name = f"{prefix}{self._counter}"
            if name not in self.nx:
                return name

    def _check_new(self, name: str):
        if name in self.nx:
            raise IRLintError(f"node {name!r} already exists in graph {self.name!r}")

    def add_input(self, name: str, size: int, lb=None, ub=None) -> str:
        self._check_new(name)
        lb = np.full(size, -np.inf) if lb is None else np.broadcast_to(np.asarray(lb, float), (size,)).copy()
        ub = np.full(size, np.inf) if ub is None else np.broadcast_to(np.asarray(ub, float), (size,)).copy()
        self.nx.add_node(name, op="input", size=int(size), lb=lb, ub=ub)
        self.inputs.append(name)
        return name

    def add_affine(self, name: str, weights: dict, bias=None) -> str:
        """Add ``y = sum_p weights[p] @ x_p + bias``; ``weights`` maps parent name -> matrix."""
        self._check_new(name)
        if not weights:
            raise ShapeError(f"affine node {name!r} needs at least one parent")
        mats = {p: as_weight(W) for p, W in weights.items()}
        size = next(iter(mats.values())).shape[0]
        for p, W in mats.items():
            if p not in self.nx:
                raise ShapeError(f"affine node {name!r}: parent {p!r} does not exist")
            psize = self.nx.nodes[p]["size"]
            if W.shape != (size, psize):
                raise ShapeError(f"affine node {name!r}: weight from {p!r} has shape {W.shape}, "
                                 f"expected ({size}, {psize})")
        bias = np.zeros(size) if bias is None else np.asarray(bias, dtype=float).reshape(size).copy()
        self.nx.add_node(name, op="affine", size=size, bias=bias,
                         lb=np.full(size, -np.inf), ub=np.full(size, np.inf))
        for p, W in mats.items():
            self.nx.add_edge(p, name, W=W.copy())
        return name

    def add_activation(self, name: str, parent: str, kinds="relu") -> str:
        self._check_new(name)
        if parent not in self.nx:
            raise ShapeError(f"activation {name!r}: parent {parent!r} does not exist")
        size = self.nx.nodes[parent]["size"]
        k = as_kinds(kinds, size)
        plb, pub = self.nx.nodes[parent]["lb"], self.nx.nodes[parent]["ub"]
        lb, ub = activation_bounds(k, plb, pub)
        self.nx.add_node(name, op="act", size=size, kinds=k, lb=lb, ub=ub)
        self.nx.add_edge(parent, name)
        return name

    def add_max(self, name: str, parent: str, windows=None, *, ptr=None, idx=None) -> str:
        """Add ``y_i = max(x[windows[i]])`` over units of ``parent`` (max pooling).

        ``windows``: a sequence of non-empty index sequences; or give the flat CSR-style
        arrays ``ptr`` and ``idx`` instead (see the module docstring)."""
        self._check_new(name)
        if parent not in self.nx:
            raise ShapeError(f"max node {name!r}: parent {parent!r} does not exist")
        if windows is None:
            ptr, idx = np.asarray(ptr, dtype=np.int64).copy(), np.asarray(idx, dtype=np.int64).copy()
        else:
            wins = [np.asarray(w, dtype=np.int64).reshape(-1) for w in windows]
            ptr = np.zeros(len(wins) + 1, dtype=np.int64)
            ptr[1:] = np.cumsum([w.size for w in wins])
            idx = np.concatenate(wins) if wins else np.zeros(0, np.int64)
        psize = self.nx.nodes[parent]["size"]
        if ptr.size < 2 or ptr[0] != 0 or np.any(np.diff(ptr) < 1) or ptr[-1] != idx.size:
            raise ShapeError(f"max node {name!r}: every window needs at least one element")
        if idx.size and (idx.min() < 0 or idx.max() >= psize):
            raise ShapeError(f"max node {name!r}: window indices must lie in [0, {psize}) (the parent's units)")
        d = self.nx.nodes[parent]
        self.nx.add_node(name, op="max", size=int(ptr.size - 1), ptr=ptr, idx=idx,
                         lb=window_max(d["lb"], ptr, idx), ub=window_max(d["ub"], ptr, idx))
        self.nx.add_edge(parent, name)
        return name

    def set_outputs(self, names) -> None:
        names = [names] if isinstance(names, str) else list(names)
        for n in names:
            if n not in self.nx:
                raise ShapeError(f"output {n!r} is not a node of graph {self.name!r}")
        self.outputs = names

    # ------------------------------------------------------------------ access
    def node(self, name: str) -> dict:
        return self.nx.nodes[name]

    def op(self, name: str) -> str:
        return self.nx.nodes[name]["op"]

    def parents(self, name: str) -> list[str]:
        return list(self.nx.predecessors(name))

    def binary_relus(self, name: str):
        """:func:`binary_relus` of act node ``name`` with its parent's bounds: ``(needs, unbounded)``."""
        (p,) = self.parents(name)
        return binary_relus(self.nx.nodes[name]["kinds"], self.nx.nodes[p]["lb"], self.nx.nodes[p]["ub"])

    def children(self, name: str) -> list[str]:
        return list(self.nx.successors(name))

    def weight(self, parent: str, child: str) -> np.ndarray:
        return self.nx.edges[parent, child]["W"]

    def topo(self) -> list[str]:
        """Nodes in a deterministic topological order (inputs first)."""
        return list(nx.lexicographical_topological_sort(self.nx, key=self._topo_key))

    def _topo_key(self, n):
        return (0 if n in self.inputs else 1, n)

    @property
    def input_size(self) -> int:
        return sum(self.nx.nodes[n]["size"] for n in self.inputs)

    @property
    def output_size(self) -> int:
        return sum(self.nx.nodes[n]["size"] for n in self.outputs)

    def input_bounds(self):
        lb = np.concatenate([self.nx.nodes[n]["lb"] for n in self.inputs]) if self.inputs else np.zeros(0)
        ub = np.concatenate([self.nx.nodes[n]["ub"] for n in self.inputs]) if self.inputs else np.zeros(0)
        return lb, ub

    def set_input_bounds(self, lb, ub) -> None:
        """Set the bounds of the concatenated input vector (scalars broadcast)."""
        total = self.input_size
        lb = np.broadcast_to(np.asarray(lb, float), (total,))
        ub = np.broadcast_to(np.asarray(ub, float), (total,))
        if np.any(lb > ub):
            i = int(np.argmax(lb > ub))
            raise ShapeError(f"input bound {i}: lower {lb[i]} > upper {ub[i]}")
        start = 0
        for n in self.inputs:
            s = self.nx.nodes[n]["size"]
            self.nx.nodes[n]["lb"] = lb[start:start + s].copy()
            self.nx.nodes[n]["ub"] = ub[start:start + s].copy()
            start += s

    def output_bounds(self):
        lb = np.concatenate([self.nx.nodes[n]["lb"] for n in self.outputs])
        ub = np.concatenate([self.nx.nodes[n]["ub"] for n in self.outputs])
        return lb, ub

    def copy(self) -> "Graph":
        return _copy.deepcopy(self)

    # ------------------------------------------------------------------ evaluation
    def split_inputs(self, x) -> dict:
        """Split a concatenated input batch (N, input_size) or (input_size,) per input node."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            x = x[None, :]
        if x.shape[-1] != self.input_size:
            raise ShapeError(f"graph {self.name!r} takes {self.input_size} inputs, got {x.shape[-1]}")
        out, start = {}, 0
        for n in self.inputs:
            s = self.nx.nodes[n]["size"]
            out[n] = x[:, start:start + s]
            start += s
        return out

    def evaluate_all(self, x) -> dict:
        """Values of every node on a batch: ``{name: array (N, size)}``."""
        vals = self.split_inputs(x)
        for n in self.topo():
            d = self.nx.nodes[n]
            if d["op"] == "input":
                continue
            if d["op"] == "affine":
                y = np.broadcast_to(d["bias"], (next(iter(vals.values())).shape[0], d["size"])).copy()
                for p in self.nx.predecessors(n):
                    W = self.nx.edges[p, n]["W"]
                    y += (W @ vals[p].T).T if sp.issparse(W) else vals[p] @ W.T
                vals[n] = y
            elif d["op"] == "max":
                (p,) = self.nx.predecessors(n)
                vals[n] = window_max(vals[p], d["ptr"], d["idx"])
            else:
                (p,) = self.nx.predecessors(n)
                vals[n] = apply_activation(d["kinds"], vals[p])
        return vals

    def evaluate(self, x) -> np.ndarray:
        """The network's output on ``x``: (N, output_size), or (output_size,) for a vector."""
        squeeze = np.asarray(x).ndim == 1
        vals = self.evaluate_all(x)
        y = np.concatenate([vals[n] for n in self.outputs], axis=1)
        return y[0] if squeeze else y

    # ------------------------------------------------------------------ checks & reports
    def lint(self, require_bounds: bool = False) -> None:
        """Check the invariants; raise :class:`IRLintError` naming the first broken one.

        With ``require_bounds`` the graph must be emittable: every ReLU unit that needs a
        binary (:func:`binary_relus`: ``lb < 0 < ub``) has finite pre-activation bounds. A ReLU
        proven stable on one side (``lb >= 0`` or ``ub <= 0``) may keep an infinite other bound.
        """
        g = self.nx
        if not nx.is_directed_acyclic_graph(g):
            raise IRLintError(f"graph {self.name!r} has a cycle: {nx.find_cycle(g)}")
        if not self.outputs:
            raise IRLintError(f"graph {self.name!r} has no outputs")
        for n, d in g.nodes(data=True):
            op, size = d.get("op"), d.get("size")
            if op not in OPS:
                raise IRLintError(f"node {n!r} has unknown op {op!r}; ops are {OPS}")
            for key in ("lb", "ub"):
                if np.shape(d[key]) != (size,):
                    raise IRLintError(f"node {n!r}: {key} has shape {np.shape(d[key])}, expected ({size},)")
            if np.any(d["lb"] > d["ub"] + 1e-9 * (1 + np.abs(d["ub"]))):
                raise IRLintError(f"node {n!r}: a lower bound exceeds its upper bound")
            preds = list(g.predecessors(n))
            if op == "input":
                if preds:
                    raise IRLintError(f"input {n!r} has parents {preds}")
                if n not in self.inputs:
                    raise IRLintError(f"input node {n!r} is not listed in graph.inputs")
            elif op == "affine":
                if not preds:
                    raise IRLintError(f"affine node {n!r} has no parents")
                if np.shape(d["bias"]) != (size,):
                    raise IRLintError(f"affine node {n!r}: bias shape {np.shape(d['bias'])} != ({size},)")
                for p in preds:
                    W = g.edges[p, n].get("W")
                    if W is None or W.shape != (size, g.nodes[p]["size"]):
                        raise IRLintError(f"edge {p!r}->{n!r}: weight shape "
                                          f"{None if W is None else W.shape} != ({size}, {g.nodes[p]['size']})")
                    if not np.all(np.isfinite(W.data if sp.issparse(W) else W)):
                        raise IRLintError(f"edge {p!r}->{n!r}: non-finite weights")
            elif op == "max":
                if len(preds) != 1:
                    raise IRLintError(f"max node {n!r} must have exactly one parent, has {preds}")
                ptr, idx = d.get("ptr"), d.get("idx")
                psize = g.nodes[preds[0]]["size"]
                if (ptr is None or idx is None or np.shape(ptr) != (size + 1,) or ptr[0] != 0
                        or np.any(np.diff(ptr) < 1) or ptr[-1] != np.size(idx)):
                    raise IRLintError(f"max node {n!r}: windows (ptr, idx) malformed: {size} non-empty windows "
                                      "expected")
                if np.size(idx) and (np.min(idx) < 0 or np.max(idx) >= psize):
                    raise IRLintError(f"max node {n!r}: a window index is outside the parent's {psize} units")
                if require_bounds:
                    p = g.nodes[preds[0]]
                    _, bad = max_binaries(p["lb"], p["ub"], ptr, idx)
                    if bad:
                        raise IRLintError(f"max node {n!r}: {bad} windows have candidates with infinite bounds")
            else:
                if len(preds) != 1:
                    raise IRLintError(f"activation {n!r} must have exactly one parent, has {preds}")
                if g.nodes[preds[0]]["size"] != size:
                    raise IRLintError(f"activation {n!r} size {size} != parent size")
                if np.shape(d["kinds"]) != (size,):
                    raise IRLintError(f"activation {n!r}: kinds shape {np.shape(d['kinds'])}")
                if require_bounds:
                    p = g.nodes[preds[0]]
                    _, bad = binary_relus(d["kinds"], p["lb"], p["ub"])
                    if bad.any():
                        raise IRLintError(f"activation {n!r}: ReLU units {np.flatnonzero(bad)[:10].tolist()} "
                                          "have infinite pre-activation bounds (and may take both signs)")
        for n in self.outputs:
            if n not in g:
                raise IRLintError(f"output {n!r} is not a node")
        for n in self.inputs:
            if n not in g or g.nodes[n]["op"] != "input":
                raise IRLintError(f"graph.inputs names {n!r}, which is not an input node")

    def summary(self, before: "Graph | None" = None, title: str = "") -> Summary:
        """Unit counts by kind and binaries; with ``before``, a side-by-side comparison."""
        g = self.nx
        relu = idn = zero = unstable = unbounded = affine = nonzeros = max_units = max_bin = 0
        for n, d in g.nodes(data=True):
            if d["op"] == "affine":
                affine += d["size"]
                nonzeros += sum(nnz(g.edges[p, n]["W"]) for p in g.predecessors(n))
            elif d["op"] == "max":
                (p,) = g.predecessors(n)
                k, _ = max_binaries(g.nodes[p]["lb"], g.nodes[p]["ub"], d["ptr"], d["idx"])
                max_units += d["size"]
                max_bin += k
            elif d["op"] == "act":
                k = d["kinds"]
                (p,) = g.predecessors(n)
                needs, inf = binary_relus(k, g.nodes[p]["lb"], g.nodes[p]["ub"])
                relu += int((k == RELU).sum())
                idn += int((k == ID).sum())
                zero += int((k == ZERO).sum())
                unbounded += int(inf.sum())
                unstable += int((needs & ~inf).sum())
        s = Summary(nodes=g.number_of_nodes(), inputs=self.input_size, outputs=self.output_size,
                    affine_units=affine, relu=relu, id=idn, zero=zero, unstable_relu=unstable,
                    unbounded_relu=unbounded, nonzeros=nonzeros, title=title or f"graph {self.name!r}",
                    max_units=max_units, max_binaries=max_bin)
        if before is not None:
            s.before = before.summary()
        return s

    def __str__(self) -> str:
        lines = [f"Graph {self.name!r}: inputs {self.inputs} -> outputs {self.outputs}"]
        for n in self.topo():
            d = self.nx.nodes[n]
            lb, ub = d["lb"], d["ub"]
            bounds = f"[{_fmt(lb.min() if lb.size else 0)}, {_fmt(ub.max() if ub.size else 0)}]"
            if d["op"] == "input":
                lines.append(f"  {n} = input({d['size']})  bounds {bounds}")
            elif d["op"] == "affine":
                terms = " + ".join(f"W{self.nx.edges[p, n]['W'].shape}"
                                   f"{'[sparse]' if sp.issparse(self.nx.edges[p, n]['W']) else ''}@{p}"
                                   for p in self.nx.predecessors(n))
                lines.append(f"  {n} = affine({d['size']}) {terms} + b  bounds {bounds}")
            elif d["op"] == "max":
                (p,) = self.nx.predecessors(n)
                lines.append(f"  {n} = max({p}) over {d['size']} windows of {int(np.max(np.diff(d['ptr'])))} "
                             f"at most  bounds {bounds}")
            else:
                (p,) = self.nx.predecessors(n)
                k = d["kinds"]
                mix = ", ".join(f"{KIND_NAMES[c]}:{int((k == c).sum())}" for c in (RELU, ID, ZERO) if (k == c).any())
                lines.append(f"  {n} = act({p}) {{{mix}}}  bounds {bounds}")
        return "\n".join(lines)

    __repr__ = __str__


def _fmt(v: float) -> str:
    return f"{v:.3g}" if np.isfinite(v) else ("-inf" if v < 0 else "inf")
