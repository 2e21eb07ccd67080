"""Frontend for ``torch.export`` programs: arbitrary feed-forward torch code -> IR.

Export a model with ``ep = torch.export.export(model.eval(), (example,))`` (several
inputs: ``(state, action)``), then ``nn2mip.lower(ep, input_bounds=...)``.

How it works: the program's ATen graph is walked in order and every value is tracked
either as a *constant* tensor (parameters, buffers, literals, and anything computed
from them alone: folded by running the op itself) or as an *affine expression*
``value = sum_n T_n @ x_n + bias`` over IR nodes ``x_n`` (:class:`Lin`). Linear ops
(matmul by a constant, reshapes, slices, cat, sums, masks, ...) transform the
coefficient tensors exactly, by running the very same ATen op on them under
``torch.vmap``; so chains of linear ops compose without creating IR nodes. An IR
``affine`` node is materialised only in front of a ReLU and at the outputs.

Piecewise-linear ops that are exact compositions of ReLUs are lowered through ReLUs
(``clamp(x, a, b) = a + relu(x - a) - relu(x - b)``, ``leaky_relu``, ``abs``,
``hardtanh``, ``relu6``, ``maximum``/``minimum``). Convolutions (1-3 d, stride, padding,
dilation, groups), average pooling, adaptive average pooling and constant padding are affine
with sparse coefficients (:mod:`nn2mip.frontends.conv`); max pooling becomes an IR ``max``
node. Anything else that is nonlinear in a variable (tanh, sigmoid, a product of two variable
tensors, ...) raises
:class:`~nn2mip.errors.UnsupportedModelError` naming the op, the node, its source line
and the supported ops: nothing is ever approximated silently. Only when asked,
``lower(..., approximate={"tanh": tol, ...})`` lowers tanh, sigmoid, softplus and silu (also
written ``x * sigmoid(x)``) as piecewise-linear interpolants within ``tol``
(:meth:`~nn2mip.frontends.affine.AffineBuilder.smooth`, :mod:`nn2mip.smooth`).

Inputs: each user input of the program becomes one IR input node of the flattened
example shape (so a batch dimension of size 1 disappears), in the program's argument
order; the IR input vector is their concatenation. Outputs: the flattened user
outputs, in order. Shapes must be static (no dynamic dimensions).
"""

from __future__ import annotations

import operator
from pathlib import Path

import numpy as np
import torch

from nn2mip.errors import UnsupportedModelError
from nn2mip.frontends import affine
from nn2mip.frontends.affine import DTYPE, MAX_COEFFICIENTS, AffineBuilder, Lin, aten
from nn2mip.frontends.affine import Unsupported as _Unsupported
from nn2mip.frontends.affine import as_lin as _as_lin
from nn2mip.frontends.affine import const_float as _const_float
from nn2mip.frontends.affine import is_lin as _is_lin
from nn2mip.frontends.affine import joint_linear as _joint_linear
from nn2mip.frontends.affine import multilinear as _multilinear
from nn2mip.ir import Graph

name = "torch_export"


def accepts(model) -> bool:
    """True for a ``torch.export.ExportedProgram``."""
    return isinstance(model, torch.export.ExportedProgram)



