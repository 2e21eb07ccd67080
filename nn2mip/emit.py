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
* ``max`` nodes (max pooling): exact, one binary per undominated candidate of a window
  (:func:`_emit_max`); a window with one candidate is that candidate.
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
import scipy.sparse as sp

from nn2mip.errors import MissingBoundsError, ShapeError
from nn2mip.ir import ID, RELU, Graph, binary_relus, is_sparse, max_binaries, max_candidates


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
    #: how unstable ReLUs are written (``Formulation.encoding``): "bigm", "sos1" or "max"
    encoding: str = "bigm"
    #: act node -> (unit indices, slack vars s = x-) of the "sos1" encoding
    slacks: dict = field(default_factory=dict)
    affine: dict = field(default_factory=dict)
    parents: dict = field(default_factory=dict)
    #: max node name -> (windows with binaries, one list of candidate units per window, one list of binaries)
    maxes: dict = field(default_factory=dict)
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
    any_sparse = False
    for p in parents:
        W = graph.weight(p, name)
        any_sparse |= is_sparse(W)
        Vp, cp = vals[p]
        bias += W @ cp
        mask = np.array([v is not None for v in Vp], dtype=bool)
        if mask.any():
            cols.append(Vp[mask])
            mats.append(sp.csr_array(W[:, mask]))
    size = d["size"]
    V = np.empty(size, dtype=object)
    c = np.zeros(size)
    if not cols:
        c[:] = bias
        return V, c
    varcols = np.concatenate(cols)
    # one CSR matrix over the Var columns, dense layers and sparse (convolution) ones alike
    Wc = sp.hstack(mats, format="csr") if len(mats) > 1 else mats[0]
    # the same Var may reach a node twice (an ID unit aliasing a skip's source): merge columns
    ids = np.fromiter((v.idx for v in varcols), dtype=np.int64, count=varcols.size)
    uniq, first, inv = np.unique(ids, return_index=True, return_inverse=True)
    if uniq.size != ids.size:
        S = sp.csr_array((np.ones(ids.size), (np.arange(ids.size), inv)), shape=(ids.size, uniq.size))
        Wc, varcols, colidx = sp.csr_array(Wc @ S), varcols[first], uniq
    else:
        colidx = ids
    Wc.sum_duplicates()
    Wc.eliminate_zeros()
    Wc.sort_indices()
    lb, ub = d["lb"], d["ub"]
    cnt = np.diff(Wc.indptr)
    live = np.flatnonzero(cnt)
    c[cnt == 0] = bias[cnt == 0]
    if live.size == 0:
        return V, c
    ys = [model.add_var(name=safe_name(f"{prefix}{name}_{i}"), lb=_finite_or_inf(lb[i]), ub=_finite_or_inf(ub[i]))
          for i in live.tolist()]
    V[live] = np.array(ys, dtype=object)
    # CSR rows  y_i - W_i x = b_i : the y column first, then the row's nonzeros
    sub = Wc[live]
    cl = cnt[live]
    starts = np.zeros(live.size + 1, dtype=np.int64)
    starts[1:] = np.cumsum(cl + 1)
    idx = np.empty(starts[-1], dtype=np.int32)
    val = np.empty(starts[-1])
    idx[starts[:-1]] = [y.idx for y in ys]
    val[starts[:-1]] = 1.0
    rr = np.repeat(np.arange(live.size), cl)
    nz_start = np.repeat(np.cumsum(cl) - cl, cl)
    pos = starts[:-1][rr] + 1 + (np.arange(rr.size) - nz_start)
    idx[pos] = colidx[sub.indices]
    val[pos] = -sub.data
    rows.extend(idx, val, starts, [mip.EQUAL] * live.size, bias[live],
                [safe_name(f"{prefix}{name}_r{i}") for i in live.tolist()])
    if rec.keep_rows:
        # dense rows for dense layers (as formulations read them), CSR rows for sparse ones
        rec.affine[name] = (live, colidx, sub if any_sparse else sub.toarray(), bias[live])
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
    if rec.encoding != "bigm":
        _emit_complementary(model, name, np.flatnonzero(unstable), Vp, cp, lo, u, V, prefix, rec, rows)
        return V, c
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


