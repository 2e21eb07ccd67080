"""Frontend for ``torch.nn.Sequential`` models of Linear / ReLU / Identity / gated units.

A *gated* module is any module with a method ``nn2mip_unit_kinds()`` returning one kind
per unit (0 = ReLU, 1 = identity, 2 = zero, as in :mod:`nn2mip.ir`): the sparsifier's
per-unit activations use it, and so may third-party code. Nested ``Sequential`` blocks
are flattened; ``Identity``, ``Flatten`` (of vectors) and ``Dropout`` in eval mode are
skipped. Every ``nn.Sequential`` is accepted, so an unsupported layer is reported by
its position ("layer 2 (Tanh)") rather than as "no frontend accepts the model"; other
feed-forward code goes through ``torch.export`` (frontend ``torch_export``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from nn2mip.errors import UnsupportedModelError
from nn2mip.ir import Graph

name = "torch_sequential"
SUPPORTED = ("nn.Linear, nn.ReLU, nn.Identity, nn.Flatten (of vectors), nn.Dropout (eval mode), nested "
             "nn.Sequential, and modules with nn2mip_unit_kinds() (gated activations)")
_SKIPPED = (nn.Identity, nn.Flatten, nn.Dropout)


def _flatten(seq: nn.Sequential, prefix: str = ""):
    for child_name, m in seq.named_children():
        path = f"{prefix}{child_name}"
        if isinstance(m, nn.Sequential) and not hasattr(m, "nn2mip_unit_kinds"):
            yield from _flatten(m, prefix=path + ".")
        else:
            yield path, m


def accepts(model) -> bool:
    """Any ``nn.Sequential`` (an unsupported layer inside is reported by :func:`lower`)."""
    return isinstance(model, nn.Sequential)


def _unsupported(path: str, m, why: str = "is not supported by the torch_sequential frontend"):
    return UnsupportedModelError(
        f"layer {path} ({type(m).__name__}) {why}; supported layers: {SUPPORTED}. Other feed-forward "
        "ReLU code: export it and lower the program, "
        "nn2mip.lower(torch.export.export(model.eval(), (example_input,))) (frontend torch_export); "
        "nonlinear layers other than ReLU (Tanh, Sigmoid, ...) have no exact MIP encoding; Tanh, Sigmoid, "
        "Softplus and SiLU compile as piecewise-linear interpolants with approximate={'tanh': 0.01, ...}.")


def _kinds(path: str, m) -> np.ndarray:
    kinds = np.asarray(m.nn2mip_unit_kinds()).ravel()
    if kinds.size == 0 or not np.isin(kinds, (0, 1, 2)).all():
        raise _unsupported(path, m, f"returned unit kinds {np.unique(kinds).tolist()} from "
                                    "nn2mip_unit_kinds(); expected 0 (relu), 1 (id) or 2 (zero) per unit")
    return kinds


def _in_features(model: nn.Sequential) -> int:
    for path, m in _flatten(model):
        if isinstance(m, nn.Linear):
            return m.in_features
        if hasattr(m, "nn2mip_unit_kinds"):
            return len(_kinds(path, m))
        if not isinstance(m, (nn.ReLU, *_SKIPPED)):
            break
    raise UnsupportedModelError("cannot infer the input size of this Sequential (it does not start with "
                                "nn.Linear or a gated activation); pass input_size=")


def lower(model: nn.Sequential, input_size: int | None = None, *, graph_name: str = "net",
          name_: str | None = None, approximate=None) -> Graph:
    """Lower ``model`` into a :class:`~nn2mip.ir.Graph` with one input node ``x``.

    Args:
        model: the ``nn.Sequential``.
        input_size: the input width, when the first layer does not tell it.
        graph_name: name of the returned graph (``name_`` is an older spelling).
        approximate: smooth activations as interpolants (:mod:`nn2mip.smooth`): the model
            is then exported and lowered by the torch_export frontend, which builds them.
    """
    if not isinstance(model, nn.Sequential):
        raise UnsupportedModelError(f"torch_sequential lowers nn.Sequential, got {type(model).__name__}")
    layers = list(_flatten(model))
    if approximate is not None:
        from nn2mip.frontends import torch_export

        size = int(input_size) if input_size is not None else _in_features(model)
        dtype = next((p.dtype for p in model.parameters()), torch.float64)
        return torch_export.lower(model, example_inputs=(torch.zeros(1, size, dtype=dtype),),
                                  graph_name=name_ or graph_name, approximate=approximate)
    for path, m in layers:  # check every layer first: report the first unsupported one by position
        if isinstance(m, nn.Dropout) and m.training and m.p > 0:
            raise _unsupported(path, m, "is dropout in training mode; call model.eval() first")
        if not (isinstance(m, (nn.Linear, nn.ReLU, *_SKIPPED)) or hasattr(m, "nn2mip_unit_kinds")):
            raise _unsupported(path, m)
    graph = Graph(name_ or graph_name)
    size = int(input_size) if input_size is not None else _in_features(model)
    cur = graph.add_input("x", size)
    for path, m in layers:
        cur_size = graph.node(cur)["size"]
        if isinstance(m, nn.Linear):
            if m.in_features != cur_size:
                raise UnsupportedModelError(f"layer {path} ({m}) expects {m.in_features} inputs but receives "
                                            f"{cur_size}")
            W = m.weight.detach().to(torch.float64).cpu().numpy()
            b = m.bias.detach().to(torch.float64).cpu().numpy() if m.bias is not None else None
            cur = graph.add_affine(f"linear:{path}", {cur: W}, b)
        elif isinstance(m, nn.ReLU):
            cur = graph.add_activation(f"relu:{path}", cur, "relu")
        elif isinstance(m, _SKIPPED):
            continue
        else:
            kinds = _kinds(path, m)
            if kinds.size != cur_size:
                raise UnsupportedModelError(f"layer {path} ({type(m).__name__}) has {kinds.size} units but "
                                            f"receives {cur_size} inputs")
            cur = graph.add_activation(f"gate:{path}", cur, kinds)
    graph.set_outputs([cur])
    if hasattr(graph, "meta"):
        graph.meta["frontend"] = name
    return graph