# ---------------------------------------------------------------------------- lowering context
class _Lowering(AffineBuilder):
    def __init__(self, ep, graph_name: str, approximate=None):
        super().__init__(graph_name, approximate)
        self.ep = ep
        self.env: dict = {}

    def max_coefficients(self) -> int:
        return MAX_COEFFICIENTS  # this module's, which tests lower


    # ------------------------------------------------------------------ walking the graph
    def constant_for(self, ph_name: str):
        sig = self.ep.graph_signature
        for table, store in ((sig.inputs_to_parameters, self.ep.state_dict),
                             (sig.inputs_to_buffers, None),
                             (sig.inputs_to_lifted_tensor_constants, self.ep.constants)):
            if ph_name in table:
                key = table[ph_name]
                if store is None:  # buffers: persistent ones in state_dict, others in constants
                    store = self.ep.state_dict if key in self.ep.state_dict else self.ep.constants
                t = store[key]
                if not isinstance(t, torch.Tensor):
                    return t
                # a copy: folding in-place ops on constants must never touch the program's weights
                return t.detach().to(DTYPE if t.is_floating_point() else t.dtype, copy=True)
        return None

    def run(self):
        """Walk the program's graph in order and build the IR."""
        for node in self.ep.graph.nodes:
            try:
                self.visit(node)
            except _Unsupported as exc:
                err = UnsupportedModelError(_message(node, str(exc)))
                err.final = exc.final
                raise err from None
            except UnsupportedModelError:
                raise
            except Exception as exc:  # an op we route but whose arguments we did not foresee
                text = str(exc).strip()
                raise UnsupportedModelError(_message(
                    node, f"could not be lowered ({type(exc).__name__}: {text.splitlines()[0] if text else ''})")
                ) from exc
        return self.graph

    def visit(self, node) -> None:
        if node.op == "placeholder":
            if node.name in set(self.ep.graph_signature.user_inputs):
                self.env[node.name] = self.add_input(node)
            else:
                c = self.constant_for(node.name)
                if c is None:
                    raise UnsupportedModelError(
                        f"program input {node.name!r} is neither a user input nor a parameter, "
                        "buffer or tensor constant (custom objects / tokens are not supported)")
                self.env[node.name] = c
        elif node.op == "get_attr":
            t = getattr(self.ep.graph_module, node.target)
            if isinstance(t, torch.Tensor):
                t = t.detach().to(DTYPE if t.is_floating_point() else t.dtype, copy=True)
            self.env[node.name] = t
        elif node.op == "call_function":
            self.env[node.name] = self.call(node)
        elif node.op == "output":
            self.set_outputs(node)
        else:
            raise _Unsupported(f"has node kind {node.op!r}, which is not supported", final=True)

    def add_input(self, node) -> Lin:
        val = node.meta.get("val")
        if not isinstance(val, torch.Tensor):
            raise UnsupportedModelError(f"user input {node.name!r} is not a tensor ({type(val).__name__}); "
                                        "only tensor inputs become IR inputs")
        try:
            if any(isinstance(s, torch.SymInt) for s in val.shape):
                raise TypeError("symbolic dimension")
            shape = tuple(int(s) for s in val.shape)
        except (TypeError, ValueError):
            raise UnsupportedModelError(
                f"user input {node.name!r} has a dynamic shape {tuple(val.shape)}; export with static "
                "shapes (no dynamic_shapes=), e.g. a batch of one") from None
        if not val.is_floating_point():
            raise UnsupportedModelError(f"user input {node.name!r} has dtype {val.dtype}; only floating "
                                        "point inputs can be decision variables")
        size = int(np.prod(shape)) if shape else 1
        n = self.graph.add_input(node.name, size)
        self.meta("input_shapes")[n] = shape
        return self.identity_of(n, shape)

    def meta(self, key: str) -> dict:
        meta = getattr(self.graph, "meta", None)
        if meta is None:  # an older Graph without meta: keep the facts on the side
            meta = self.graph.meta = {}
        meta.setdefault("frontend", name)
        return meta.setdefault(key, {})

    def set_outputs(self, node):
        outs = list(torch.utils._pytree.tree_leaves(node.args[0]))
        specs = self.ep.graph_signature.output_specs
        names = []
        for spec, o in zip(specs, outs):
            kind = getattr(spec.kind, "name", str(spec.kind))
            if kind != "USER_OUTPUT":
                target = getattr(spec, "target", None)
                raise UnsupportedModelError(
                    f"the program has a {kind} output ({target}): it mutates state, e.g. a BatchNorm in "
                    "training mode; call model.eval() before torch.export.export")
            v = self.env[o.name] if hasattr(o, "name") else o
            if isinstance(v, tuple):
                raise UnsupportedModelError(f"output {o} is a tuple; return tensors")
            names.append(self.materialise(_as_lin(v), f"out_{o.name}" if hasattr(o, "name") else "out"))
            self.meta("output_shapes")[names[-1]] = _as_lin(v).shape
        if not names:
            raise UnsupportedModelError("the exported program has no tensor outputs")
        self.graph.set_outputs(names)

    def call(self, node):
        args = torch.utils._pytree.tree_map(self._lookup, node.args)
        kwargs = torch.utils._pytree.tree_map(self._lookup, dict(node.kwargs))
        target = node.target
        if target is operator.getitem:
            seq, idx = args
            return seq[idx]
        packet = getattr(target, "overloadpacket", None)
        pending = [a for a in args if isinstance(a, _SigmoidOf)]
        if pending:  # x * sigmoid(x), SiLU written out (_h_sigmoid made sure this is the only use)
            return self.smooth(pending[0].x, "silu", node.name)
        flat = torch.utils._pytree.tree_leaves((args, kwargs), is_leaf=_is_lin)
        if packet in _NONDETERMINISTIC:
            raise _Unsupported("draws random numbers; export the model in eval mode")
        if not any(_is_lin(x) for x in flat):
            return _fold(target, args, kwargs)
        # constants meeting a variable: float64 like the coefficients (mm refuses mixed dtypes)
        args, kwargs = torch.utils._pytree.tree_map(_to64, (args, kwargs))
        args = _clip_slice_bounds(packet, args)
        schema = getattr(target, "_schema", None)
        if schema is not None and schema.is_mutable:
            # in-place ops alias other values; the decomposed (functional) program has none
            raise _Unsupported("mutates a tensor in place")
        handler = _HANDLERS.get(packet)
        if handler is None:
            if packet in _NONLINEAR:
                raise _Unsupported("is nonlinear and not piecewise-linear through ReLUs", final=True)
            if packet in _CONVOLUTIONS:
                raise _Unsupported("is a transposed convolution, which this frontend does not lower; "
                                   "use conv1d/conv2d/conv3d (or nn.Linear layers on flattened vectors)",
                                   final=True)
            raise _Unsupported("is not supported")
        out = handler(self, node, target, args, kwargs)
        _check_shape(node, out)
        return out

    def _lookup(self, a):
        if isinstance(a, torch.fx.Node):
            return self.env[a.name]
        return a