def model_extras(model: mip.Model) -> dict:
    """What a model holds beyond rows, for a backend copy to add (:func:`nn2mip.solvers.gurobi.to_gurobipy`):
    ``{"sos1": [(a, b), ...], "max0": [(y, x), ...], "maxn": [(y, [x, ...], constant), ...]}`` by
    column index: SOS1 pairs, ``y = max(x, 0)`` (ReLU) and ``y = max(x_1, ..., constant)`` (pooling)."""
    extras = getattr(model, "_nn2mip_extras", None)
    if extras is None:
        extras = {"sos1": [], "max0": []}
        model._nn2mip_extras = extras
    return extras


def _emit_complementary(model, name, units, Vp, cp, lo, u, V, prefix, rec, rows):
    """Unstable ReLUs without big-M: ``x = y - s`` with SOS1 ``{y, s}`` ("sos1"), or Gurobi's
    ``y = max_(x, 0)`` ("max"). Finite bounds become the variables' bounds; infinite ones are fine."""
    if units.size == 0:
        return
    extras = model_extras(model)
    ys, ss = [], []
    for j in units.tolist():
        base = safe_name(f"{prefix}{name}_{j}")
        y = model.add_var(name=base, lb=0.0, ub=_finite_or_inf(max(float(u[j]), 0.0)))
        ys.append(y)
        xv, cj = Vp[j], float(cp[j])
        if rec.encoding == "sos1":
            s = model.add_var(name=base + "_s", lb=0.0, ub=_finite_or_inf(max(-float(lo[j]), 0.0)))
            ss.append(s)
            # y - s - x_var = c  (x = x_var + c)
            rows.extend([y.idx, s.idx, xv.idx], [1.0, -1.0, -1.0], [0, 3], [mip.EQUAL], [cj], [base + "_c"])
            model.add_sos([(y, 1.0), (s, 2.0)], 1)
            extras["sos1"].append((y.idx, s.idx))
        else:  # "max": max_ takes variables, so x = x_var + c needs its own column when c != 0
            if cj != 0.0:
                t = model.add_var(name=base + "_x", lb=_finite_or_inf(lo[j]), ub=_finite_or_inf(u[j]))
                rows.extend([t.idx, xv.idx], [1.0, -1.0], [0, 2], [mip.EQUAL], [cj], [base + "_xd"])
                rec.n_vars += 1
                rec.n_rows += 1
                xv = t
            extras["max0"].append((y.idx, xv.idx))
    V[units] = np.array(ys, dtype=object)
    if ss:
        rec.slacks[name] = (units, ss)
        rec.n_rows += units.size
    rec.n_vars += len(ys) + len(ss)
