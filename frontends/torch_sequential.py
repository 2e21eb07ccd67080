"""Frontend for ``torch.nn.Sequential`` models of Linear / ReLU / Identity / gated units.

A *gated* module is any module with a method ``nn2mip_unit_kinds()`` returning one kind
per unit (0 = ReLU, 1 = identity, 2 = zero, as in :mod:`nn2mip.ir`): the sparsifier's
per-unit activations use it, and so may third-party code. Nested ``Sequential`` blocks
are flattened.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from nn2mip.errors import UnsupportedModelError
from nn2mip.ir import Graph

name = "torch_sequential"
SUPPORTED = "nn.Linear, nn.ReLU, nn.Identity, nn.Flatten (of vectors), nested nn.Sequential, " \
            "and modules with nn2mip_unit_kinds() (gated activations)"


def _flatten(seq: nn.Sequential, prefix: str = ""):
    for child_name, m in seq.named_children():
        path = f"{prefix}{child_name}"
        if isinstance(m, nn.Sequential):
            yield from _flatten(m, prefix=path + ".")
        else:
            yield path, m


def accepts(model) -> bool:
    if not isinstance(model, nn.Sequential):
        return False
    return all(_supported(m) for _, m in _flatten(model))


def _supported(m) -> bool:
    return isinstance(m, (nn.Linear, nn.ReLU, nn.Identity, nn.Flatten)) or hasattr(m, "nn2mip_unit_kinds")


def _in_features(model: nn.Sequential) -> int:
    for path, m in _flatten(model):
        if isinstance(m, nn.Linear):
            return m.in_features
        if hasattr(m, "nn2mip_unit_kinds"):
            return len(np.asarray(m.nn2mip_unit_kinds()))
    raise UnsupportedModelError("cannot infer the input size of a Sequential without Linear layers; "
                                "pass input_size=")


def lower(model: nn.Sequential, input_size: int | None = None, name_: str = "net", **_ignored) -> Graph:
    """Lower ``model`` into a :class:`~nn2mip.ir.Graph` with one input node ``x``."""
    if not isinstance(model, nn.Sequential):
        raise UnsupportedModelError(f"torch_sequential lowers nn.Sequential, got {type(model).__name__}")
    graph = Graph(name_)
    size = input_size if input_size is not None else _in_features(model)
    cur = graph.add_input("x", size)
    for path, m in _flatten(model):
        if isinstance(m, nn.Linear):
            if m.in_features != graph.node(cur)["size"]:
                raise UnsupportedModelError(f"layer {path} ({m}) expects {m.in_features} inputs but receives "
                                            f"{graph.node(cur)['size']}")
            W = m.weight.detach().to(torch.float64).cpu().numpy()
            b = m.bias.detach().to(torch.float64).cpu().numpy() if m.bias is not None else None
            cur = graph.add_affine(f"linear:{path}", {cur: W}, b)
        elif isinstance(m, nn.ReLU):
            cur = graph.add_activation(f"relu:{path}", cur, "relu")
        elif isinstance(m, (nn.Identity, nn.Flatten)):
            continue
        elif hasattr(m, "nn2mip_unit_kinds"):
            kinds = np.asarray(m.nn2mip_unit_kinds())
            cur = graph.add_activation(f"gate:{path}", cur, kinds)
        else:
            raise UnsupportedModelError(
                f"layer {path} ({type(m).__name__}) is not supported by the torch_sequential frontend; "
                f"supported: {SUPPORTED}. For other feed-forward code use torch.export "
                f"(nn2mip.lower(torch.export.export(model, (example,))))")
    graph.set_outputs([cur])
    return graph