_SLICE_ARGS = {}  # op packet -> (index of the tensor whose dim is sliced, index of dim); start/end follow


def _clip_slice_bounds(packet, args):
    """``x[:, 2:]`` exports with end = 2**63 - 1, which overflows under vmap: clip to the dim size."""
    spec = _SLICE_ARGS.get(packet)
    if spec is None:
        return args
    t_idx, d_idx = spec
    args = list(args)
    t = args[t_idx]
    dim = args[d_idx] if len(args) > d_idx else 0
    size = t.shape[dim]
    for k in (d_idx + 1, d_idx + 2):  # start, end
        if len(args) > k and isinstance(args[k], int):
            args[k] = max(-size, min(size, args[k]))
    return tuple(args)


def _to64(t):
    return t.to(DTYPE) if isinstance(t, torch.Tensor) and t.is_floating_point() else t


def _fold(target, args, kwargs):
    """Constant folding: run the op on constants."""
    out = target(*args, **kwargs)
    return out


def _check_shape(node, out):
    if isinstance(out, Lin) and sum(T.numel() for T in out.terms.values()) > MAX_COEFFICIENTS:
        raise _Unsupported(f"yields a value whose dense coefficients exceed the frontend's limit of "
                           f"{MAX_COEFFICIENTS:.0e} numbers (shape {out.shape})", final=True)
    val = node.meta.get("val")
    if isinstance(out, Lin) and isinstance(val, torch.Tensor):
        if tuple(out.shape) != tuple(int(s) for s in val.shape):
            raise _Unsupported(f"produced shape {out.shape}, torch says {tuple(val.shape)} (frontend bug)")


# ---------------------------------------------------------------------------- handlers
def _h_linear_any(ctx, node, target, args, kwargs):
    return _multilinear(target, args, kwargs)


def _h_linear_first(ctx, node, target, args, kwargs):
    return _multilinear(target, args, kwargs, linear_in={0})


def _h_dropout(ctx, node, target, args, kwargs):
    train = args[2] if len(args) > 2 else kwargs.get("train", False)
    if train:
        raise _Unsupported("is dropout in training mode; call model.eval() before torch.export.export")
    return args[0]


def _h_to(ctx, node, target, args, kwargs):
    val = node.meta.get("val")
    if isinstance(val, torch.Tensor) and not val.is_floating_point():
        raise _Unsupported(f"casts a variable tensor to {val.dtype} (rounding is nonlinear)")
    return args[0]


def _h_div(ctx, node, target, args, kwargs):
    if kwargs.get("rounding_mode") is not None:
        raise _Unsupported(f"divides with rounding_mode={kwargs['rounding_mode']!r} (nonlinear)")
    return _multilinear(target, args, kwargs, linear_in={0})


def _joint(summands):
    def h(ctx, node, target, args, kwargs):
        return _joint_linear(target, args, kwargs, summands)
    return h


def _h_linear(ctx, node, target, args, kwargs):
    x, W = args[0], args[1]
    b = args[2] if len(args) > 2 else kwargs.get("bias")
    if _is_lin(W) or _is_lin(b):
        raise _Unsupported("has variable weights; only the input of a linear layer may depend on the inputs")
    y = _multilinear(aten.linear.default, (x, W), {})
    return y if b is None else ctx.add(y, b)