def _emit_max(model: mip.Model, graph: Graph, name: str, vals: dict, prefix: str, rec: EmitRecord,
              rows: _Rows):
    """``y = max_j x_j`` per window, exact: over the undominated candidates ``S`` of a window
    (:func:`nn2mip.ir.max_candidates`) one binary ``z_j`` each, ``sum z = 1`` and

        y >= x_j,    y <= x_j + (max_{k != j} u_k - l_j) (1 - z_j)      for j in S;

    a window with one candidate is that candidate (no binary, no variable)."""
    d = graph.node(name)
    (p,) = graph.parents(name)
    Vp, cp = vals[p]
    lo, u = graph.node(p)["lb"], graph.node(p)["ub"]
    ptr, idx = d["ptr"], d["idx"]
    cand = max_candidates(lo, u, ptr, idx)
    size = d["size"]
    V = np.empty(size, dtype=object)
    c = np.zeros(size)
    r_idx, r_val, r_starts, r_sense, r_rhs, r_names = [], [], [0], [], [], []
    wins, units, binaries = [], [], []

    def row(cols, coefs, sense, rhs, nm):
        r_idx.extend(cols)
        r_val.extend(coefs)
        r_starts.append(len(r_idx))
        r_sense.append(sense)
        r_rhs.append(rhs)
        r_names.append(nm)

    for w in range(size):
        js = idx[ptr[w]:ptr[w + 1]][cand[ptr[w]:ptr[w + 1]]]
        if js.size == 1:
            V[w], c[w] = Vp[js[0]], cp[js[0]]
            continue
        is_var = np.array([Vp[j] is not None for j in js], dtype=bool)
        if not is_var.any():  # every candidate a constant: the max is one too
            c[w] = float(np.max(cp[js]))
            continue
        lj, uj = lo[js].astype(float), u[js].astype(float)
        if rec.encoding != "bigm":  # no big-M: SOS1 sets or Gurobi's max_ constraint
            V[w] = _max_without_bigm(model, f"{prefix}{name}_{w}", js, is_var, Vp, cp, lj, uj, rec, row)
            continue
        if not (np.all(np.isfinite(lj)) and np.all(np.isfinite(uj))):
            raise MissingBoundsError(
                f"node {name!r}{' (' + prefix.rstrip('_') + ')' if prefix else ''}: max window {w} reads units "
                f"{js.tolist()} of {p!r}, which have an infinite bound; exact max emission needs finite bounds. Pass "
                "input_bounds=(lo, hi) so the bound passes can propagate them")
        base = safe_name(f"{prefix}{name}_{w}")
        y = model.add_var(name=base, lb=float(lj.max()), ub=float(uj.max()))
        zs = [model.add_var(name=f"{base}_z{k}", var_type=mip.BINARY) for k in range(js.size)]
        V[w] = y
        # the largest upper bound among the *other* candidates, per candidate
        order = np.argsort(-uj, kind="stable")
        top, second = uj[order[0]], uj[order[1]]
        others = np.where(np.arange(js.size) == order[0], second, top)
        row([z.idx for z in zs], [1.0] * js.size, mip.EQUAL, 1.0, f"{base}_one")
        for k, j in enumerate(js.tolist()):
            M = max(float(others[k] - lj[k]), 0.0)
            xv = [Vp[j].idx] if is_var[k] else []
            xc = [-1.0] if is_var[k] else []
            row([y.idx] + xv, [1.0] + xc, mip.GREATER_OR_EQUAL, float(cp[j]), f"{base}_ge{k}")
            row([y.idx] + xv + [zs[k].idx], [1.0] + xc + [M], mip.LESS_OR_EQUAL, float(cp[j]) + M, f"{base}_le{k}")
        wins.append(w)
        units.append(js)
        binaries.append(zs)
        rec.n_vars += 1 + js.size
        rec.n_rows += 1 + 2 * js.size
        rec.n_binaries += js.size
    if r_names:
        rows.extend(r_idx, r_val, r_starts, r_sense, r_rhs, r_names)
        rec.maxes[name] = (np.asarray(wins, dtype=np.int64), units, binaries)
    return V, c


def _missing_bounds(name: str, parent: str, idx: np.ndarray, prefix: str = "") -> MissingBoundsError:
    return MissingBoundsError(
        f"node {name!r}{' (' + prefix.rstrip('_') + ')' if prefix else ''}: ReLU units "
        f"{idx[:10].tolist()}{'...' if idx.size > 10 else ''} ({idx.size} in all) may take both signs and have "
        f"an infinite pre-activation bound (from {parent!r}); big-M needs finite bounds. Pass "
        "input_bounds=(lo, hi) (or state_bounds= / action_bounds=) so the bound passes can propagate them, "
        "or compile with solver='gurobi' and formulation='sos1' or 'gurobi-max', which need none")


