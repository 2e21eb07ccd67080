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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from nn2mip.ir import Graph

aten = torch.ops.aten
DTYPE = torch.float64
#: values are tracked with dense coefficient tensors; beyond this many numbers per value
#: (8 bytes each) lowering stops with an error instead of exhausting memory
MAX_COEFFICIENTS = 50_000_000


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
    nodes = []
    for s in lin_slots:
        nodes += [n for n in s[2].terms if n not in nodes]

    def build(values):  # values: replacement per slot, in order
        out = [list(a) if isinstance(a, (list, tuple)) else a for a in args]
        for (p, j, _), val in zip(slots, values):
            if j is None:
                out[p] = val
            else:
                out[p][j] = val
        return out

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
        """An IR node holding the flattened value of ``v`` (reusing an existing node if exact)."""
        size = int(v.bias.numel())
        flat = {n: T.reshape(size, T.shape[-1]) for n, T in v.terms.items()}
        flat = {n: W for n, W in flat.items() if bool(torch.any(W != 0))}
        if len(flat) == 1 and not torch.any(v.bias != 0):
            (n, W), = flat.items()
            if W.shape[0] == W.shape[1] and torch.equal(W, torch.eye(size, dtype=DTYPE)):
                return n
        if not flat:  # a constant: an affine node with zero weights from the first input
            first = self.graph.inputs[0]
            flat = {first: torch.zeros(size, self.graph.node(first)["size"], dtype=DTYPE)}
        name_ = hint if hint not in self.graph.nx else self.graph.fresh(hint + "_")
        return self.graph.add_affine(name_, {n: W.numpy() for n, W in flat.items()},
                                     v.bias.reshape(size).numpy())

    def identity_of(self, node: str, shape) -> Lin:
        size = self.graph.node(node)["size"]
        limit = self.max_coefficients()
        if size * size > limit:
            raise Unsupported(f"creates a tensor of {size} units: its dense coefficients ({size}x{size}) "
                               f"exceed the frontend's limit of {limit:.0e} numbers", final=True)
        return Lin({node: torch.eye(size, dtype=DTYPE).reshape(tuple(shape) + (size,))},
                   torch.zeros(tuple(shape), dtype=DTYPE))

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
