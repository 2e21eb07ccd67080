"""Frontend for ONNX models: an ``onnx.ModelProto`` or a path to a ``.onnx`` file -> IR.

Needs the ``onnx`` package (``pip install nn2mip[onnx]``; ``onnxruntime`` comes with the
extra for checking a model's output). The module imports without it, so nn2mip works
where it is absent: only lowering an ONNX model asks for it. The frontend is registered
through the ``nn2mip.frontends`` entry point in nn2mip's own ``pyproject.toml``, exactly as
a third-party plugin would register one (docs/plugins.md).

How it works: the ONNX graph is walked node by node (it is topologically sorted, the ONNX
checker makes sure of that) and every value is either a *constant* (initializers,
``Constant`` nodes, and anything computed from constants alone: folded by running the
node in ``onnx.reference``) or an affine expression over IR nodes
(:class:`nn2mip.frontends.affine.Lin`), as in :mod:`.torch_export`; linear ops map the
coefficients exactly with the matching torch op. ``LeakyRelu``, ``PRelu``, ``Clip``,
``Abs``, ``Max`` and ``Min`` become ReLUs through the shared exact rewrites of
:mod:`.affine`. ``Conv``, ``AveragePool``, ``GlobalAveragePool`` and ``Pad`` (constant mode)
are affine with sparse coefficients; ``MaxPool`` and ``GlobalMaxPool`` become IR ``max`` nodes.
``Tanh``, ``Sigmoid``, ``Softplus`` and ``Mul(x, Sigmoid(x))`` (SiLU) become
piecewise-linear interpolants within a stated error only when ``approximate=`` asks
(:mod:`nn2mip.smooth`). Any other op on an input-dependent value raises
:class:`~nn2mip.errors.UnsupportedModelError` naming the op, the node (name and index) and
the supported ops. Models of opsets 13-21 are read as they are; others are converted with
``onnx.version_converter`` first.

Inputs: each graph input that is not an initializer becomes one IR input node of its
flattened static shape, in the graph's order; a symbolic first dimension (a dynamic batch)
is read as 1, any other symbolic dimension is an error. Outputs: the flattened graph
outputs, in order. ``graph.meta`` records the ``input_shapes`` and ``output_shapes``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch

from nn2mip.errors import ModelFileError, UnsupportedModelError
from nn2mip.frontends import affine
from nn2mip.frontends.affine import AffineBuilder, Lin, Unsupported, as_lin, is_lin, joint_linear, multilinear
from nn2mip.ir import Graph

name = "onnx"
#: the opsets read without conversion
OPSETS = (13, 21)
#: the ops lowered when an operand depends on the inputs (on constants alone, every op folds)
SUPPORTED_OPS = ("Abs", "Add", "BatchNormalization", "Clip", "Concat", "Constant", "Div", "Flatten", "Gemm",
                 "Identity", "LeakyRelu", "MatMul", "Max", "Min", "Mul", "Neg", "PRelu", "Relu", "Reshape",
                 "Shape", "Slice", "Squeeze", "Sub", "Transpose", "Unsqueeze",
                 "AveragePool", "Conv", "GlobalAveragePool", "GlobalMaxPool", "MaxPool", "Pad")
#: smooth ops lowered as piecewise-linear interpolants when ``approximate=`` asks (nn2mip.smooth);
#: ``Mul(x, Sigmoid(x))`` (how torch exports SiLU) is read as SiLU
APPROXIMATED_OPS = ("Sigmoid", "Softplus", "Tanh")
_CONVOLUTIONS = {"ConvTranspose", "ConvInteger", "QLinearConv", "LpPool", "GlobalLpPool", "MaxRoiPool", "MaxUnpool"}
_RANDOM = {"RandomNormal", "RandomNormalLike", "RandomUniform", "RandomUniformLike", "Bernoulli", "Multinomial"}
_FLOAT_TYPES = {1: "float", 10: "float16", 11: "double", 16: "bfloat16"}
_INSTALL = "the ONNX frontend needs the onnx package: pip install 'nn2mip[onnx]' (or pip install onnx)"


def accepts(model) -> bool:
    """True for an ``onnx.ModelProto`` or a path (str or ``os.PathLike``) ending in ``.onnx``.

    Decided without importing onnx, so the check costs nothing where onnx is absent.
    """
    if isinstance(model, (str, os.PathLike)):
        return str(model).lower().endswith(".onnx")
    cls = type(model)
    return cls.__name__ == "ModelProto" and cls.__module__.split(".")[0] == "onnx"


def _onnx():
    try:
        import onnx
    except ImportError:
        raise UnsupportedModelError(_INSTALL) from None
    return onnx


def load(path):
    """Read a ``.onnx`` file and check it with ``onnx.checker``: an ``onnx.ModelProto``.

    An ONNX file is protobuf data, never a pickle: nothing in it is executed. Raises
    ModelFileError for a missing file, one that does not parse, or a model the checker refuses.
    """
    onnx = _onnx()
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: no such file")
    if path.is_dir():
        raise ModelFileError(f"{path} is a directory, not an ONNX model file")
    try:
        model = onnx.load(str(path))
    except Exception as exc:
        raise ModelFileError(f"{path} is not an ONNX model (onnx.load failed: {_first_line(exc)}); "
                             "write one with torch.onnx.export or onnx.save") from None
    _check(model, str(path), ModelFileError)
    return model


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


def _check(model, what: str, error=UnsupportedModelError) -> None:
    onnx = _onnx()
    try:
        onnx.checker.check_model(model)
    except Exception as exc:
        raise error(f"{what} is not a valid ONNX model (onnx.checker: {_first_line(exc)})") from None


def lower(model, *, graph_name: str = "net", approximate=None) -> Graph:
    """Lower an ONNX model (an ``onnx.ModelProto`` or a ``.onnx`` path) to a :class:`~nn2mip.ir.Graph`.

    ``approximate``: ``{"tanh": tol, "sigmoid": tol, "softplus": tol, "silu": tol}`` (any subset)
    or an :class:`nn2mip.smooth.Approximate` with the input bounds: Tanh, Sigmoid, Softplus and
    ``Mul(x, Sigmoid(x))`` become piecewise-linear interpolants within ``tol`` (:mod:`nn2mip.smooth`).

    Raises:
        ModelFileError: a path that does not hold a valid ONNX model.
        UnsupportedModelError: onnx is not installed; an op with no exact piecewise-linear
            encoding on an input-dependent value (the message names the op, the node and its
            index, and the supported ops); an opset that cannot be converted to 13-21;
            non-float or dynamic inputs.
    """
    if isinstance(model, (str, os.PathLike)):
        model = load(model)
    elif accepts(model):
        _check(model, "the ModelProto")
    else:
        raise UnsupportedModelError(f"the onnx frontend lowers an onnx.ModelProto or a .onnx path, got "
                                    f"{type(model).__name__}")
    model = _supported_opset(model)
    from nn2mip.smooth import as_spec

    spec = as_spec(approximate)
    with torch.no_grad():
        return _Lowering(model, graph_name, spec).run()


def opset(model) -> int:
    """The model's default-domain (ai.onnx) opset version."""
    for op in model.opset_import:
        if op.domain in ("", "ai.onnx"):
            return int(op.version)
    raise UnsupportedModelError("the ONNX model imports no default-domain opset (ai.onnx)")