def _max_without_bigm(model, base, js, is_var, Vp, cp, lj, uj, rec, row):
    """One max window ``y = max_j (x_j + c_j)`` without big-M constants.

    ``"sos1"``: ``y - x_j - s_j = c_j`` with ``s_j >= 0``, weights ``lam_j in [0, 1]`` with
    ``sum lam = 1`` and an SOS1 set ``{s_j, lam_j}`` per candidate: some ``lam_j > 0``, so its
    ``s_j = 0`` and ``y = x_j + c_j``, while every ``s_j >= 0`` makes ``y`` the largest (exact).
    ``"max"``: Gurobi's ``y = max_(x_j + c_j)``, a column ``t = x + c`` where ``c != 0``."""
    base = safe_name(base)
    fin = lambda v: float(v) if np.isfinite(v) else mip.INF  # noqa: E731
    y = model.add_var(name=base, lb=-fin(-lj.max()), ub=fin(uj.max()))
    extras = model_extras(model)
    rec.n_vars += 1
    if rec.encoding == "sos1":
        lams = []
        for k, j in enumerate(js.tolist()):
            s = model.add_var(name=f"{base}_s{k}", lb=0.0, ub=fin(uj.max() - lj[k]))
            lam = model.add_var(name=f"{base}_l{k}", lb=0.0, ub=1.0)
            xv, xc = ([Vp[j].idx], [-1.0]) if is_var[k] else ([], [])
            row([y.idx] + xv + [s.idx], [1.0] + xc + [-1.0], mip.EQUAL, float(cp[j]), f"{base}_d{k}")
            model.add_sos([(s, 1.0), (lam, 2.0)], 1)
            extras["sos1"].append((s.idx, lam.idx))
            lams.append(lam)
        row([v.idx for v in lams], [1.0] * len(lams), mip.EQUAL, 1.0, f"{base}_one")
        rec.n_vars += 2 * js.size
        rec.n_rows += js.size + 1
        return y
    cols, const = [], -mip.INF
    for k, j in enumerate(js.tolist()):
        if not is_var[k]:
            const = max(const, float(cp[j]))
            continue
        xv = Vp[j]
        if float(cp[j]) != 0.0:  # max_ takes variables: x + c needs its own column
            t = model.add_var(name=f"{base}_x{k}", lb=-fin(-lj[k]), ub=fin(uj[k]))
            row([t.idx, xv.idx], [1.0, -1.0], mip.EQUAL, float(cp[j]), f"{base}_xd{k}")
            rec.n_vars += 1
            rec.n_rows += 1
            xv = t
        cols.append(xv.idx)
    extras.setdefault("maxn", []).append((y.idx, cols, None if const == -mip.INF else const))
    return y


def check_emittable(graph: Graph, encoding: str = "bigm") -> None:
    """Raise :class:`~nn2mip.errors.MissingBoundsError` before any emission if a ReLU unit that
    needs a binary (:func:`nn2mip.ir.binary_relus`: ``lb < 0 < ub``) has an infinite bound,
    naming the first such node, its units and the fix; what :func:`emit` would raise midway.
    The encodings without big-M (``"sos1"``, ``"max"``) need no bounds: nothing to check."""
    if encoding != "bigm":
        return
    for n in graph.topo():
        if graph.op(n) == "act":
            _, bad = graph.binary_relus(n)
            if bad.any():
                raise _missing_bounds(n, graph.parents(n)[0], np.flatnonzero(bad))
        elif graph.op(n) == "max":
            (p,) = graph.parents(n)
            _, bad = max_binaries(graph.node(p)["lb"], graph.node(p)["ub"], graph.node(n)["ptr"], graph.node(n)["idx"])
            if bad:
                raise MissingBoundsError(
                    f"node {n!r}: {bad} max windows read units of {p!r} with an infinite bound; exact max emission "
                    "needs finite bounds. Pass input_bounds=(lo, hi) so the bound passes can propagate them")


#: node op -> emitter; extend it to teach emit a new op
EMITTERS = {"affine": _emit_affine, "act": _emit_act, "max": _emit_max}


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
