"""Affine tensor values over IR nodes, and the exact ReLU rewrites: shared by the frontends that
walk an op graph (:mod:`.torch_export`, :mod:`.onnx`).

A value is either a *constant* tensor or a :class:`Lin`, an affine expression
``value = sum_n T_n @ x_n + bias`` over IR nodes ``x_n``. Linear ops map the coefficient
tensors exactly by running the op itself on them under ``torch.vmap``
(:func:`multilinear`, :func:`joint_linear`), so chains of linear ops create no IR nodes;
:class:`AffineBuilder` materialises an IR ``affine`` node only in front of a ReLU and at the
outputs. Piecewise-linear ops that are exact compositions of ReLUs are rewritten through
:meth:`AffineBuilder.relu` (:func:`clamp`, :func:`leaky_relu`, :func:`absolute`,
:func:`maximum`, :func:`minimum`).

**Sparse coefficients.** A coefficient block may be a :class:`SparseT` (a CSR matrix over the
flattened value) instead of a dense tensor: the identity of an IR node is one, and so is
everything convolutions (:func:`convolve`), average pooling (:func:`pool_average`), max
pooling (:meth:`AffineBuilder.max_pool`), padding and the index-moving ops (view, reshape,
flatten, permute, slice, cat, ...) make of it; element-wise scaling and sums of same-shape
values stay sparse too. Those never build a dense ``units x units`` block, so a conv net on a
28x28 image lowers in memory proportional to its nonzeros. A product with a constant matrix
(``linear``, ``matmul``) gives dense coefficients (a dense layer is dense); any other linear
op on sparse coefficients densifies them when that is small and otherwise applies the op to
blocks of unit vectors (:func:`_probe`), so every op that lowers densely lowers sparsely too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from nn2mip.frontends import conv as _conv
from nn2mip.ir import Graph

aten = torch.ops.aten
DTYPE = torch.float64
#: values are tracked with dense coefficient tensors; beyond this many numbers per value
#: (8 bytes each) lowering stops with an error instead of exhausting memory
MAX_COEFFICIENTS = 50_000_000
#: sparse coefficients are densified for a generic op only below this many numbers; beyond,
#: the op is applied to blocks of unit vectors of about this many numbers each
DENSIFY_LIMIT = 1_000_000
#: a sparse block is stored as a CSR edge matrix when it has more entries than this (smaller
#: ones are stored dense, as they always were)
SPARSE_EDGE_MIN = 4096


# ---------------------------------------------------------------------------- values
@dataclass
class Lin:
    """An affine tensor ``value[i] = sum_n terms[n][i, :] @ x_n + bias[i]`` over IR nodes.

    ``bias`` has the value's tensor shape ``S``; each ``terms[n]`` has shape ``S + (size_n,)``.
    """

    terms: dict
    bias: torch.Tensor

    @property
    def shape(self):
        return tuple(self.bias.shape)


class Unsupported(Exception):
    """Raised inside op handlers; turned into UnsupportedModelError with the node's context.

    ``final``: decomposing the program cannot help (a nonlinear op), so do not retry.
    """

    def __init__(self, msg: str, final: bool = False):
        super().__init__(msg)
        self.final = final


def is_lin(v) -> bool:
    return isinstance(v, Lin)


class SparseT:
    """Sparse coefficients of a value of shape ``vshape`` over an IR node of ``K`` units: the
    CSR matrix ``m`` of shape ``(prod(vshape), K)`` (rows in C order). Quacks like the dense
    tensor where the frontends only look: ``shape`` (``vshape + (K,)``) and ``numel()`` (the
    stored entries, what the coefficient limits count)."""

    __slots__ = ("m", "vshape")

    def __init__(self, m, vshape):
        self.m = sp.csr_array(m)
        self.vshape = tuple(int(x) for x in vshape)

    @property
    def shape(self):
        return self.vshape + (int(self.m.shape[1]),)

    def numel(self) -> int:
        return int(self.m.nnz)


def is_sparse_term(T) -> bool:
    return isinstance(T, SparseT)


def term_csr(T):
    """Coefficients as a CSR matrix ``(prod(value shape), K)``, dense blocks included."""
    if isinstance(T, SparseT):
        return T.m
    return sp.csr_array(T.reshape(-1, T.shape[-1]).numpy())


def dense_term(T, limit: int = MAX_COEFFICIENTS) -> torch.Tensor:
    """Coefficients as a dense tensor; refuses beyond ``limit`` numbers."""
    if not isinstance(T, SparseT):
        return T
    n = int(np.prod(T.shape))
    if n > limit:
        raise Unsupported(f"needs dense coefficients of {n:.2e} numbers (value shape {T.vshape} over "
                          f"{T.shape[-1]} units), past the frontend's limit of {limit:.0e}", final=True)
    return torch.from_numpy(T.m.toarray()).reshape(T.shape)


def has_sparse(v) -> bool:
    return is_lin(v) and any(isinstance(T, SparseT) for T in v.terms.values())


def densify(v: Lin, limit: int = MAX_COEFFICIENTS) -> Lin:
    return Lin({n: dense_term(T, limit) for n, T in v.terms.items()}, v.bias) if has_sparse(v) else v


def apply_matrix(v: Lin, A, out_shape, bias_out=None) -> Lin:
    """The value ``A @ flat(v)`` reshaped to ``out_shape`` (``A`` sparse, ``(prod(out), prod(v.shape))``);
    ``bias_out`` (the op run on the bias) defaults to ``A @ flat(bias)``."""
    A = sp.csr_array(A)
    if bias_out is None:
        bias_out = torch.from_numpy(A @ v.bias.reshape(-1).numpy()).reshape(tuple(out_shape))
    return Lin({n: SparseT(A @ term_csr(T), out_shape) for n, T in v.terms.items()}, bias_out)


def _opname(target) -> str:
    packet = getattr(target, "overloadpacket", None)
    return getattr(packet, "__name__", None) or getattr(target, "__name__", "")


#: ops that only move, repeat or drop entries: their coefficients follow an index map
_GATHER = {"view", "reshape", "_unsafe_view", "flatten", "unflatten", "unsqueeze", "squeeze", "permute",
           "transpose", "t", "numpy_T", "slice", "select", "narrow", "expand", "clone", "contiguous", "alias",
           "detach", "lift_fresh_copy", "view_copy", "permute_copy", "expand_copy", "t_copy", "transpose_copy",
           "unsqueeze_copy", "squeeze_copy", "slice_copy", "select_copy", "alias_copy", "flip", "roll", "repeat",
           "tile", "index_select", "index", "gather", "take_along_dim", "take", "repeat_interleave", "split",
           "split_with_sizes", "unbind", "chunk", "tensor_split", "movedim", "swapaxes", "swapdims", "diagonal",
           "resolve_conj", "resolve_neg", "conj", "positive"}
#: ops of the form x * c (element-wise, c constant): a row scaling
_SCALE = {"mul", "div", "true_divide", "neg"}
#: ops jointly gathering from their summands
_GATHER_JOINT = {"cat", "concat", "concatenate", "stack", "hstack", "vstack", "where", "masked_fill",
                 "slice_scatter", "select_scatter", "diagonal_scatter", "index_copy"}
_SUM_JOINT = {"add", "sub", "rsub"}


def _index_rows(out, n_in: int):
    """The selection matrix of an index map (``out`` holds ``1 + source`` or 0 for none), or None
    when ``out`` is not an index map (the op was not a pure gather)."""
    flat = out.reshape(-1).numpy()
    src = np.rint(flat).astype(np.int64) - 1
    if not np.array_equal(src + 1, flat) or src.min(initial=0) < -1 or src.max(initial=-1) >= n_in:
        return None
    r = np.flatnonzero(src >= 0)
    return sp.csr_array((np.ones(r.size), (r, src[r])), shape=(flat.size, n_in))


def _gather(f, v: Lin):
    """A gather op ``f`` on a value with sparse coefficients, through its index map; None if it is not one."""
    n_in = int(v.bias.numel())
    ar = torch.arange(1, n_in + 1, dtype=DTYPE).reshape(v.shape)
    out = f(ar)
    bias_out = f(v.bias)
    outs = out if isinstance(out, (tuple, list)) else (out,)
    sels = [_index_rows(o, n_in) for o in outs]
    if any(S is None for S in sels):
        return None
    lins = [Lin({n: SparseT(S @ term_csr(T), o.shape) for n, T in v.terms.items()}, b)
            for S, o, b in zip(sels, outs, bias_out if isinstance(out, (tuple, list)) else (bias_out,))]
    return tuple(lins) if isinstance(out, (tuple, list)) else lins[0]


def _probe(f, v: Lin):
    """Any linear ``f`` on a value with sparse coefficients: the op's matrix, column block by
    column block (``f`` on unit vectors under vmap), applied to the coefficients."""
    n_in = int(v.bias.numel())
    bias_out = f(v.bias)
    outs = bias_out if isinstance(bias_out, (tuple, list)) else (bias_out,)
    n_out = sum(int(o.numel()) for o in outs)
    step = max(1, DENSIFY_LIMIT // max(1, n_in + n_out))
    parts = [[] for _ in outs]
    for s0 in range(0, n_in, step):
        k = min(step, n_in - s0)
        E = torch.zeros(n_in, k, dtype=DTYPE)
        E[torch.arange(s0, s0 + k), torch.arange(k)] = 1.0
        res = vmap(f, E.reshape(tuple(v.shape) + (k,)))
        res = res if isinstance(res, (tuple, list)) else (res,)
        for q, o in enumerate(res):
            parts[q].append(sp.csr_array(o.reshape(-1, k).numpy()))
    lins = []
    for q, o in enumerate(outs):
        A = sp.hstack(parts[q], format="csr")
        A.eliminate_zeros()
        lins.append(Lin({n: SparseT(A @ term_csr(T), o.shape) for n, T in v.terms.items()}, o))
    return tuple(lins) if isinstance(bias_out, (tuple, list)) else lins[0]


def _scaled(f, v: Lin):
    """An element-wise scaling ``f`` (x * c, x / c, -x) on sparse coefficients; None when ``c``
    broadcasts the value to a larger shape."""
    scale = f(torch.ones(v.shape, dtype=DTYPE))
    if tuple(scale.shape) != tuple(v.shape):
        return None
    D = sp.diags_array(scale.reshape(-1).numpy())
    return Lin({n: SparseT(D @ term_csr(T), v.shape) for n, T in v.terms.items()}, f(v.bias))


def _matmul_sparse(name: str, args, lin_pos: int, v: Lin):
    """``x @ B`` / ``linear(x, W)`` / ``A @ x`` with a constant matrix: dense coefficients (a dense
    layer) computed from the sparse ones; None for shapes this does not cover."""
    other = args[1 - lin_pos] if len(args) >= 2 else None
    if not isinstance(other, torch.Tensor) or other.ndim != 2 or len(v.shape) < 1:
        return None
    if name == "linear" and lin_pos == 0:
        B = other.T
    elif name in ("mm", "matmul") and lin_pos == 0:
        B = other
    elif name in ("mm", "matmul") and lin_pos == 1 and len(v.shape) == 2:
        # A @ x, x (n, k): out[i, j] = sum_l A[i, l] x[l, j] -> kron(A, I_k)
        M = sp.kron(sp.csr_array(other.numpy()), sp.eye_array(v.shape[1]), format="csr")
        out_shape = (other.shape[0], v.shape[1])
        return _dense_lin(v, M, out_shape, torch.matmul(other, v.bias))
    else:
        return None
    if v.shape[-1] != B.shape[0]:
        return None
    rows = int(np.prod(v.shape[:-1])) if len(v.shape) > 1 else 1
    M = sp.kron(sp.eye_array(rows), sp.csr_array(B.T.numpy()), format="csr")
    out_shape = tuple(v.shape[:-1]) + (B.shape[1],)
    return _dense_lin(v, M, out_shape, torch.matmul(v.bias, B))


def _dense_lin(v: Lin, M, out_shape, bias_out):
    terms = {}
    for n, T in v.terms.items():
        C = sp.csr_array(M @ term_csr(T))
        if C.shape[0] * C.shape[1] <= MAX_COEFFICIENTS:
            terms[n] = torch.from_numpy(C.toarray()).reshape(tuple(out_shape) + (C.shape[1],))
        else:
            terms[n] = SparseT(C, out_shape)
    return Lin(terms, bias_out)


def _sparse_single(target, f, args, v: Lin, lin_pos: int):
    """The sparse route of :func:`multilinear`: the value after op ``f``, or None to densify."""
    name = _opname(target)
    if name in _GATHER:
        out = _gather(f, v)
        if out is not None:
            return out
    if name in _SCALE:
        out = _scaled(f, v)
        if out is not None:
            return out
    if name in ("linear", "mm", "matmul"):
        out = _matmul_sparse(name, args, lin_pos, v)
        if out is not None:
            return out
    if sum(int(np.prod(T.shape)) for T in v.terms.values()) <= DENSIFY_LIMIT:
        return None
    return _probe(f, v)


def const_float(c):
    """A constant as a float64 tensor (python scalars included)."""
    if isinstance(c, torch.Tensor):
        return c.to(DTYPE)
    return torch.tensor(float(c), dtype=DTYPE)


def as_lin(v) -> Lin:
    return v if is_lin(v) else Lin({}, const_float(v))


def vmap(f, *tensors):
    """Apply ``f`` to coefficient tensors whose last dim is the IR-unit dim."""
    return torch.vmap(f, in_dims=tuple(-1 for _ in tensors), out_dims=-1)(*tensors)


def regroup(terms_out: dict, bias_out):
    """Make one Lin (or a tuple of Lins, for ops returning several tensors)."""
    if isinstance(bias_out, (tuple, list)):
        return tuple(Lin({n: t[i] for n, t in terms_out.items()}, b) for i, b in enumerate(bias_out))
    return Lin(terms_out, bias_out)


# ---------------------------------------------------------------------------- generic op classes
def _leaves(args, kwargs):
    flat, spec = torch.utils._pytree.tree_flatten((list(args), dict(kwargs)), is_leaf=is_lin)
    return flat, spec


def multilinear(target, args, kwargs, linear_in=None):
    """An op linear in each tensor argument separately (mul, matmul, view, sum, ...).

    Exactly one argument may be affine; it must sit at a position in ``linear_in``
    (positional indices; ``None`` = any). The constants are multiplicative, so the op
    maps coefficient tensors exactly as it maps the bias.
    """
    flat, spec = _leaves(args, kwargs)
    lin_idx = [i for i, v in enumerate(flat) if is_lin(v)]
    if len(lin_idx) > 1:
        raise Unsupported("multiplies two variable tensors (nonlinear); only products with constants "
                           "are affine", final=True)
    (i,) = lin_idx
    if linear_in is not None:
        pos = [k for k, a in enumerate(args) if any(is_lin(x) for x in
                                                     torch.utils._pytree.tree_leaves(a, is_leaf=is_lin))]
        if not pos or pos[0] not in linear_in:
            raise Unsupported("is nonlinear in this (variable) argument; only the "
                               f"argument(s) at position {sorted(linear_in)} may depend on the inputs")
    v = flat[i]

    def f(a):
        leaves = list(flat)
        leaves[i] = a
        a_args, a_kwargs = torch.utils._pytree.tree_unflatten(leaves, spec)
        return target(*a_args, **a_kwargs)

    if has_sparse(v):
        lin_pos = next((k for k, a in enumerate(args) if a is v), -1)
        out = _sparse_single(target, f, args, v, lin_pos)
        if out is not None:
            return out
        v = densify(v)
    bias_out = f(v.bias)
    terms_out = {n: vmap(f, T) for n, T in v.terms.items()}
    return regroup(terms_out, bias_out)


def joint_linear(target, args, kwargs, summands):
    """An op jointly linear in its *summand* arguments (add, sub, cat, where, ...).

    ``summands`` are positional indices whose tensors (or lists of tensors) add up
    linearly; other arguments (dims, boolean masks, ``alpha``) are fixed. Constant
    summands go into the bias only; for the coefficients they are zero.
    """
    args = list(args)
    slots = []  # (position, index in list or None, value)
    for p in summands:
        if p >= len(args):
            continue
        a = args[p]
        if isinstance(a, (list, tuple)):
            slots += [(p, j, x) for j, x in enumerate(a)]
        else:
            slots.append((p, None, a))
    lin_slots = [s for s in slots if is_lin(s[2])]
    if any(has_sparse(s[2]) for s in lin_slots):
        out = _sparse_joint(target, args, kwargs, slots, build_fn=lambda vals: _build(args, slots, vals))
        if out is not None:
            return out
        for k, s_ in enumerate(slots):
            if has_sparse(s_[2]):
                slots[k] = (s_[0], s_[1], densify(s_[2]))
        lin_slots = [s for s in slots if is_lin(s[2])]
    nodes = []
    for s in lin_slots:
        nodes += [n for n in s[2].terms if n not in nodes]

    def build(values):  # values: replacement per slot, in order
        return _build(args, slots, values)

    def zero_like(x):  # a constant summand contributes nothing to the coefficients
        if isinstance(x, torch.Tensor):
            return torch.zeros(x.shape, dtype=DTYPE)
        return 0.0

    bias_out = target(*build([s[2].bias if is_lin(s[2]) else s[2] for s in slots]), **kwargs)
    terms_out = {}
    for n in nodes:
        K = next(s[2].terms[n].shape[-1] for s in lin_slots if n in s[2].terms)
        batched = [s[2].terms[n] if n in s[2].terms else torch.zeros(s[2].shape + (K,), dtype=DTYPE)
                   for s in lin_slots]
        fixed = {k: zero_like(s[2]) for k, s in enumerate(slots) if not is_lin(s[2])}
        lin_pos = [k for k, s in enumerate(slots) if is_lin(s[2])]

        def f(*bs, fixed=fixed, lin_pos=lin_pos):
            vals = [None] * len(slots)
            for k, b in zip(lin_pos, bs):
                vals[k] = b
            for k, z in fixed.items():
                vals[k] = z
            return target(*build(vals), **kwargs)

        terms_out[n] = vmap(f, *batched)
    return regroup(terms_out, bias_out)


def _build(args, slots, values):
    """``args`` with the summand slots replaced by ``values``."""
    out = [list(a) if isinstance(a, (list, tuple)) else a for a in args]
    for (p, j, _), val in zip(slots, values):
        if j is None:
            out[p] = val
        else:
            out[p][j] = val
    return out


def _sparse_joint(target, args, kwargs, slots, build_fn):
    """The sparse route of :func:`joint_linear` (sums of same-shape values, concatenations and
    selections); None to densify."""
    name = _opname(target)
    lins = [s[2] for s in slots if is_lin(s[2])]
    bias_out = target(*build_fn([s[2].bias if is_lin(s[2]) else s[2] for s in slots]), **kwargs)
    if isinstance(bias_out, (tuple, list)):
        return None
    nodes = []
    for v in lins:
        nodes += [n for n in v.terms if n not in nodes]

    def zeros_like(x):
        return torch.zeros(x.shape, dtype=DTYPE) if isinstance(x, torch.Tensor) else 0.0

    if name in _SUM_JOINT:
        if any(tuple(v.shape) != tuple(bias_out.shape) for v in lins):
            return None
        terms = {}
        for k, s in enumerate(slots):
            if not is_lin(s[2]):
                continue
            probe = [torch.ones(s[2].shape, dtype=DTYPE) if q == k else
                     (torch.zeros(x[2].shape, dtype=DTYPE) if is_lin(x[2]) else zeros_like(x[2]))
                     for q, x in enumerate(slots)]
            scale = target(*build_fn(probe), **kwargs).reshape(-1).numpy()
            D = sp.diags_array(scale)
            for n, T in s[2].terms.items():
                C = D @ term_csr(T)
                terms[n] = C if n not in terms else terms[n] + C
        return Lin({n: SparseT(C, bias_out.shape) for n, C in terms.items()}, bias_out)
    if name in _GATHER_JOINT:
        # an index map over all summands at once: slot k's entries are numbered after slot k-1's
        offsets, start = [], 0
        for s in slots:
            offsets.append(start)
            start += int(s[2].bias.numel()) if is_lin(s[2]) else 0
        probe = [(torch.arange(1, s[2].bias.numel() + 1, dtype=DTYPE).reshape(s[2].shape) + off)
                 if is_lin(s[2]) else zeros_like(s[2]) for s, off in zip(slots, offsets)]
        kw = dict(kwargs)
        S = _index_rows(target(*build_fn(probe), **kw), start)
        if S is None:
            return None
        terms = {}
        for s, off in zip(slots, offsets):
            if not is_lin(s[2]):
                continue
            n_s = int(s[2].bias.numel())
            Ss = S[:, off:off + n_s]
            for n, T in s[2].terms.items():
                C = Ss @ term_csr(T)
                terms[n] = C if n not in terms else terms[n] + C
        return Lin({n: SparseT(C, bias_out.shape) for n, C in terms.items()}, bias_out)
    return None


# ---------------------------------------------------------------------------- building the IR
class AffineBuilder:
    """Builds an IR :class:`~nn2mip.ir.Graph` from :class:`Lin` values: materialises affine nodes
    and ReLUs, and does the affine algebra the ReLU rewrites need.

    ``approximate``: the checked ``approximate=`` spec (:class:`nn2mip.smooth.Approximate`) that
    lets :meth:`smooth` replace tanh / sigmoid / softplus / SiLU by piecewise-linear
    interpolants; None (the default) refuses them.
    """

    def __init__(self, graph_name: str, approximate=None):
        self.graph = Graph(graph_name)
        self.approximate = approximate

    def max_coefficients(self) -> int:
        """The most coefficients one value may have (a frontend may read its own setting)."""
        return MAX_COEFFICIENTS

    # ------------------------------------------------------------------ IR materialisation
    def materialise(self, v: Lin, hint: str) -> str:
        """An IR node holding the flattened value of ``v`` (reusing an existing node if exact).
        Sparse coefficients become CSR edge matrices (small ones dense)."""
        size = int(v.bias.numel())
        flat = {}
        for n, T in v.terms.items():
            if isinstance(T, SparseT):
                M = sp.csr_array(T.m)
                M.eliminate_zeros()
                if M.nnz:
                    flat[n] = M
            else:
                W = T.reshape(size, T.shape[-1])
                if bool(torch.any(W != 0)):
                    flat[n] = W
        if len(flat) == 1 and not torch.any(v.bias != 0):
            (n, W), = flat.items()
            if W.shape[0] == W.shape[1] and _is_identity(W):
                return n
        if not flat:  # a constant: an affine node with zero weights from the first input
            first = self.graph.inputs[0]
            flat = {first: torch.zeros(size, self.graph.node(first)["size"], dtype=DTYPE)}
        name_ = hint if hint not in self.graph.nx else self.graph.fresh(hint + "_")
        return self.graph.add_affine(name_, {n: _edge(W) for n, W in flat.items()},
                                     v.bias.reshape(size).numpy())

    def identity_of(self, node: str, shape) -> Lin:
        """The value of IR node ``node`` viewed with ``shape``: sparse identity coefficients."""
        size = self.graph.node(node)["size"]
        return Lin({node: SparseT(sp.eye_array(size, format="csr"), tuple(shape))},
                   torch.zeros(tuple(shape), dtype=DTYPE))

    def max_pool(self, v, windows, out_shape, hint: str) -> Lin:
        """``max`` over flat ``windows`` ``(ptr, idx)`` of the flattened ``v``: an IR max node."""
        if not is_lin(v):
            flat = const_float(v).reshape(-1)
            ptr, idx = windows
            return torch.from_numpy(np.maximum.reduceat(flat.numpy()[idx], ptr[:-1])).reshape(tuple(out_shape))
        src = self.materialise(v, hint + "_in")
        name_ = hint if hint not in self.graph.nx else self.graph.fresh(hint + "_")
        node = self.graph.add_max(name_, src, ptr=windows[0], idx=windows[1])
        return self.identity_of(node, out_shape)

    def relu(self, v, hint: str):
        if not is_lin(v):
            return torch.relu(const_float(v))
        pre = self.materialise(v, hint + "_pre")
        act_name = hint if hint not in self.graph.nx else self.graph.fresh(hint + "_")
        act = self.graph.add_activation(act_name, pre, "relu")
        return self.identity_of(act, v.shape)

    def smooth(self, v, kind: str, hint: str, beta: float = 1.0):
        """``kind`` (tanh, sigmoid, softplus, silu) of ``v``: the exact ReLU encoding of its
        piecewise-linear interpolant over each unit's pre-activation bounds, within the
        tolerance of ``self.approximate`` (:mod:`nn2mip.smooth`); refused without one."""
        from nn2mip import smooth

        fn = smooth.function(kind, beta)
        if not is_lin(v):
            return torch.as_tensor(fn.f(const_float(v).numpy()), dtype=DTYPE)
        tol = self.approximate.tolerance(kind) if self.approximate is not None else None
        if tol is None:
            raise Unsupported(smooth.refusal(kind), final=True)
        pre = self.materialise(v, hint + "_pre")
        lo, hi = self.bounds_of(pre)
        bad = ~(np.isfinite(lo) & np.isfinite(hi))
        if bad.any():
            raise Unsupported(f"({kind}) has units {np.flatnonzero(bad)[:10].tolist()} with an infinite pre-activation "
                              "bound: the interpolant needs a finite interval; pass input_bounds=(lo, hi) "
                              "(CLI --input-bounds)", final=True)
        ip = smooth.interpolate(fn, lo, hi, tol)
        g, n = self.graph, lo.size
        weights = {pre: np.diag(ip.slope0)}
        if ip.relus:
            unit = np.concatenate([np.full(j.size, i) for i, j in enumerate(ip.jumps)])
            shifts = np.concatenate([p[1:-1] for p in ip.points])
            S = np.zeros((unit.size, n))
            S[np.arange(unit.size), unit] = 1.0
            h = g.add_affine(g.fresh(hint + "_shift"), {pre: S}, -shifts)
            r = g.add_activation(hint if hint not in g.nx else g.fresh(hint + "_"), h, "relu")
            D = np.zeros((n, unit.size))
            D[unit, np.arange(unit.size)] = np.concatenate(ip.jumps)
            weights[r] = D
        out = g.add_affine(g.fresh(hint + "_pwl"), weights, ip.value0 - ip.slope0 * ip.lo)
        # the interpolant's range (at its breakpoints) is a sound, tight bound on the output
        rlo, rhi = ip.range()
        g.node(out)["lb"] = rlo - 1e-9 * (1 + np.abs(rlo))
        g.node(out)["ub"] = rhi + 1e-9 * (1 + np.abs(rhi))
        g.meta.setdefault("approximations", []).append({
            "node": out, "op": kind if beta == 1.0 else f"{kind}(beta={beta:g})", "units": int(n),
            "tolerance": float(tol), "max_error": ip.max_error, "pieces": ip.pieces, "relus": ip.relus,
            "interval": (float(lo.min()), float(hi.max())) if n else (0.0, 0.0)})
        return self.identity_of(out, v.shape)

    def bounds_of(self, node: str):
        """Sound bounds ``(lo, hi)`` of ``node`` of the graph built so far (interval, then symbolic
        bounds), from the spec's input bounds; every node's bounds are tightened on the way."""
        from nn2mip.passes.interval_bounds import propagate
        from nn2mip.passes.symbolic_bounds import propagate_symbolic

        g = self.graph
        ib = getattr(self.approximate, "input_bounds", None)
        if ib is not None:
            _set_input_bounds(g, ib)
        work = g.copy()
        work.outputs = [node]
        with np.errstate(invalid="ignore"):
            propagate(work)
            if np.isfinite(work.input_bounds()[0]).any() or np.isfinite(work.input_bounds()[1]).any():
                propagate_symbolic(work, want_output_forms=True)
        for n in work.nx.nodes:
            if work.op(n) != "input":
                g.node(n)["lb"], g.node(n)["ub"] = work.node(n)["lb"], work.node(n)["ub"]
        return work.node(node)["lb"].copy(), work.node(node)["ub"].copy()

    # ------------------------------------------------------------------ algebra used by handlers
    def add(self, a, b, alpha=1):
        return joint_linear(aten.add.Tensor, (as_lin(a) if is_lin(b) else a, b), {"alpha": alpha},
                             (0, 1)) if (is_lin(a) or is_lin(b)) else const_float(a) + alpha * const_float(b)

    def scale(self, a, c):
        if not is_lin(a):
            return const_float(a) * const_float(c)
        return multilinear(aten.mul.Tensor, (a, const_float(c)), {})


def _set_input_bounds(graph: Graph, bounds) -> None:
    """``(lo, hi)`` (scalars or one entry per input) on the graph's concatenated input; the shape
    check of :func:`nn2mip.lowering.set_bounds` (not imported: lowering imports the frontends)."""
    from nn2mip.errors import ShapeError

    n = graph.input_size
    try:
        lo, hi = bounds
        lo = np.broadcast_to(np.asarray(lo, float), (n,))
        hi = np.broadcast_to(np.asarray(hi, float), (n,))
    except (TypeError, ValueError):
        raise ShapeError(f"input_bounds must be a pair (lo, hi) of scalars or arrays of length {n} (the "
                         "model's concatenated input)") from None
    graph.set_input_bounds(lo, hi)
def _is_identity(W) -> bool:
    if sp.issparse(W):
        W = sp.csr_array(W)
        n = W.shape[0]
        return (W.nnz == n and np.array_equal(W.indptr, np.arange(n + 1))
                and np.array_equal(W.indices, np.arange(n)) and np.all(W.data == 1.0))
    return torch.equal(W, torch.eye(W.shape[0], dtype=DTYPE))


def _edge(W):
    """An IR edge matrix from coefficients: CSR for sparse ones past :data:`SPARSE_EDGE_MIN` entries."""
    if sp.issparse(W):
        return W if W.shape[0] * W.shape[1] > SPARSE_EDGE_MIN else W.toarray()
    return W.numpy()


# ---------------------------------------------------------------------------- convolution and pooling
def _samples(v, spatial_dims: int, what: str):
    """``(N, sample shape, batched)`` of a value ``(N, C, *spatial)`` or ``(C, *spatial)``."""
    shape = tuple(v.shape)
    if len(shape) == spatial_dims + 2:
        return shape[0], shape[1:], True
    if len(shape) == spatial_dims + 1:
        return 1, shape, False
    raise Unsupported(f"{what} expects a tensor of rank {spatial_dims + 1} or {spatial_dims + 2}, got shape {shape}")


def _per_sample(v, A, sample_out, n: int, batched: bool):
    out_shape = ((n,) if batched else ()) + tuple(sample_out)
    return apply_matrix(as_lin(v), _conv.batched(A, n), out_shape)


def convolve(x, weight, bias=None, stride=1, pad_lo=0, pad_hi=None, dilation=1, groups: int = 1):
    """A convolution of ``x`` ``(N, C, *spatial)`` with constant ``weight`` (and ``bias``): a sparse
    affine value (:func:`nn2mip.frontends.conv.conv_matrix`)."""
    if is_lin(weight) or is_lin(bias):
        raise Unsupported("has an input-dependent kernel or bias; only the convolved tensor may depend on the inputs")
    w = const_float(weight)
    d = w.ndim - 2
    n, sample, batched = _samples(x, d, "a convolution")
    try:
        A, out = _conv.conv_matrix(sample, w.numpy(), stride, pad_lo, pad_hi, dilation, int(groups))
    except ValueError as exc:
        raise Unsupported(f"has inconsistent convolution parameters ({exc})") from None
    y = _per_sample(x, A, out, n, batched)
    if bias is not None:
        b = const_float(bias).reshape((-1,) + (1,) * d)
        y = Lin(y.terms, y.bias + b)
    return y


def pool_average(x, kernel, stride=None, pad_lo=0, pad_hi=None, ceil_mode=False, count_include_pad=True,
                 divisor_override=None, dilation=1, spatial_dims=None):
    """Average pooling of ``x`` ``(N, C, *spatial)``: a sparse affine value."""
    d = spatial_dims or (1 if np.ndim(kernel) == 0 else len(kernel))
    n, sample, batched = _samples(x, d, "average pooling")
    A, out = _conv.avg_pool_matrix(sample, kernel, stride, pad_lo, pad_hi, bool(ceil_mode), bool(count_include_pad),
                                   divisor_override, dilation)
    return _per_sample(x, A, out, n, batched)


def pool_adaptive(x, output_size, spatial_dims: int):
    """Adaptive average pooling of ``x`` ``(N, C, *spatial)`` to ``output_size``: a sparse affine value."""
    n, sample, batched = _samples(x, spatial_dims, "adaptive average pooling")
    A, out = _conv.adaptive_avg_pool_matrix(sample, output_size)
    return _per_sample(x, A, out, n, batched)


def pool_max(ctx: "AffineBuilder", x, kernel, stride=None, pad_lo=0, pad_hi=None, dilation=1, ceil_mode=False,
             hint: str = "maxpool", spatial_dims=None):
    """Max pooling of ``x`` ``(N, C, *spatial)``: an IR ``max`` node (exact, one binary per
    undominated window element once emitted)."""
    d = spatial_dims or (1 if np.ndim(kernel) == 0 else len(kernel))
    n, sample, batched = _samples(x, d, "max pooling")
    try:
        ptr, idx, out = _conv.pool_windows(sample, kernel, stride, pad_lo, pad_hi, dilation, bool(ceil_mode))
    except ValueError as exc:
        raise Unsupported(f"has max-pooling parameters that cannot be lowered ({exc})") from None
    per = int(np.prod(sample))
    if n > 1:  # the same windows in every sample, offset by the sample size
        lens = np.diff(ptr)
        idx = np.concatenate([idx + b * per for b in range(n)])
        ptr = np.concatenate([[0], np.cumsum(np.tile(lens, n))]).astype(np.int64)
    out_shape = ((n,) if batched else ()) + tuple(out)
    return ctx.max_pool(x, (ptr, idx), out_shape, hint)


def pad_constant(x, pad_lo, pad_hi, value=0.0):
    """``x`` padded with the constant ``value``: ``pad_lo[i]`` / ``pad_hi[i]`` entries before /
    after dimension ``i`` (negative: cropping). Sparse coefficients (the padding has none)."""
    v = as_lin(x)
    shape = tuple(v.shape)
    if len(pad_lo) != len(shape) or len(pad_hi) != len(shape):
        raise Unsupported(f"pads {len(pad_lo)} dimensions of a rank-{len(shape)} tensor")
    pads = []  # torch.nn.functional.pad order: last dimension first
    for lo, hi in zip(reversed(pad_lo), reversed(pad_hi)):
        pads += [int(lo), int(hi)]
    bias = torch.nn.functional.pad(v.bias, pads, value=float(value))
    n_in = int(v.bias.numel())
    idx = torch.nn.functional.pad(torch.arange(1, n_in + 1, dtype=DTYPE).reshape(shape), pads, value=0.0)
    S = _index_rows(idx, n_in)
    return Lin({n: SparseT(S @ term_csr(T), bias.shape) for n, T in v.terms.items()}, bias)


# ---------------------------------------------------------------------------- exact ReLU rewrites
def clamp(ctx: AffineBuilder, x, lo, hi, hint: str):
    """``clamp(x, lo, hi) = lo + relu(x - lo) - relu(x - hi)`` (``lo <= hi``); one side if the other is None."""
    if lo is not None and hi is not None:
        if bool(torch.any(const_float(lo) > const_float(hi))):
            raise Unsupported("clamps with min > max")
    if is_lin(lo) or is_lin(hi):
        raise Unsupported("clamps to variable limits; use an element-wise maximum/minimum (torch.maximum, ONNX Max)")
    if lo is None and hi is None:
        return x
    if hi is None:
        return ctx.add(ctx.relu(ctx.add(x, lo, alpha=-1), hint), lo)
    if lo is None:
        return ctx.add(hi, ctx.relu(ctx.add(hi, x, alpha=-1), hint), alpha=-1)
    r1 = ctx.relu(ctx.add(x, lo, alpha=-1), hint + "_lo")
    r2 = ctx.relu(ctx.add(x, hi, alpha=-1), hint + "_hi")
    return ctx.add(ctx.add(r1, r2, alpha=-1), lo)


def leaky_relu(ctx: AffineBuilder, x, slope, hint: str):
    """``leaky(x) = s*x + (1 - s)*relu(x)``, exact for any constant slope ``s`` (a scalar, or a
    tensor broadcasting against ``x``: PReLU)."""
    if is_lin(slope):
        raise Unsupported("has a variable slope")
    s = const_float(slope)
    return ctx.add(ctx.scale(x, s), ctx.scale(ctx.relu(x, hint), 1 - s))


def absolute(ctx: AffineBuilder, x, hint: str):
    """``|x| = 2 relu(x) - x``."""
    return ctx.add(ctx.scale(ctx.relu(x, hint), 2.0), x, alpha=-1)


def maximum(ctx: AffineBuilder, a, b, hint: str):
    """``max(a, b) = b + relu(a - b)`` (broadcasting)."""
    return ctx.add(b, ctx.relu(ctx.add(a, b, alpha=-1), hint))


def minimum(ctx: AffineBuilder, a, b, hint: str):
    """``min(a, b) = a - relu(a - b)`` (broadcasting)."""
    return ctx.add(a, ctx.relu(ctx.add(a, b, alpha=-1), hint), alpha=-1)