def _h_addmm(ctx, node, target, args, kwargs):
    b, m1, m2 = args[:3]
    beta, alpha = kwargs.get("beta", 1), kwargs.get("alpha", 1)
    packet = target.overloadpacket
    mm = {aten.addmm: aten.mm.default, aten.addmv: aten.mv.default, aten.baddbmm: aten.bmm.default}[packet]
    prod = _multilinear(mm, (m1, m2), {}) if (_is_lin(m1) or _is_lin(m2)) else mm(m1, m2)
    return ctx.add(ctx.scale(b, beta), ctx.scale(prod, alpha))


def _h_relu(ctx, node, target, args, kwargs):
    # Later uses of the pre-activation keep their own affine expression (not a reference to
    # the materialised pre-activation node): measured on gated SparseMLPs, referencing it
    # kept masked ReLU units alive through the passes (33 vs 21 binaries).
    return ctx.relu(args[0], node.name)


class _SigmoidOf:
    """``sigmoid(x)`` whose every use is ``x * sigmoid(x)``: lowered there as SiLU."""

    def __init__(self, x):
        self.x = x


def _is_silu_mul(user, sig, src) -> bool:
    return (user.op == "call_function" and getattr(user.target, "overloadpacket", None) is aten.mul
            and len(user.args) == 2 and set(user.args) == {sig, src} and not user.kwargs)


def _h_sigmoid(ctx, node, target, args, kwargs):
    src = node.args[0]
    users = list(node.users)
    if users and isinstance(src, torch.fx.Node) and all(_is_silu_mul(u, node, src) for u in users):
        return _SigmoidOf(args[0])
    return ctx.smooth(args[0], "sigmoid", node.name)


def _h_tanh(ctx, node, target, args, kwargs):
    return ctx.smooth(args[0], "tanh", node.name)


def _h_silu(ctx, node, target, args, kwargs):
    return ctx.smooth(args[0], "silu", node.name)


def _h_softplus(ctx, node, target, args, kwargs):
    beta = args[1] if len(args) > 1 else kwargs.get("beta", 1.0)
    # torch is linear where beta * x > threshold (default 20): within 2e-9 of softplus, far below any tolerance
    return ctx.smooth(args[0], "softplus", node.name, beta=float(beta))


def _clamp(ctx, node, x, lo, hi):
    return affine.clamp(ctx, x, lo, hi, node.name)


def _h_clamp(ctx, node, target, args, kwargs):
    lo = args[1] if len(args) > 1 else kwargs.get("min")
    hi = args[2] if len(args) > 2 else kwargs.get("max")
    return _clamp(ctx, node, args[0], lo, hi)


def _h_clamp_min(ctx, node, target, args, kwargs):
    return _clamp(ctx, node, args[0], args[1], None)


def _h_clamp_max(ctx, node, target, args, kwargs):
    return _clamp(ctx, node, args[0], None, args[1])


def _h_hardtanh(ctx, node, target, args, kwargs):
    lo = args[1] if len(args) > 1 else kwargs.get("min_val", -1.0)
    hi = args[2] if len(args) > 2 else kwargs.get("max_val", 1.0)
    return _clamp(ctx, node, args[0], lo, hi)


def _h_relu6(ctx, node, target, args, kwargs):
    return _clamp(ctx, node, args[0], 0.0, 6.0)


def _h_leaky_relu(ctx, node, target, args, kwargs):
    slope = args[1] if len(args) > 1 else kwargs.get("negative_slope", 0.01)
    return affine.leaky_relu(ctx, args[0], slope, node.name)


def _h_abs(ctx, node, target, args, kwargs):
    return affine.absolute(ctx, args[0], node.name)


def _h_maximum(ctx, node, target, args, kwargs):
    return affine.maximum(ctx, args[0], args[1], node.name)


def _h_minimum(ctx, node, target, args, kwargs):
    return affine.minimum(ctx, args[0], args[1], node.name)


def _h_batch_norm(ctx, node, target, args, kwargs):
    packet = target.overloadpacket
    if packet is aten.batch_norm:
        x, w, b, mean, var, training, _momentum, eps = args[:8]
        if training:
            raise _Unsupported("is batch norm in training mode; call model.eval() before torch.export.export")
    else:  # _native_batch_norm_legit_no_training(x, w, b, mean, var, momentum, eps)
        x, w, b, mean, var, _momentum, eps = args[:7]
    if any(_is_lin(t) for t in (w, b, mean, var)):
        raise _Unsupported("has variable statistics")
    inv = 1.0 / torch.sqrt(_const_float(var) + eps)
    scale = inv if w is None else inv * _const_float(w)
    shift = -_const_float(mean) * scale + (0.0 if b is None else _const_float(b))
    extra = (1,) * (len(x.shape) - 2)
    y = ctx.add(ctx.scale(x, scale.reshape((-1,) + extra)), shift.reshape((-1,) + extra))
    if packet is aten.batch_norm:
        return y
    return (y, torch.zeros(0, dtype=DTYPE), torch.zeros(0, dtype=DTYPE))