def _supported_opset(model):
    """The model itself for opsets 13-21, else converted to the nearest of them."""
    version = opset(model)
    target = min(max(version, OPSETS[0]), OPSETS[1])
    if version == target:
        return model
    onnx = _onnx()
    try:
        return onnx.version_converter.convert_version(model, target)
    except Exception as exc:
        raise UnsupportedModelError(f"the ONNX model has opset {version}; the onnx frontend reads opsets "
                                    f"{OPSETS[0]}-{OPSETS[1]} and onnx.version_converter could not convert it to "
                                    f"{target} ({_first_line(exc)}); re-export it with opset_version={target}") from None


def _ident(text: str, fallback: str) -> str:
    """An IR node name from an ONNX name ('/0/Gemm_output_0' -> '0_Gemm_output_0')."""
    out = re.sub(r"[^0-9A-Za-z_]+", "_", text).strip("_")
    return out or fallback


# ---------------------------------------------------------------------------- lowering
class _Lowering(AffineBuilder):
    def __init__(self, model, graph_name: str, approximate=None):
        super().__init__(graph_name, approximate)
        self.model = model
        self.opset = opset(model)
        self.env: dict = {}
        self.graph.meta.update(frontend=name, input_shapes={}, output_shapes={})

    def run(self) -> Graph:
        from onnx import numpy_helper

        g = self.model.graph
        for init in g.initializer:
            self.env[init.name] = numpy_helper.to_array(init)
        for sparse in g.sparse_initializer:
            self.env[sparse.values.name] = numpy_helper.to_array(sparse)
        for vi in g.input:
            if vi.name not in self.env:
                self.env[vi.name] = self.add_input(vi)
        if not self.graph.inputs:
            raise UnsupportedModelError("the ONNX graph has no inputs (every graph input is an initializer)")
        self.consumers: dict = {}
        for node in g.node:
            for i in node.input:
                self.consumers.setdefault(i, []).append(node)
        self.graph_outputs = {vi.name for vi in g.output}
        for index, node in enumerate(g.node):
            try:
                outs = self.visit(node)
            except Unsupported as exc:
                raise UnsupportedModelError(_message(node, index, str(exc))) from None
            except UnsupportedModelError:
                raise
            except Exception as exc:  # an op we route but whose inputs we did not foresee
                raise UnsupportedModelError(_message(node, index, f"could not be lowered ({_first_line(exc)})")) \
                    from exc
            outs = outs if isinstance(outs, tuple) else (outs,)
            for out_name, value in zip(node.output, outs):
                if out_name:
                    self.env[out_name] = value
        names = []
        for vi in g.output:
            if vi.name not in self.env:
                raise UnsupportedModelError(f"ONNX graph output {vi.name!r} is not computed by any node")
            value = self.env[vi.name]
            v = as_lin(_float(value)) if not is_lin(value) else value
            names.append(self.materialise(v, "out_" + _ident(vi.name, "y")))
            self.graph.meta["output_shapes"][names[-1]] = v.shape
        if not names:
            raise UnsupportedModelError("the ONNX graph has no outputs")
        self.graph.set_outputs(names)
        return self.graph

    def add_input(self, vi) -> Lin:
        t = vi.type
        if not t.HasField("tensor_type"):
            raise UnsupportedModelError(f"ONNX input {vi.name!r} is not a tensor; only tensor inputs become IR inputs")
        elem = t.tensor_type.elem_type
        if elem not in _FLOAT_TYPES:
            raise UnsupportedModelError(f"ONNX input {vi.name!r} has element type {elem} (not floating point); only "
                                        "float inputs can be decision variables")
        if not t.tensor_type.HasField("shape"):
            raise UnsupportedModelError(f"ONNX input {vi.name!r} has no shape; export with static shapes")
        shape = []
        for k, d in enumerate(t.tensor_type.shape.dim):
            if d.HasField("dim_value") and d.dim_value > 0:
                shape.append(int(d.dim_value))
            elif k == 0:
                shape.append(1)  # a dynamic batch dimension: nn2mip reads one sample
            else:
                raise UnsupportedModelError(
                    f"ONNX input {vi.name!r} has a dynamic dimension {k} ({d.dim_param or '?'}); only the first "
                    "(batch) dimension may be dynamic: export with static shapes")
        shape = tuple(shape)
        size = int(np.prod(shape)) if shape else 1
        ident = _ident(vi.name, "x")
        n = self.graph.add_input(ident if ident not in self.graph.nx else self.graph.fresh(ident + "_"), size)
        self.graph.meta["input_shapes"][n] = shape
        return self.identity_of(n, shape)

    def visit(self, node):
        if node.domain not in ("", "ai.onnx"):
            raise Unsupported(f"is from the operator domain {node.domain!r}; only the default ONNX domain is read")
        if node.op_type in _RANDOM:
            raise Unsupported("draws random numbers")
        ins = [self.env[i] if i else None for i in node.input]
        if not any(is_lin(v) for v in ins):
            return self.fold(node, ins)
        handler = _HANDLERS.get(node.op_type) or _SMOOTH_HANDLERS.get(node.op_type)
        if handler is None:
            if node.op_type in _CONVOLUTIONS:
                raise Unsupported("is a convolution or pooling op the onnx frontend does not lower (it lowers "
                                  "Conv, AveragePool, MaxPool, GlobalAveragePool, GlobalMaxPool and Pad)")
            raise Unsupported("is not supported on input-dependent values")
        out = handler(self, node, ins, _attrs(node))
        for v in out if isinstance(out, tuple) else (out,):
            if is_lin(v) and sum(T.numel() for T in v.terms.values()) > self.max_coefficients():
                raise Unsupported(f"yields a value whose dense coefficients exceed the frontend's limit of "
                                  f"{self.max_coefficients():.0e} numbers (shape {v.shape})")
        return out

    def fold(self, node, ins):
        """Run a node on constants with the ONNX reference implementation."""
        from onnx.reference import ReferenceEvaluator

        feeds = {i: v for i, v in zip(node.input, ins) if i}
        outs = ReferenceEvaluator(node, opsets={"": self.opset}).run(None, feeds)
        return tuple(np.asarray(o) for o in outs) if len(outs) != 1 else np.asarray(outs[0])

    def hint(self, node) -> str:
        return _ident(node.name or node.output[0], node.op_type.lower())


