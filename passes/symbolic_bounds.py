"""Sound symbolic (linear-relaxation) bounds: DeepPoly / CROWN back-substitution.

Interval arithmetic bounds every unit from a *box* of its parents, so correlations are
lost layer after layer, and step after step in a horizon program (the wrapping effect).
This pass bounds a unit by a linear function of the graph's inputs instead: starting
from ``z_i`` it substitutes backwards through the graph (the affine maps exactly; every
activation unit by linear bounds valid on its pre-activation interval ``[l, u]``) down
to the inputs, and only then takes the worst case over the input box:

* ID units (and ReLUs with ``l >= 0``) pass their coefficient on, ZERO units (and ReLUs
  with ``u <= 0``) drop it;
* an unstable ReLU ``y = relu(z)`` has the upper bound ``y <= u (z - l) / (u - l)`` (the
  chord) and the lower bound ``y >= a z`` with ``a = 1`` if ``u > -l`` else ``0`` (the
  DeepPoly choice); a positive coefficient takes the lower bound when bounding from
  below, a negative one the upper bound, and the other way round from above;
* a max unit ``y = max_j x_j`` has the lower bound ``y >= x_k`` (``k`` the candidate of
  largest lower bound) and the upper bound ``y <= max_j u_j`` (a constant); a window with
  a single undominated candidate is that candidate, exactly.

Nodes are visited in topological order and each unit that feeds an unstable ReLU (and
each output unit) gets the back-substituted bounds, intersected with the interval ones
from its already-tightened parents; so later relaxations use the tightest earlier bounds.
Bounds never loosen.

**Inputs as linear forms** (what carries bounds across horizon steps, see
:mod:`nn2mip.program`): the graph input ``x`` may be given as :class:`LinearForms`
``A_lo f + c_lo <= x <= A_hi f + c_hi`` over *free variables* ``f`` in a box (the actions
``u_0..u_t`` of a plan, the initial state fixed). A bound ``Lam x + c`` at the inputs
then becomes ``(Lam+ A_lo + Lam- A_hi) f + ...`` before the worst case over ``f`` is
taken (and the better of that and the plain box bound of ``x`` is kept). The output
units' bounds come back as forms in the same ``f`` (:attr:`SymbolicBounds.output_forms`),
ready to be the next step's state forms. Without forms the free variables are the
inputs themselves.

Cost: one back-substitution per node that needs it, with as many rows as the node has
unstable units: matrix products of those rows with every weight matrix above the node
(sparse ones included). The rows go in blocks of at most :data:`ROW_BLOCK` numbers per
coefficient matrix, so memory grows with the widest node, not with its square.
A dense 12-256-256-256-8 net takes ~20 ms. Results are widened outward by
``1e-9 (1 + |v| + scale)`` (``scale`` the magnitude of the summed terms) so that float
rounding never makes them unsound.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from nn2mip.ir import ID, RELU, Graph, max_candidates
from nn2mip.passes.interval_bounds import interval_affine, node_interval
from nn2mip.pipeline import Pass

_OUTWARD = 1e-9
#: back-substitute at most this many (rows x units) coefficients at once
ROW_BLOCK = 1_000_000


@dataclass
class LinearForms:
    """Linear bounds ``A_lo @ f + c_lo <= x <= A_hi @ f + c_hi`` of a vector ``x`` (``k`` entries)
    in free variables ``f`` with ``f_lo <= f <= f_hi``; ``A_*`` are ``(k, nf)``, ``c_*`` ``(k,)``."""

    A_lo: np.ndarray
    c_lo: np.ndarray
    A_hi: np.ndarray
    c_hi: np.ndarray

    @classmethod
    def constant(cls, values, nf: int) -> "LinearForms":
        """A known vector: ``x = values`` (zero coefficients)."""
        v = np.asarray(values, float).reshape(-1)
        Z = np.zeros((v.size, nf))
        return cls(Z, v.copy(), Z.copy(), v.copy())

    @classmethod
    def free(cls, start: int, size: int, nf: int) -> "LinearForms":
        """``x = f[start:start + size]``."""
        A = np.zeros((size, nf))
        A[np.arange(size), start + np.arange(size)] = 1.0
        return cls(A, np.zeros(size), A.copy(), np.zeros(size))

    @classmethod
    def concat(cls, parts) -> "LinearForms":
        parts = list(parts)
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("A_lo", "c_lo", "A_hi", "c_hi")))

    @property
    def size(self) -> int:
        return self.c_lo.size

    def pad(self, nf: int) -> "LinearForms":
        """The same forms over ``nf >= current`` free variables (new ones with zero coefficients)."""
        extra = nf - self.A_lo.shape[1]
        if extra <= 0:
            return self
        z = np.zeros((self.size, extra))
        return LinearForms(np.hstack([self.A_lo, z]), self.c_lo, np.hstack([self.A_hi, z]), self.c_hi)

    def concretize(self, f_lo, f_hi):
        """The box ``(lo, hi)`` of ``x`` over the free box (infinite sides handled)."""
        lo = interval_affine(self.A_lo, f_lo, f_hi)[0] + self.c_lo
        hi = interval_affine(self.A_hi, f_lo, f_hi)[1] + self.c_hi
        return lo, hi


def _magnitude(Lam: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """``|Lam| @ max(|lb|, |ub|)`` over the finite entries: the size of the summed terms."""
    m = np.maximum(np.where(np.isfinite(lb), np.abs(lb), 0.0), np.where(np.isfinite(ub), np.abs(ub), 0.0))
    return np.abs(Lam) @ m


class _Backsub:
    """Back-substitution of linear functions of one node down to the graph inputs."""

    def __init__(self, graph: Graph):
        self.g = graph
        self.order = graph.topo()
        self.pos = {n: i for i, n in enumerate(self.order)}
        self.offsets, start = {}, 0
        for n in graph.inputs:
            self.offsets[n] = (start, start + graph.node(n)["size"])
            start += graph.node(n)["size"]
        self.total = start

    def lower(self, target: str, E: np.ndarray):
        """``(Lam, const)`` with ``E @ v_target >= Lam @ x + const`` for all inputs ``x`` in the
        current bounds (``Lam`` over the concatenated inputs)."""
        g = self.g
        r = E.shape[0]
        coef = {target: E}
        const = np.zeros(r)
        Lam = np.zeros((r, self.total))
        # visit ancestors in reverse topological order: a node's coefficient is complete
        # once all of its children (later in the order) have been processed
        pending = {self.pos[target]: target}
        while pending:
            i = max(pending)
            n = pending.pop(i)
            L = coef.pop(n)
            d = g.node(n)
            if d["op"] == "input":
                a, b = self.offsets[n]
                Lam[:, a:b] += L
                continue
            if d["op"] == "affine":
                const += L @ d["bias"]
                for p in g.parents(n):
                    self._add(coef, pending, p, L @ g.weight(p, n))
                continue
            if d["op"] == "max":
                const += self._max(n, L, coef, pending)
                continue
            (p,) = g.parents(n)
            pl, pu = g.node(p)["lb"], g.node(p)["ub"]
            k = d["kinds"]
            relu = k == RELU
            through = (k == ID) | (relu & (pl >= 0))
            unstable = relu & ~(pl >= 0) & ~(pu <= 0)
            s = np.zeros(k.size)  # slope of the upper (chord) bound
            t = np.zeros(k.size)  # its intercept
            alpha = np.zeros(k.size)  # slope of the lower bound
            fin = unstable & np.isfinite(pl) & np.isfinite(pu)
            if fin.any():
                s[fin] = pu[fin] / (pu[fin] - pl[fin])
                t[fin] = -s[fin] * pl[fin]
                alpha[fin] = (pu[fin] > -pl[fin]).astype(float)
            low_inf = unstable & ~np.isfinite(pl) & np.isfinite(pu)
            t[low_inf] = pu[low_inf]  # the chord's limit: y <= u
            up_inf = unstable & ~np.isfinite(pu)  # no upper bound at all
            alpha[up_inf] = 1.0
            s[through] = alpha[through] = 1.0
            Lp, Ln = np.maximum(L, 0.0), np.minimum(L, 0.0)
            bounded = unstable & ~up_inf
            if bounded.any():
                # negative coefficients take the upper bound y <= s z + t: constant t each
                const += Ln[:, bounded] @ t[bounded]
            if up_inf.any():
                const[(Ln[:, up_inf] < 0).any(1)] = -np.inf
            self._add(coef, pending, p, Lp * alpha + Ln * s)
        return Lam, const

    def _max(self, n: str, L: np.ndarray, coef, pending) -> np.ndarray:
        """Substitute through max node ``n``: ``y >= x_k`` (the candidate of largest lower
        bound), ``y <= max u`` (exact where one candidate is left); returns the constant."""
        g = self.g
        d = g.node(n)
        (p,) = g.parents(n)
        pl, pu = g.node(p)["lb"], g.node(p)["ub"]
        ptr, idx = d["ptr"], d["idx"]
        cand = max_candidates(pl, pu, ptr, idx)
        single = np.add.reduceat(cand.astype(np.int64), ptr[:-1]) == 1
        lbs = np.where(cand, pl[idx], -np.inf)
        lbs = np.where(np.isnan(lbs), -np.inf, lbs)
        # per window the first position of its largest candidate lower bound
        best = np.maximum.reduceat(lbs, ptr[:-1])
        hit = cand & (lbs == np.repeat(best, np.diff(ptr)))
        pos = np.flatnonzero(hit)
        win = np.repeat(np.arange(d["size"]), np.diff(ptr))[pos]
        first = np.unique(win, return_index=True)[1]
        k = np.empty(d["size"], dtype=np.int64)
        k[win[first]] = idx[pos[first]]
        ubs = np.maximum.reduceat(np.where(cand, pu[idx], -np.inf), ptr[:-1])
        Lp, Ln = np.maximum(L, 0.0), np.minimum(L, 0.0)
        X = Lp + Ln * single
        P = sp.csr_array((np.ones(d["size"]), (np.arange(d["size"]), k)), shape=(d["size"], g.node(p)["size"]))
        self._add(coef, pending, p, X @ P)
        const = np.zeros(L.shape[0])
        multi = ~single
        if multi.any():
            fin = multi & np.isfinite(ubs)
            const += Ln[:, fin] @ ubs[fin]
            inf = multi & ~np.isfinite(ubs)
            if inf.any():
                const[(Ln[:, inf] < 0).any(1)] = -np.inf
        return const

    def _add(self, coef, pending, p, M):
        if p in coef:
            coef[p] = coef[p] + M
        else:
            coef[p] = M
            pending[self.pos[p]] = p


def _bound_rows(bs: _Backsub, target: str, rows: np.ndarray, size: int, forms, f_box, x_lb, x_ub,
                want_forms: bool = False):
    """Lower and upper bounds of units ``rows`` of ``target``; with ``want_forms`` also the
    bounds as forms in the free variables (``(A_lo, c_lo, A_hi, c_hi)``)."""
    E = np.zeros((rows.size, size))
    E[np.arange(rows.size), rows] = 1.0
    out = []
    form_parts = []
    for sign in (1.0, -1.0):  # upper bound of z = -(lower bound of -z)
        Lam, const = bs.lower(target, sign * E)
        box = interval_affine(Lam, x_lb, x_ub)[0] + const
        scale = _magnitude(Lam, x_lb, x_ub) + np.abs(const)
        best = box
        if forms is not None:
            Lp, Ln = np.maximum(Lam, 0.0), np.minimum(Lam, 0.0)
            G = Lp @ forms.A_lo + Ln @ forms.A_hi
            c = interval_affine(Lam, forms.c_lo, forms.c_hi)[0] + const
            sym = interval_affine(G, *f_box)[0] + c
            scale = np.maximum(scale, _magnitude(G, *f_box) + np.abs(c))
            with np.errstate(invalid="ignore"):
                best = np.fmax(box, sym)
            if want_forms:
                form_parts.append((sign * G, sign * c))
        eps = _OUTWARD * (1.0 + np.abs(best) + scale)
        out.append(sign * (best - eps))
        if want_forms and forms is not None:
            # widen the form's constant alike, so the carried form stays sound too
            G, c = form_parts[-1]
            form_parts[-1] = (G, c - sign * eps)
    lo, hi = out
    return lo, hi, form_parts


def _bound_rows_blocked(bs: _Backsub, target: str, rows: np.ndarray, size: int, forms, f_box, x_lb, x_ub,
                        want_forms: bool = False):
    """:func:`_bound_rows` over blocks of rows, so that no coefficient matrix of the
    back-substitution holds more than about :data:`ROW_BLOCK` numbers."""
    width = max([bs.g.node(n)["size"] for n in bs.order] + [1])
    step = max(1, ROW_BLOCK // width)
    if rows.size <= step:
        return _bound_rows(bs, target, rows, size, forms, f_box, x_lb, x_ub, want_forms)
    los, his, parts = [], [], []
    for s in range(0, rows.size, step):
        lo, hi, p = _bound_rows(bs, target, rows[s:s + step], size, forms, f_box, x_lb, x_ub, want_forms)
        los.append(lo)
        his.append(hi)
        parts.append(p)
    if want_forms and forms is not None:
        parts = [(np.vstack([q[k][0] for q in parts]), np.concatenate([q[k][1] for q in parts])) for k in (0, 1)]
    else:
        parts = []
    return np.concatenate(los), np.concatenate(his), parts


def propagate_symbolic(graph: Graph, forms: LinearForms | None = None, free_bounds=None,
                       want_output_forms: bool = False):
    """Tighten every node's bounds with back-substituted linear bounds (module doc).

    Args:
        graph: the IR graph, its input bounds set; modified in place.
        forms: linear forms of the concatenated input in free variables (None: the inputs
            are the free variables).
        free_bounds: ``(f_lo, f_hi)`` of the free variables (needed with ``forms``).
        want_output_forms: also return the outputs' bounds as :class:`LinearForms`.

    Returns:
        ``(changed, output_forms)``; ``output_forms`` is None unless asked for.
    """
    x_lb, x_ub = graph.input_bounds()
    if forms is None and want_output_forms:
        nf = x_lb.size
        forms = LinearForms.free(0, nf, nf)
        free_bounds = (x_lb, x_ub)
    elif forms is None:
        # the inputs are the free variables: the box bound is all there is (and no identity
        # forms of inputs x inputs numbers are built)
        free_bounds = (x_lb, x_ub)
    elif free_bounds is None:
        raise ValueError("propagate_symbolic: forms= needs free_bounds=(f_lo, f_hi)")
    if forms is not None and forms.size != x_lb.size:
        raise ValueError(f"propagate_symbolic: forms bound {forms.size} inputs, the graph has {x_lb.size}")
    f_box = (np.asarray(free_bounds[0], float), np.asarray(free_bounds[1], float))
    bs = _Backsub(graph)
    outputs = set(graph.outputs) if want_output_forms else set()
    out_forms = {}
    changed = False
    for n in bs.order:
        d = graph.node(n)
        if d["op"] == "input":
            continue
        lo, hi = node_interval(graph, n)  # from the (already tightened) parents
        lo, hi = np.maximum(lo, d["lb"]), np.minimum(hi, d["ub"])
        rows = _rows_needing(graph, n, lo, hi) if d["op"] == "affine" else np.zeros(0, int)
        if forms is None and rows.size and all(graph.op(p) == "input" for p in graph.parents(n)):
            rows = rows[:0]  # an affine map of the input box: its interval bounds are exact already
        if n in outputs:
            rows = np.arange(d["size"])
        if rows.size:
            slo, shi, parts = _bound_rows_blocked(bs, n, rows, d["size"], forms, f_box, x_lb, x_ub,
                                                  want_forms=n in outputs)
            with np.errstate(invalid="ignore"):
                lo[rows] = np.fmax(lo[rows], slo)
                hi[rows] = np.fmin(hi[rows], shi)
            if n in outputs:
                (Gl, cl), (Gu, cu) = parts
                out_forms[n] = LinearForms(Gl, cl, Gu, cu)
        with np.errstate(invalid="ignore"):
            tighter = ((np.isfinite(lo) & (lo > d["lb"] + 1e-9 * (1 + np.abs(lo))))
                       | (np.isfinite(hi) & (hi < d["ub"] - 1e-9 * (1 + np.abs(hi)))))
        changed |= bool(tighter.any())
        d["lb"], d["ub"] = lo, hi
    if not want_output_forms:
        return changed, None
    parts = []
    for n in graph.outputs:
        if n in out_forms:
            parts.append(out_forms[n])
        else:  # an input node as output: its own form
            a, b = bs.offsets[n]
            parts.append(LinearForms(forms.A_lo[a:b], forms.c_lo[a:b], forms.A_hi[a:b], forms.c_hi[a:b]))
    return changed, LinearForms.concat(parts)


def _rows_needing(graph: Graph, n: str, lo, hi) -> np.ndarray:
    """Units of affine node ``n`` that feed a ReLU unit still unstable under ``[lo, hi]``."""
    need = np.zeros(lo.size, bool)
    for c in graph.children(n):
        cd = graph.node(c)
        if cd["op"] == "act":
            need |= (cd["kinds"] == RELU) & (lo < 0) & (hi > 0)
        elif cd["op"] == "max":  # the candidates of windows that still need binaries
            ptr, idx = cd["ptr"], cd["idx"]
            cand = max_candidates(lo, hi, ptr, idx)
            multi = np.repeat(np.add.reduceat(cand.astype(np.int64), ptr[:-1]) >= 2, np.diff(ptr))
            need[idx[cand & multi]] = True
    return np.flatnonzero(need)


@dataclass
class SymbolicBounds(Pass):
    """Tighten bounds with DeepPoly/CROWN linear relaxations (see the module doc).

    ``input_forms`` / ``free_bounds``: the graph input as linear forms of free variables
    (set by :class:`nn2mip.program.Program` per horizon step); None: the inputs are free.
    After a run with ``output_forms=True``, :attr:`result_forms` holds the outputs'
    bounds as :class:`LinearForms` in the same free variables.
    """

    name: ClassVar[str] = "symbolic_bounds"
    input_forms: LinearForms | None = field(default=None, repr=False)
    free_bounds: tuple | None = field(default=None, repr=False)
    output_forms: bool = False
    result_forms: LinearForms | None = field(default=None, repr=False, compare=False)

    def run(self, graph: Graph):
        lb, ub = graph.input_bounds()
        if self.input_forms is None and not (np.isfinite(lb).any() or np.isfinite(ub).any()):
            return graph, False  # an unbounded input box: nothing to substitute into
        with np.errstate(invalid="ignore"):
            changed, self.result_forms = propagate_symbolic(graph, self.input_forms, self.free_bounds,
                                                            want_output_forms=self.output_forms)
        return graph, changed


__all__ = ["SymbolicBounds", "LinearForms", "propagate_symbolic"]
