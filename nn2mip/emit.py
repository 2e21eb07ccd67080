"""Emission: write an IR :class:`~nn2mip.ir.Graph` into an existing ``mip.Model``.

``emit(graph, model, inputs, prefix)`` takes one array of input expressions per graph
input node and returns the array of output expressions, so a horizon-unrolled program
is just H calls (see :mod:`nn2mip.program`). Dispatch is on the node op through
:data:`EMITTERS` (one small function per op, OMLT style).

Inside, every node's value is a pair ``(V, c)``: ``V`` an object array of ``mip.Var``
(or ``None`` where the unit is a constant) and ``c`` a float array, the unit's value
being ``V[j] + c[j]``. That keeps constants (fixed inputs, ZERO units, folded biases)
out of the rows, and lets ID units reuse their parent's variable instead of a copy.

* ``affine`` nodes become continuous variables carrying the node's bounds plus one
  equality row each (``y - W x = b``). A unit whose row has no variable term is a constant.
* ``act`` nodes: ZERO units are the constant 0, ID units alias the parent's value, and
  ReLU units with finite pre-activation bounds ``l < 0 < u`` get the paper's big-M with
  one binary ``a``::

      x+ <= x - l (1 - a),   x+ >= x,   x+ <= u a,   x+ >= 0

  A ReLU unit with ``l >= 0`` (``u <= 0``) is emitted as the identity (zero) without a
  binary, whether or not the stable-ReLU pass relabelled it, and whatever its other bound.
  An infinite bound on an unstable unit raises :class:`~nn2mip.errors.MissingBoundsError`
  naming the node and units — there is never a silent big-M constant. Which units need a
  binary is :func:`nn2mip.ir.binary_relus`, the definition ``Graph.summary`` counts too;
  :func:`check_emittable` raises the same error before emitting anything.

Rows are built with ``mip.LinExpr(variables=..., coeffs=...)`` in bulk (about 3x faster
than ``xsum`` over a generator, docs/design.md section 3).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import mip
import numpy as np

from nn2mip.errors import MissingBoundsError, ShapeError
from nn2mip.ir import ID, RELU, Graph, binary_relus


@dataclass
class EmitRecord:
    """What one :func:`emit` call created, for warm starts and statistics.

    ``values`` maps node name -> ``(V, c)`` (see the module docstring); ``binaries``
    maps an act node name -> ``(unit indices, binary vars)`` and ``parents`` an act node with
    binaries -> its parent node. With ``keep_rows`` (what formulations that cut over a ReLU's
    inputs ask for, :mod:`nn2mip.formulations`) ``affine`` maps an affine node name ->
    ``(units with a row, their input column indices, their weight rows, their biases)``.
    ``extra`` maps a formulation's name -> what it wrote for this copy (its auxiliary variables).
    """

    values: dict = field(default_factory=dict)
    binaries: dict = field(default_factory=dict)
    keep_rows: bool = False
    affine: dict = field(default_factory=dict)
    parents: dict = field(default_factory=dict)
    n_vars: int = 0
    n_rows: int = 0
    n_binaries: int = 0
    extra: dict = field(default_factory=dict)


_NAME_BAD = re.compile(r"[^A-Za-z0-9_]")


def safe_name(s: str) -> str:
    """A name that LP and MPS writers accept (letters, digits, underscores)."""
    return _NAME_BAD.sub("_", s)


class _Rows:
    """Rows in CSR form (column *indices*, coefficients, sense, rhs, name), added in bulk.

    On CBC the rows go straight to ``Cbc_addRow`` from numpy buffers (python-mip's own
    ``add_constr`` builds a dict and two Python lists per row: ~3x slower on a 768-ReLU
    model); on other backends they go through ``mip.LinExpr(variables=..., coeffs=...)``.
    """

    def __init__(self):
        self.idx, self.val, self.starts, self.sense, self.rhs, self.names = [], [], [], [], [], []
        self._n = 0

    def extend(self, idx, val, starts, sense, rhs, names):
        off = self._n
        self.idx.append(np.asarray(idx, dtype=np.int32))
        self.val.append(np.asarray(val, dtype=np.float64))
        self.starts.append(np.asarray(starts[:-1], dtype=np.int64) + off)
        self.sense.extend(sense)
        self.rhs.append(np.asarray(rhs, dtype=np.float64))
        self.names.extend(names)
        self._n += int(starts[-1])

    def flush(self, model: mip.Model) -> int:
        if not self.names:
            return 0
        idx = np.ascontiguousarray(np.concatenate(self.idx))
        val = np.ascontiguousarray(np.concatenate(self.val))
        starts = np.append(np.concatenate(self.starts), self._n)
        rhs = np.concatenate(self.rhs)
        if _cbc_fast(model):
            from mip.cbc import cbclib, ffi

            mp = model.solver._model
            pi = ffi.cast("int *", ffi.from_buffer(idx))
            pv = ffi.cast("double *", ffi.from_buffer(val))
            st = starts.tolist()
            for r, (name, sense) in enumerate(zip(self.names, self.sense)):
                s = st[r]
                cbclib.Cbc_addRow(mp, name.encode(), st[r + 1] - s, pi + s, pv + s, _SENSE_C[sense], float(rhs[r]))
            _register_rows(model, model.solver.num_rows())
        else:
            st = starts.tolist()
            for r, (name, sense) in enumerate(zip(self.names, self.sense)):
                cols = idx[st[r]:st[r + 1]].tolist()
                expr = mip.LinExpr(variables=[mip.Var(model, c) for c in cols], coeffs=val[st[r]:st[r + 1]].tolist(),
                                   const=-float(rhs[r]), sense=sense)
                model.add_constr(expr, name=name)
        n = len(self.names)
        self.__init__()
        return n


_SENSE_C = {mip.EQUAL: b"=", mip.LESS_OR_EQUAL: b"<", mip.GREATER_OR_EQUAL: b">"}


def _register_rows(model: mip.Model, n_rows: int) -> None:
    """Tell python-mip's ConstrList about rows added through the C API (append, not rebuild:
    ``update_constrs`` recreates every Constr and made a horizon-10 build quadratic)."""
    lst = getattr(model.constrs, "_ConstrList__constrs", None)
    if isinstance(lst, list):
        lst.extend(mip.Constr(model, i) for i in range(len(lst), n_rows))
    else:
        model.constrs.update_constrs(n_rows)


def _cbc_fast(model: mip.Model) -> bool:
    # the fast path relies on python-mip 2.x's CBC internals; anything else takes the API path
    return (model.solver_name.upper() == "CBC" and hasattr(model.solver, "_model")
            and hasattr(model.constrs, "update_constrs"))


def _finite_or_inf(v: float) -> float:
    return float(v) if np.isfinite(v) else (mip.INF if v > 0 else -mip.INF)


def _split_value(arr) -> tuple[np.ndarray, np.ndarray]:
    """Turn an array of Var / LinExpr / numbers into ``(V, c)``; LinExprs are kept aside."""
    arr = np.asarray(arr, dtype=object).reshape(-1)
    V = np.empty(arr.size, dtype=object)
    c = np.zeros(arr.size)
    exprs = []
    for j, e in enumerate(arr):
        if isinstance(e, mip.Var):
            V[j] = e
        elif isinstance(e, mip.LinExpr):
            if not e.expr:
                c[j] = e.const
            else:
                exprs.append(j)
        else:
            try:
                c[j] = float(e)
            except (TypeError, ValueError) as exc:
                raise ShapeError(f"emit inputs must be mip Var, LinExpr or numbers, got {type(e).__name__}") from exc
    return V, c, exprs


def _input_value(model: mip.Model, name: str, d: dict, arr, prefix: str, rec: EmitRecord):
    arr = np.asarray(arr, dtype=object).reshape(-1)
    if arr.size != d["size"]:
        raise ShapeError(f"input {name!r} has {d['size']} units, got an array of {arr.size} expressions")
    V, c, exprs = _split_value(arr)
    # a general LinExpr becomes a variable with an equality row, so rows stay Var-only
    for j in exprs:
        e = arr[j]
        v = model.add_var(name=safe_name(f"{prefix}{name}_in{j}"), lb=_finite_or_inf(d["lb"][j]),
                          ub=_finite_or_inf(d["ub"][j]))
        model.add_constr(e - v == 0, name=safe_name(f"{prefix}{name}_def{j}"))
        V[j] = v
        rec.n_vars += 1
        rec.n_rows += 1
    return V, c


def _emit_affine(model: mip.Model, graph: Graph, name: str, vals: dict, prefix: str, rec: EmitRecord,
                 rows: _Rows):
    d = graph.node(name)
    parents = graph.parents(name)
    # constant parts of the parents fold into the bias; the Var columns are concatenated
    bias = d["bias"].astype(float).copy()
    cols, mats = [], []
    for p in parents:
        W = graph.weight(p, name)
        Vp, cp = vals[p]
        bias += W @ cp
        mask = np.array([v is not None for v in Vp], dtype=bool)
        if mask.any():
            cols.append(Vp[mask])
            mats.append(W[:, mask])
    size = d["size"]
    V = np.empty(size, dtype=object)
    c = np.zeros(size)
    if not cols:
        c[:] = bias
        return V, c
    varcols = np.concatenate(cols)
    Wc = np.concatenate(mats, axis=1)
    # the same Var may reach a node twice (an ID unit aliasing a skip's source): merge columns
    ids = np.fromiter((v.idx for v in varcols), dtype=np.int64, count=varcols.size)
    uniq, first, inv = np.unique(ids, return_index=True, return_inverse=True)
    if uniq.size != ids.size:
        merged = np.zeros((size, uniq.size))
        np.add.at(merged.T, inv, Wc.T)
        Wc, varcols, colidx = merged, varcols[first], uniq
    else:
        colidx = ids
    lb, ub = d["lb"], d["ub"]
    nzm = Wc != 0
    cnt = nzm.sum(1)
    live = np.flatnonzero(cnt)
    c[cnt == 0] = bias[cnt == 0]
    if live.size == 0:
        return V, c
    ys = [model.add_var(name=safe_name(f"{prefix}{name}_{i}"), lb=_finite_or_inf(lb[i]), ub=_finite_or_inf(ub[i]))
          for i in live.tolist()]
    V[live] = np.array(ys, dtype=object)
    # CSR rows  y_i - W_i x = b_i : the y column first, then the row's nonzeros
    sub, cl = Wc[live], cnt[live]
    rr, cc = np.nonzero(sub)
    starts = np.zeros(live.size + 1, dtype=np.int64)
    starts[1:] = np.cumsum(cl + 1)
    idx = np.empty(starts[-1], dtype=np.int32)
    val = np.empty(starts[-1])
    idx[starts[:-1]] = [y.idx for y in ys]
    val[starts[:-1]] = 1.0
    nz_start = np.repeat(np.cumsum(cl) - cl, cl)
    pos = starts[:-1][rr] + 1 + (np.arange(rr.size) - nz_start)
    idx[pos] = colidx[cc]
    val[pos] = -sub[rr, cc]
    rows.extend(idx, val, starts, [mip.EQUAL] * live.size, bias[live],
                [safe_name(f"{prefix}{name}_r{i}") for i in live.tolist()])
    if rec.keep_rows:
        rec.affine[name] = (live, colidx, sub, bias[live])
    rec.n_vars += live.size
    rec.n_rows += live.size
    return V, c


def _emit_act(model: mip.Model, graph: Graph, name: str, vals: dict, prefix: str, rec: EmitRecord,
              rows: _Rows):
    d = graph.node(name)
    (p,) = graph.parents(name)
    Vp, cp = vals[p]
    lo, u = graph.node(p)["lb"], graph.node(p)["ub"]
    kinds = d["kinds"]
    size = d["size"]
    V = np.empty(size, dtype=object)
    c = np.zeros(size)
    is_var = np.array([v is not None for v in Vp], dtype=bool)
    relu = kinds == RELU
    # a constant pre-activation is evaluated here; stable ReLUs act as ID / ZERO
    ident = (kinds == ID) | (relu & is_var & (lo >= 0))
    V[ident] = Vp[ident]
    c[ident] = cp[ident]
    const_relu = relu & ~is_var
    c[const_relu] = np.maximum(cp[const_relu], 0.0)
    # the one definition (nn2mip.ir.binary_relus) of a ReLU that needs a binary: lb < 0 < ub;
    # a constant pre-activation (no variable) was evaluated above and needs none
    needs, unbounded = binary_relus(kinds, lo, u)
    unstable = needs & is_var
    if (unbounded & is_var).any():
        raise _missing_bounds(name, p, np.flatnonzero(unbounded & is_var), prefix)
    units = np.flatnonzero(unstable)
    if units.size:
        xs, bins, bases = [], [], []
        for j in units.tolist():
            base = safe_name(f"{prefix}{name}_{j}")
            xs.append(model.add_var(name=base, lb=0.0, ub=float(u[j])))
            bins.append(model.add_var(name=base + "_a", var_type=mip.BINARY))
            bases.append(base)
        V[units] = np.array(xs, dtype=object)
        k = units.size
        xp = np.array([v.idx for v in xs], dtype=np.int32)
        xa = np.array([v.idx for v in bins], dtype=np.int32)
        xx = np.array([Vp[j].idx for j in units.tolist()], dtype=np.int32)
        lj, uj, cj = lo[units].astype(float), u[units].astype(float), cp[units].astype(float)
        # per unit, with x = x_var + c, the paper's rows (7 nonzeros):
        #   x+ - x - l a <= c - l     x+ - x >= c     x+ - u a <= 0      (x+ >= 0 is its bound)
        idx = np.stack([xp, xx, xa, xp, xx, xp, xa], 1).ravel()
        one = np.ones(k)
        val = np.stack([one, -one, -lj, one, -one, one, -uj], 1).ravel()
        starts = np.append(np.stack([7 * np.arange(k), 7 * np.arange(k) + 3, 7 * np.arange(k) + 5], 1).ravel(), 7 * k)
        rhs = np.stack([cj - lj, cj, np.zeros(k)], 1).ravel()
        names = [f"{b}_m{r}" for b in bases for r in (1, 2, 3)]
        rows.extend(idx, val, starts, [mip.LESS_OR_EQUAL, mip.GREATER_OR_EQUAL, mip.LESS_OR_EQUAL] * k, rhs, names)
        rec.binaries[name] = (units, bins)
        rec.parents[name] = p
        rec.n_vars += 2 * k
        rec.n_rows += 3 * k
        rec.n_binaries += k
    # ZERO units and ReLUs with u <= 0 stay the constant 0 (V None, c 0)
    return V, c


def _missing_bounds(name: str, parent: str, idx: np.ndarray, prefix: str = "") -> MissingBoundsError:
    return MissingBoundsError(
        f"node {name!r}{' (' + prefix.rstrip('_') + ')' if prefix else ''}: ReLU units "
        f"{idx[:10].tolist()}{'...' if idx.size > 10 else ''} ({idx.size} in all) may take both signs and have "
        f"an infinite pre-activation bound (from {parent!r}); big-M needs finite bounds. Pass "
        "input_bounds=(lo, hi) (or state_bounds= / action_bounds=) so the bound passes can propagate them")


def check_emittable(graph: Graph) -> None:
    """Raise :class:`~nn2mip.errors.MissingBoundsError` before any emission if a ReLU unit that
    needs a binary (:func:`nn2mip.ir.binary_relus`: ``lb < 0 < ub``) has an infinite bound,
    naming the first such node, its units and the fix; what :func:`emit` would raise midway."""
    for n in graph.topo():
        if graph.op(n) == "act":
            _, bad = graph.binary_relus(n)
            if bad.any():
                raise _missing_bounds(n, graph.parents(n)[0], np.flatnonzero(bad))


#: node op -> emitter; extend it to teach emit a new op
EMITTERS = {"affine": _emit_affine, "act": _emit_act}


def emit(graph: Graph, model: mip.Model, inputs, prefix: str = "", record: EmitRecord | None = None) -> np.ndarray:
    """Write ``graph`` into ``model`` and return its output expressions.

    Args:
        graph: the IR graph; every ReLU unit that is not provably stable needs finite
            pre-activation bounds (run the bound passes first).
        model: an existing ``mip.Model`` (any backend); variables and rows are added to it.
        inputs: one array per graph input node (in ``graph.inputs`` order) of ``mip.Var``,
            ``mip.LinExpr`` or numbers; a single array is accepted for a one-input graph.
        prefix: prepended to every variable and row name (e.g. ``"t3_"`` per horizon step).
        record: an :class:`EmitRecord` to fill with the per-node values and binaries.

    Returns:
        a numpy object array of length ``graph.output_size`` whose entries are
        ``mip.Var``, ``mip.LinExpr`` (a variable plus a constant) or floats.

    Raises:
        MissingBoundsError: an unstable ReLU unit with an infinite bound.
        ShapeError: the inputs do not match the graph's input nodes.
    """
    rec = record if record is not None else EmitRecord()
    if not isinstance(inputs, (list, tuple)):
        inputs = [inputs]
    if len(inputs) != len(graph.inputs):
        raise ShapeError(f"graph {graph.name!r} has {len(graph.inputs)} input nodes {graph.inputs}, "
                         f"got {len(inputs)} input arrays")
    vals = rec.values
    rows = _Rows()
    for n, arr in zip(graph.inputs, inputs):
        vals[n] = _input_value(model, n, graph.node(n), arr, prefix, rec)
    for n in graph.topo():
        op = graph.op(n)
        if op == "input":
            continue
        try:
            fn = EMITTERS[op]
        except KeyError:
            raise ShapeError(f"node {n!r}: emit does not know op {op!r}; known: {sorted(EMITTERS)}") from None
        vals[n] = fn(model, graph, n, vals, prefix, rec, rows)
    rows.flush(model)
    return np.concatenate([to_expressions(*vals[n]) for n in graph.outputs])


def to_expressions(V: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``(V, c)`` -> object array of Var (c == 0), LinExpr (Var + c) or float."""
    out = np.empty(V.size, dtype=object)
    for j in range(V.size):
        if V[j] is None:
            out[j] = float(c[j])
        elif c[j] == 0.0:
            out[j] = V[j]
        else:
            out[j] = V[j] + float(c[j])
    return out