def _attrs(node) -> dict:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _float(v):
    """A value as the affine algebra wants it: a Lin as is, a constant as a float64 torch tensor."""
    if v is None or is_lin(v):
        return v
    arr = np.asarray(v)
    if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer) \
            and arr.dtype != bool:
        raise Unsupported(f"has a constant of type {arr.dtype}")
    return torch.as_tensor(arr.astype(np.float64))


def _ints(v, what: str) -> list[int]:
    if is_lin(v):
        raise Unsupported(f"has an input-dependent {what}; it must be a constant")
    return [int(i) for i in np.asarray(v).reshape(-1)]


def _reshape(v: Lin, shape) -> Lin:
    return multilinear(torch.reshape, (v, tuple(int(s) for s in shape)), {})


def _matmul(a, b):
    if is_lin(a) and is_lin(b):
        raise Unsupported("multiplies two input-dependent tensors (nonlinear); only products with constants "
                          "are affine")
    return multilinear(torch.matmul, (_float(a), _float(b)), {})


# ---------------------------------------------------------------------------- handlers
def _h_identity(ctx, node, ins, attrs):
    return ins[0]


def _h_relu(ctx, node, ins, attrs):
    return ctx.relu(ins[0], ctx.hint(node))


def _h_leaky_relu(ctx, node, ins, attrs):
    return affine.leaky_relu(ctx, ins[0], float(attrs.get("alpha", 0.01)), ctx.hint(node))