def _spatial(weight_or_kernel) -> int:
    return int(weight_or_kernel.ndim) - 2 if isinstance(weight_or_kernel, torch.Tensor) else len(weight_or_kernel)


def _h_conv(ctx, node, target, args, kwargs):
    """``conv{1,2,3}d(x, w, b, stride, padding, dilation, groups)`` and ``convolution(x, w, b, stride,
    padding, dilation, transposed, output_padding, groups)``: sparse affine."""
    names = ("input", "weight", "bias", "stride", "padding", "dilation", "transposed", "output_padding", "groups") \
        if target.overloadpacket in (aten.convolution, aten._convolution) else \
        ("input", "weight", "bias", "stride", "padding", "dilation", "groups")
    a = dict(zip(names, args))
    a.update(kwargs)
    if a.get("transposed"):
        raise _Unsupported("is a transposed convolution, which this frontend does not lower", final=True)
    x, w = a["input"], a["weight"]
    if _is_lin(w):
        raise _Unsupported("has an input-dependent kernel; only the convolved tensor may depend on the inputs")
    d = _spatial(w)
    stride, dilation = a.get("stride", 1), a.get("dilation", 1)
    padding = a.get("padding", 0)
    lo = hi = padding
    if isinstance(padding, str):  # conv2d(..., padding="same" | "valid")
        if padding == "valid":
            lo = hi = 0
        else:
            k = list(w.shape[2:])
            dil = [int(dilation)] * d if isinstance(dilation, int) else list(dilation)
            if len(dil) == 1:
                dil = dil * d
            total = [dil[i] * (k[i] - 1) for i in range(d)]
            lo, hi = [t // 2 for t in total], [t - t // 2 for t in total]
    return affine.convolve(x, w, a.get("bias"), stride, lo, hi, dilation, int(a.get("groups", 1) or 1))


def _h_avg_pool(ctx, node, target, args, kwargs):
    names = ("input", "kernel_size", "stride", "padding", "ceil_mode", "count_include_pad", "divisor_override")
    a = dict(zip(names, args))
    a.update(kwargs)
    k = a["kernel_size"]
    return affine.pool_average(a["input"], k, a.get("stride") or None, a.get("padding", 0), None,
                               a.get("ceil_mode", False), a.get("count_include_pad", True),
                               a.get("divisor_override"), 1, spatial_dims=len(k) if not isinstance(k, int) else None)


def _h_adaptive_avg_pool(ctx, node, target, args, kwargs):
    x, size = args[0], args[1] if len(args) > 1 else kwargs["output_size"]
    size = [size] if isinstance(size, int) else list(size)
    return affine.pool_adaptive(x, size, len(size))


def _h_max_pool(ctx, node, target, args, kwargs):
    names = ("input", "kernel_size", "stride", "padding", "dilation", "ceil_mode")
    a = dict(zip(names, args))
    a.update(kwargs)
    k = a["kernel_size"]
    out = affine.pool_max(ctx, a["input"], k, a.get("stride") or None, a.get("padding", 0), None,
                          a.get("dilation", 1), a.get("ceil_mode", False), hint=node.name,
                          spatial_dims=len(k) if not isinstance(k, int) else None)
    if "with_indices" in str(target.overloadpacket):
        return (out, torch.zeros(0, dtype=torch.long))  # the indices: nothing reads them in a lowered model
    return out


def _h_constant_pad(ctx, node, target, args, kwargs):
    x, pad = args[0], list(args[1])
    value = args[2] if len(args) > 2 else kwargs.get("value", 0.0)
    if _is_lin(value):
        raise _Unsupported("pads with an input-dependent value")
    rank = len(x.shape)
    lo, hi = [0] * rank, [0] * rank
    for i in range(len(pad) // 2):  # torch order: the last dimension first
        lo[rank - 1 - i], hi[rank - 1 - i] = int(pad[2 * i]), int(pad[2 * i + 1])
    return affine.pad_constant(x, lo, hi, float(value))


def _copy(args):
    """Functional ``copy(dst, src)``: ``src`` broadcast to ``dst``'s shape; ``dst``'s values do not matter."""
    dst, src = args[0], args[1]
    shape = list(dst.shape)
    if not _is_lin(src):
        return torch.broadcast_to(_const_float(src), shape).clone()
    return _multilinear(aten.expand.default, (src, shape), {})


def _h_shape_ref(ctx, node, target, args, kwargs):
    """``expand_as(x, other)`` and friends: ``other`` only gives a shape, its values do not matter."""
    args = list(args)
    if _is_lin(args[1]):
        args[1] = torch.zeros(args[1].shape, dtype=DTYPE)
    if not _is_lin(args[0]):
        return target(*args, **kwargs)
    return _multilinear(target, args, kwargs, linear_in={0})


def _h_like(ctx, node, target, args, kwargs):
    """``zeros_like`` and friends: the values do not depend on the input's values."""
    a = list(args)
    a[0] = torch.zeros(args[0].shape, dtype=DTYPE)
    return target(*a, **kwargs)


def _ops(*names):
    out = []
    for n in names:
        p = getattr(aten, n, None)
        if p is not None:
            out.append(p)
    return out


_HANDLERS = {}
for _p in _ops("view", "reshape", "_unsafe_view", "flatten", "unflatten", "unsqueeze", "squeeze", "permute",
               "transpose", "t", "numpy_T", "slice", "select", "narrow", "expand", "clone",
               "contiguous", "alias", "detach", "lift_fresh_copy", "view_copy", "permute_copy", "expand_copy",
               "t_copy", "transpose_copy", "unsqueeze_copy", "squeeze_copy", "slice_copy", "select_copy",
               "alias_copy", "sum", "mean", "flip", "roll", "repeat", "tile", "index_select", "split",
               "split_with_sizes", "unbind", "chunk", "tensor_split", "movedim", "swapaxes", "swapdims",
               "diagonal", "trace", "neg", "positive", "mul", "mm", "bmm", "matmul", "mv", "dot", "vdot",
               "einsum", "tensordot", "outer", "kron", "cumsum", "conj", "resolve_conj", "resolve_neg"):
    _HANDLERS[_p] = _h_linear_any
for _p in _ops("index", "gather", "take_along_dim", "take", "repeat_interleave"):
    _HANDLERS[_p] = _h_linear_first  # linear in the tensor, the indices must be constant
for _p in _ops("add", "sub", "rsub"):
    _HANDLERS[_p] = _joint((0, 1))
for _p in _ops("cat", "concat", "concatenate", "stack", "hstack", "vstack"):
    _HANDLERS[_p] = _joint((0,))
for _p in _ops("where"):
    _HANDLERS[_p] = _joint((1, 2))
for _p in _ops("masked_fill"):
    _HANDLERS[_p] = _joint((0, 2))
for _p in _ops("slice_scatter", "select_scatter", "diagonal_scatter", "index_add", "index_copy"):
    _HANDLERS[_p] = _joint((0, 1) if _p not in (aten.index_add, aten.index_copy) else (0, 3))
_HANDLERS.update({
    aten.div: _h_div, aten.true_divide: _h_div, aten.dropout: _h_dropout, aten.feature_dropout: _h_dropout,
    aten.alpha_dropout: _h_dropout, aten._to_copy: _h_to, aten.to: _h_to, aten.type_as: _h_to,
    aten.linear: _h_linear, aten.addmm: _h_addmm, aten.addmv: _h_addmm, aten.baddbmm: _h_addmm,
    aten.relu: _h_relu, aten.clamp: _h_clamp, aten.copy: lambda ctx, node, target, args, kwargs: _copy(args), aten.clip: _h_clamp,
    aten.clamp_min: _h_clamp_min, aten.clamp_max: _h_clamp_max, aten.hardtanh: _h_hardtanh,
    aten.relu6: _h_relu6, aten.leaky_relu: _h_leaky_relu, aten.abs: _h_abs, aten.maximum: _h_maximum,
    aten.minimum: _h_minimum, aten.fmax: _h_maximum, aten.fmin: _h_minimum,
    aten.batch_norm: _h_batch_norm, aten._native_batch_norm_legit_no_training: _h_batch_norm,
})
# smooth activations: refused unless lower(..., approximate=) asks for their interpolants (nn2mip.smooth)
_SMOOTH = {aten.tanh: _h_tanh, aten.sigmoid: _h_sigmoid, aten.silu: _h_silu, aten.softplus: _h_softplus}
_HANDLERS.update(_SMOOTH)
for _p in _ops("conv1d", "conv2d", "conv3d", "convolution", "_convolution"):
    _HANDLERS[_p] = _h_conv
for _p in _ops("avg_pool1d", "avg_pool2d", "avg_pool3d"):
    _HANDLERS[_p] = _h_avg_pool
for _p in _ops("adaptive_avg_pool1d", "adaptive_avg_pool2d", "adaptive_avg_pool3d", "_adaptive_avg_pool2d",
               "_adaptive_avg_pool3d"):
    _HANDLERS[_p] = _h_adaptive_avg_pool
for _p in _ops("max_pool1d", "max_pool2d", "max_pool3d", "max_pool1d_with_indices", "max_pool2d_with_indices",
               "max_pool3d_with_indices"):
    _HANDLERS[_p] = _h_max_pool
for _p in _ops("constant_pad_nd"):
    _HANDLERS[_p] = _h_constant_pad
for _p in _ops("zeros_like", "ones_like", "full_like", "empty_like", "new_zeros", "new_ones", "new_full",
               "new_empty", "sym_size", "sym_numel", "sym_stride", "size"):
    _HANDLERS[_p] = _h_like if _p not in _ops("sym_size", "sym_numel", "sym_stride", "size") else \
        (lambda ctx, node, target, args, kwargs: target(torch.zeros(args[0].shape), *args[1:], **kwargs))
for _p in _ops("expand_as", "view_as", "reshape_as"):
    _HANDLERS[_p] = _h_shape_ref
for _p in _ops("_assert_tensor_metadata", "_assert_async", "_functional_assert_async"):
    _HANDLERS[_p] = lambda ctx, node, target, args, kwargs: None  # shape/dtype checks: nothing to lower
_HANDLERS = {k: v for k, v in _HANDLERS.items() if k is not None}
for _p, _spec in (("slice", (0, 1)), ("slice_copy", (0, 1)), ("slice_scatter", (0, 2))):
    if hasattr(aten, _p):
        _SLICE_ARGS[getattr(aten, _p)] = _spec

_NONLINEAR = set(_ops("tanh", "sigmoid", "exp", "log", "softmax", "_softmax", "log_softmax", "gelu", "silu",
                      "elu", "selu", "softplus", "mish", "hardswish", "hardsigmoid", "sin", "cos", "pow", "sqrt",
                      "rsqrt", "reciprocal", "max",
                      "min", "amax", "amin", "sort", "topk", "argmax", "layer_norm", "native_layer_norm",
                      "var", "var_mean", "std", "floor", "ceil", "round", "sign", "gt", "lt", "ge", "le",
                      "eq", "ne"))
_CONVOLUTIONS = set(_ops("conv_transpose1d", "conv_transpose2d", "conv_transpose3d"))
_NONDETERMINISTIC = set(_ops("rand", "randn", "rand_like", "randn_like", "bernoulli", "native_dropout",
                             "randint", "normal", "multinomial"))


def supported_ops() -> list[str]:
    """Names of the ATen ops this frontend lowers exactly when their operand depends on the inputs."""
    return sorted({str(p).replace("aten.", "") for p in _HANDLERS if p not in _SMOOTH})


def approximated_ops() -> list[str]:
    """Names of the smooth ATen ops lowered as interpolants when ``approximate=`` asks for them."""
    return sorted(str(p).replace("aten.", "") for p in _SMOOTH)


_SUPPORTED_SHORT = ("linear/addmm/mm/matmul/einsum by constants, add/sub/neg, mul/div by constants, "
                    "cat/stack/slice/select/narrow/index_select, view/reshape/flatten/(un)squeeze/permute/"
                    "transpose, sum/mean, where/masked_fill with constant masks, relu, clamp/hardtanh/relu6/"
                    "leaky_relu/abs/maximum/minimum (through ReLUs), batch_norm in eval mode, dropout in eval "
                    "mode, identity ops (clone/detach/contiguous/alias/to), conv1d/conv2d/conv3d, avg_pool, "
                    "adaptive_avg_pool, max_pool (exact, binaries), constant padding; any op on constants alone "
                    "is folded")


def _where(node) -> str:
    parts = []
    stack = node.meta.get("nn_module_stack")
    if stack:
        path, cls = list(stack.values())[-1]
        cls_name = cls.__name__ if isinstance(cls, type) else str(cls).rsplit(".", 1)[-1]
        parts.append(f"in module {path or '<root>'} ({cls_name})")
    trace = (node.meta.get("stack_trace") or "").strip().splitlines()
    frames = []  # (File line, code line) pairs of the traceback
    for i, ln in enumerate(trace):
        if ln.strip().startswith("File "):
            code = trace[i + 1].strip() if i + 1 < len(trace) and not trace[i + 1].strip().startswith("File ") \
                else ""
            frames.append((ln.strip(), code))
    if frames:
        torch_dir = str(Path(torch.__file__).parent)
        user = [f for f in frames if torch_dir not in f[0]]  # the user's line, not torch's internals
        file_line, code = (user or frames)[-1]
        parts.append(f"at {file_line}" + (f": {code}" if code else ""))
    return ", ".join(parts)


def _message(node, why: str) -> str:
    where = _where(node)
    if node.op == "call_function":
        what = f"op {node.target} (node {node.name!r}{', ' + where if where else ''})"
    else:
        what = f"{'input' if node.op == 'placeholder' else node.op} {node.name!r}{' (' + where + ')' if where else ''}"
    return (f"torch_export: {what} {why}. "
            f"Supported on input-dependent values: {_SUPPORTED_SHORT}. Nonlinear ops other than ReLU "
            "(tanh, sigmoid, products of variables, ...) have no exact MIP encoding: replace them "
            "by ReLU, or move them out of the part of the model that is compiled; tanh, sigmoid, softplus "
            "and silu compile as piecewise-linear interpolants with approximate={'tanh': 0.01, ...}.")


# ---------------------------------------------------------------------------- entry point
def lower(model, *, example_inputs=None, decompose: bool | None = None, graph_name: str = "net",
          approximate=None) -> Graph:
    """Lower a ``torch.export.ExportedProgram`` to a :class:`~nn2mip.ir.Graph`.

    Args:
        model: the program, from ``torch.export.export(module.eval(), example_args)``;
            or an ``nn.Module`` together with ``example_inputs``, exported here in eval
            mode (``nn2mip.lower(module, frontend="torch_export", example_inputs=(y, u))``).
        example_inputs: a tuple of example tensors (static shapes) for exporting a module.
        decompose: ``True``: run ``run_decompositions()`` first (core ATen ops);
            ``False``: lower the graph as exported; ``None`` (default): as exported, and
            if an op is unsupported, retry on the decomposed program (the error, if
            any, names the op of the original program).
        graph_name: name of the returned graph.
        approximate: ``{"tanh": tol, "sigmoid": tol, "softplus": tol, "silu": tol}`` (any
            subset) or an :class:`nn2mip.smooth.Approximate` with the input bounds: those
            activations become piecewise-linear interpolants within ``tol`` of the function
            over each unit's pre-activation bounds (:mod:`nn2mip.smooth`; the graph's inputs
            need finite bounds, from the spec). None: they are refused.

    Raises:
        UnsupportedModelError: an op that has no exact piecewise-linear encoding, naming
            the op, the node, its module and source line, and the supported ops.
    """
    if isinstance(model, torch.nn.Module) and example_inputs is not None:
        args = tuple(example_inputs) if isinstance(example_inputs, (tuple, list)) else (example_inputs,)
        module, was_training = model, model.training
        module.eval()
        try:
            model = torch.export.export(module, args)
        except Exception as exc:
            raise UnsupportedModelError(f"torch.export.export failed on {type(module).__name__} with the "
                                        f"given example_inputs: {type(exc).__name__}: "
                                        f"{str(exc).strip().splitlines()[0] if str(exc).strip() else ''}") from exc
        finally:
            module.train(was_training)  # leave the caller's module as it was
    if not accepts(model):
        raise UnsupportedModelError(f"torch_export lowers a torch.export.ExportedProgram, got "
                                    f"{type(model).__name__}; export it with torch.export.export(model, (x,)) "
                                    "or pass example_inputs=(x,) with the module")
    from nn2mip.smooth import as_spec

    spec = as_spec(approximate)
    with torch.no_grad():
        return _lower(model, decompose, graph_name, spec)


def _lower(model, decompose, graph_name, spec=None):
    if decompose:
        return _Lowering(model.run_decompositions(), graph_name, spec).run()
    try:
        return _Lowering(model, graph_name, spec).run()
    except UnsupportedModelError as first:
        if decompose is False or getattr(first, "final", False):
            raise
        try:
            decomposed = model.run_decompositions()
        except Exception:
            raise first from None
        try:
            return _Lowering(decomposed, graph_name, spec).run()
        except UnsupportedModelError:
            raise first from None