def _h_prelu(ctx, node, ins, attrs):
    if is_lin(ins[1]):
        raise Unsupported("has an input-dependent slope")
    return affine.leaky_relu(ctx, ins[0], _float(ins[1]), ctx.hint(node))


def _h_abs(ctx, node, ins, attrs):
    return affine.absolute(ctx, ins[0], ctx.hint(node))


def _h_clip(ctx, node, ins, attrs):
    lo = _float(ins[1]) if len(ins) > 1 else None
    hi = _float(ins[2]) if len(ins) > 2 else None
    return affine.clamp(ctx, ins[0], lo, hi, ctx.hint(node))


def _extremum(rewrite):
    def h(ctx, node, ins, attrs):
        vals = [_float(v) for v in ins if v is not None]
        out = vals[0]
        for k, v in enumerate(vals[1:]):
            out = rewrite(ctx, out, v, ctx.hint(node) + (f"_{k}" if len(vals) > 2 else ""))
        return out
    return h


def _h_add(ctx, node, ins, attrs):
    return ctx.add(_float(ins[0]), _float(ins[1]))


def _h_sub(ctx, node, ins, attrs):
    return ctx.add(_float(ins[0]), _float(ins[1]), alpha=-1)


class _SigmoidOf:
    """``Sigmoid(x)`` whose every consumer is ``Mul(x, Sigmoid(x))``: lowered there as SiLU."""

    def __init__(self, x):
        self.x = x


def _h_sigmoid(ctx, node, ins, attrs):
    src, out = node.input[0], node.output[0]
    users = ctx.consumers.get(out, [])
    if users and out not in ctx.graph_outputs and all(
            u.op_type == "Mul" and sorted(u.input) == sorted([src, out]) for u in users):
        return _SigmoidOf(ins[0])
    return ctx.smooth(ins[0], "sigmoid", ctx.hint(node))


def _h_tanh(ctx, node, ins, attrs):
    return ctx.smooth(ins[0], "tanh", ctx.hint(node))


def _h_softplus(ctx, node, ins, attrs):
    return ctx.smooth(ins[0], "softplus", ctx.hint(node))


def _h_mul(ctx, node, ins, attrs):
    a, b = ins
    pending = [v for v in ins if isinstance(v, _SigmoidOf)]
    if pending:  # x * sigmoid(x): SiLU (_h_sigmoid made sure this is the only use)
        return ctx.smooth(pending[0].x, "silu", ctx.hint(node))
    if is_lin(a) and is_lin(b):
        raise Unsupported("multiplies two input-dependent tensors (nonlinear); only products with constants "
                          "are affine")
    return ctx.scale(a, _float(b)) if is_lin(a) else ctx.scale(b, _float(a))


def _h_div(ctx, node, ins, attrs):
    a, b = ins
    if is_lin(b):
        raise Unsupported("divides by an input-dependent tensor (nonlinear); only division by constants is affine")
    return ctx.scale(a, 1.0 / _float(b))


def _h_neg(ctx, node, ins, attrs):
    return ctx.scale(ins[0], -1.0)


def _h_matmul(ctx, node, ins, attrs):
    return _matmul(ins[0], ins[1])


def _transpose2(v):
    if is_lin(v):
        return multilinear(torch.transpose, (v, 0, 1), {})
    return np.asarray(v).T


def _h_gemm(ctx, node, ins, attrs):
    """``alpha * A' @ B' + beta * C``, ``A'``/``B'`` transposed by ``transA``/``transB``."""
    a, b = ins[0], ins[1]
    c = ins[2] if len(ins) > 2 else None
    if attrs.get("transA", 0):
        a = _transpose2(a)
    if attrs.get("transB", 0):
        b = _transpose2(b)
    y = ctx.scale(_matmul(a, b), float(attrs.get("alpha", 1.0)))
    return y if c is None else ctx.add(y, ctx.scale(_float(c), float(attrs.get("beta", 1.0))))


def _h_flatten(ctx, node, ins, attrs):
    x = ins[0]
    axis = int(attrs.get("axis", 1))
    axis += len(x.shape) if axis < 0 else 0
    return _reshape(x, (int(np.prod(x.shape[:axis])), int(np.prod(x.shape[axis:]))))


def _h_reshape(ctx, node, ins, attrs):
    x, shape = ins[0], _ints(ins[1], "shape")
    if not attrs.get("allowzero", 0):
        shape = [x.shape[i] if s == 0 else s for i, s in enumerate(shape)]
    return _reshape(x, np.empty(x.shape).reshape(shape).shape)  # numpy resolves -1 and checks the size


def _axes(ins, attrs, rank: int):
    axes = _ints(ins[1], "axes") if len(ins) > 1 and ins[1] is not None else attrs.get("axes")
    return None if axes is None else sorted(int(a) + rank if int(a) < 0 else int(a) for a in axes)


def _h_squeeze(ctx, node, ins, attrs):
    x = ins[0]
    axes = _axes(ins, attrs, len(x.shape))
    if axes is None:
        axes = [i for i, s in enumerate(x.shape) if s == 1]
    if any(x.shape[a] != 1 for a in axes):
        raise Unsupported(f"squeezes axes {axes} of a tensor of shape {x.shape} (not all of size 1)")
    return _reshape(x, [s for i, s in enumerate(x.shape) if i not in axes])


def _h_unsqueeze(ctx, node, ins, attrs):
    x = ins[0]
    rank = len(x.shape) + len(_ints(ins[1], "axes") if len(ins) > 1 else attrs.get("axes", ()))
    shape = list(x.shape)
    for a in _axes(ins, attrs, rank):
        shape.insert(a, 1)
    return _reshape(x, shape)


def _h_transpose(ctx, node, ins, attrs):
    x = ins[0]
    perm = attrs.get("perm") or list(range(len(x.shape)))[::-1]
    return multilinear(torch.permute, (x, tuple(int(p) for p in perm)), {})


def _h_concat(ctx, node, ins, attrs):
    vals = [_float(v) for v in ins if v is not None]
    return joint_linear(torch.cat, (vals, int(attrs["axis"])), {}, (0,))


def _h_slice(ctx, node, ins, attrs):
    x = ins[0]
    rank = len(x.shape)
    starts, ends = _ints(ins[1], "starts"), _ints(ins[2], "ends")
    axes = _ints(ins[3], "axes") if len(ins) > 3 and ins[3] is not None else list(range(len(starts)))
    steps = _ints(ins[4], "steps") if len(ins) > 4 and ins[4] is not None else [1] * len(starts)
    for start, end, axis, step in zip(starts, ends, axes, steps):
        axis += rank if axis < 0 else 0
        if step == 0:
            raise Unsupported("has a slice step of 0")
        idx = list(range(*slice(start, end, step).indices(x.shape[axis])))  # numpy's (and ONNX's) clamping
        x = multilinear(torch.index_select, (x, axis, torch.tensor(idx, dtype=torch.long)), {})
    return x


def _h_batch_norm(ctx, node, ins, attrs):
    x, scale, bias, mean, var = ins[:5]
    if attrs.get("training_mode", 0) or len([o for o in node.output if o]) > 1:
        raise Unsupported("is batch normalisation in training mode; export the model in eval mode")
    if any(is_lin(t) for t in (scale, bias, mean, var)):
        raise Unsupported("has input-dependent statistics")
    if len(x.shape) < 2:
        raise Unsupported(f"normalises a tensor of rank {len(x.shape)}; ONNX wants (N, C, ...)")
    inv = 1.0 / torch.sqrt(_float(var) + float(attrs.get("epsilon", 1e-5)))
    s = inv * _float(scale)
    shift = _float(bias) - _float(mean) * s
    extra = (1,) * (len(x.shape) - 2)
    return ctx.add(ctx.scale(x, s.reshape((-1,) + extra)), shift.reshape((-1,) + extra))


def _h_shape(ctx, node, ins, attrs):
    shape = np.asarray(ins[0].shape, dtype=np.int64)
    start, end = int(attrs.get("start", 0)), attrs.get("end")
    return shape[start:None if end is None else int(end)]


def _window_pads(node, x_shape, kernel, strides, dilations, attrs):
    """``(pads_begin, pads_end)`` per spatial dimension from ``pads`` or ``auto_pad``."""
    d = len(kernel)
    spatial = list(x_shape[2:])
    auto = attrs.get("auto_pad", b"NOTSET")
    auto = auto.decode() if isinstance(auto, bytes) else str(auto)
    if auto in ("SAME_UPPER", "SAME_LOWER"):
        lo, hi = [], []
        for n, k, s_, d_ in zip(spatial, kernel, strides, dilations):
            total = max((-(-n // s_) - 1) * s_ + (k - 1) * d_ + 1 - n, 0)
            small, big = total // 2, total - total // 2
            lo.append(small if auto == "SAME_UPPER" else big)
            hi.append(big if auto == "SAME_UPPER" else small)
        return lo, hi
    if auto == "VALID":
        return [0] * d, [0] * d
    pads = [int(p) for p in attrs.get("pads", [0] * (2 * d))]
    return pads[:d], pads[d:]


def _window_attrs(node, x, attrs, kernel=None):
    if len(x.shape) < 3:
        raise Unsupported(f"expects a tensor (N, C, *spatial), got shape {tuple(x.shape)}")
    kernel = [int(k) for k in (kernel if kernel is not None else attrs["kernel_shape"])]
    d = len(kernel)
    strides = [int(s_) for s_ in attrs.get("strides", [1] * d)]
    dilations = [int(s_) for s_ in attrs.get("dilations", [1] * d)]
    lo, hi = _window_pads(node, x.shape, kernel, strides, dilations, attrs)
    return kernel, strides, dilations, lo, hi


def _h_conv(ctx, node, ins, attrs):
    x, w = ins[0], ins[1]
    b = ins[2] if len(ins) > 2 else None
    if is_lin(w) or is_lin(b):
        raise Unsupported("has an input-dependent kernel or bias; only the convolved tensor may depend on the inputs")
    w = _float(w)
    kernel, strides, dilations, lo, hi = _window_attrs(node, x, attrs, kernel=attrs.get("kernel_shape", w.shape[2:]))
    return affine.convolve(_float(x), w, None if b is None else _float(b), strides, lo, hi, dilations,
                           int(attrs.get("group", 1)))


def _h_average_pool(ctx, node, ins, attrs):
    x = ins[0]
    kernel, strides, dilations, lo, hi = _window_attrs(node, x, attrs)
    return affine.pool_average(x, kernel, strides, lo, hi, bool(attrs.get("ceil_mode", 0)),
                               bool(attrs.get("count_include_pad", 0)), None, dilations, spatial_dims=len(kernel))


def _h_max_pool(ctx, node, ins, attrs):
    if len([o for o in node.output if o]) > 1:
        raise Unsupported("asks for the Indices output of MaxPool, which has no affine meaning")
    if attrs.get("storage_order", 0):
        raise Unsupported("has storage_order=1 (column-major indices); only the values are lowered")
    x = ins[0]
    kernel, strides, dilations, lo, hi = _window_attrs(node, x, attrs)
    return affine.pool_max(ctx, x, kernel, strides, lo, hi, dilations, bool(attrs.get("ceil_mode", 0)),
                           hint=ctx.hint(node), spatial_dims=len(kernel))


def _h_global_average_pool(ctx, node, ins, attrs):
    x = ins[0]
    return affine.pool_adaptive(x, [1] * (len(x.shape) - 2), len(x.shape) - 2)


def _h_global_max_pool(ctx, node, ins, attrs):
    x = ins[0]
    return affine.pool_max(ctx, x, list(x.shape[2:]), None, 0, None, 1, False, hint=ctx.hint(node),
                           spatial_dims=len(x.shape) - 2)


def _h_pad(ctx, node, ins, attrs):
    x = ins[0]
    mode = attrs.get("mode", b"constant")
    mode = mode.decode() if isinstance(mode, bytes) else str(mode)
    if mode != "constant":
        raise Unsupported(f"pads in mode {mode!r}; only mode 'constant' is lowered")
    rank = len(x.shape)
    pads = _ints(ins[1], "pads") if len(ins) > 1 and ins[1] is not None else [int(p) for p in attrs.get("pads", [])]
    value = 0.0
    if len(ins) > 2 and ins[2] is not None:
        if is_lin(ins[2]):
            raise Unsupported("pads with an input-dependent value")
        arr = np.asarray(ins[2]).reshape(-1)
        value = float(arr[0]) if arr.size else 0.0
    axes = _ints(ins[3], "axes") if len(ins) > 3 and ins[3] is not None else list(range(rank))
    axes = [a + rank if a < 0 else a for a in axes]
    lo, hi = [0] * rank, [0] * rank
    for k, a in enumerate(axes):
        lo[a], hi[a] = pads[k], pads[k + len(axes)]
    return affine.pad_constant(x, lo, hi, value)


_HANDLERS = {
    "Conv": _h_conv, "AveragePool": _h_average_pool, "MaxPool": _h_max_pool,
    "GlobalAveragePool": _h_global_average_pool, "GlobalMaxPool": _h_global_max_pool, "Pad": _h_pad,
    "Identity": _h_identity, "Relu": _h_relu, "LeakyRelu": _h_leaky_relu, "PRelu": _h_prelu, "Abs": _h_abs,
    "Clip": _h_clip, "Max": _extremum(affine.maximum), "Min": _extremum(affine.minimum), "Add": _h_add,
    "Sub": _h_sub, "Mul": _h_mul, "Div": _h_div, "Neg": _h_neg, "MatMul": _h_matmul, "Gemm": _h_gemm,
    "Flatten": _h_flatten, "Reshape": _h_reshape, "Squeeze": _h_squeeze, "Unsqueeze": _h_unsqueeze,
    "Transpose": _h_transpose, "Concat": _h_concat, "Slice": _h_slice, "BatchNormalization": _h_batch_norm,
    "Shape": _h_shape,
}
assert set(_HANDLERS) | {"Constant"} == set(SUPPORTED_OPS)
_SMOOTH_HANDLERS = {"Sigmoid": _h_sigmoid, "Softplus": _h_softplus, "Tanh": _h_tanh}
assert set(_SMOOTH_HANDLERS) == set(APPROXIMATED_OPS)


def _message(node, index: int, why: str) -> str:
    where = f"node {node.name!r}, #{index}" if node.name else f"unnamed node #{index}"
    return (f"onnx: op {node.op_type} ({where}) {why}. Supported ops on input-dependent values: "
            f"{', '.join(SUPPORTED_OPS)}; any op on constants alone is folded. Nonlinear ops other than ReLU "
            "(Sigmoid, Tanh, Softmax, ...) have no exact MIP encoding: replace them by ReLU, or leave them out "
            "of the part of the model that is compiled; Tanh, Sigmoid, Softplus and SiLU (Mul(x, Sigmoid(x))) "
            "compile as piecewise-linear interpolants with approximate={'tanh': 0.01, ...}.")
