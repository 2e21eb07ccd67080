"""Frontend for :class:`nn2mip.models.mlp.DynamicsMLP`: the model in raw units, exactly.

One input node ``x`` of size ``h * (obs_dim + action_dim)`` in the model's window order
(states oldest first, then actions oldest first); the optional input map and the input
normalisation are folded into the first affine layer, the output normalisation into the
last, and the residual ``y_t`` is a second parent (``x``) of the output affine node. Gated
units become act nodes with their evaluation-mode kinds (``nn2mip_unit_kinds()``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from nn2mip.errors import UnsupportedModelError
from nn2mip.ir import Graph
from nn2mip.models.mlp import DynamicsMLP

name = "dynamics_mlp"


def accepts(model) -> bool:
    return isinstance(model, DynamicsMLP)


def lower(model, name: str = "dynamics", **_options) -> Graph:
    """Frontend entry point: :func:`lower_dynamics_mlp`; the compiler's other options
    (``state_dim=``, ``history=``, ... given to every frontend) are ignored."""
    return lower_dynamics_mlp(model, name)


def _np64(t: torch.Tensor) -> np.ndarray:
    return t.detach().to(torch.float64).cpu().numpy()


def lower_dynamics_mlp(model: DynamicsMLP, name: str = "dynamics") -> Graph:
    """Lower a :class:`~nn2mip.models.mlp.DynamicsMLP` to an :class:`nn2mip.ir.Graph` in raw units
    (see the module docstring); the graph has no bounds yet."""
    if not isinstance(model, DynamicsMLP):
        raise UnsupportedModelError(f"the dynamics_mlp frontend lowers nn2mip.models.mlp.DynamicsMLP, got "
                                    f"{type(model).__name__}")
    graph = Graph(name)
    x = graph.add_input("x", model.in_dim)
    in_mean, in_std = _np64(model.in_mean), _np64(model.in_std)
    out_mean, out_std = _np64(model.out_mean), _np64(model.out_std)
    linears = [m for m in model.net if isinstance(m, nn.Linear)]
    mods = list(model.net)
    cur = x
    for i, lin in enumerate(linears):
        W, b = _np64(lin.weight), _np64(lin.bias)
        if i == 0:  # W (P x - m)/s + b = (W / s) P x + (b - W m / s)
            W, b = W / in_std, b - W @ (in_mean / in_std)
            if model.input_map is not None:
                W = W @ _np64(model.input_map)
        last = i == len(linears) - 1
        if last:  # s_o (W z + b) + m_o
            W, b = out_std[:, None] * W, out_std * b + out_mean
        weights = {cur: W}
        if last and model.residual:
            sel = np.zeros((model.obs_dim, model.in_dim))
            start = (model.history - 1) * model.obs_dim
            sel[np.arange(model.obs_dim), start + np.arange(model.obs_dim)] = 1.0
            weights[x] = weights[x] + sel if x in weights else sel
        cur = graph.add_affine("out" if last else f"linear{i}", weights, b)
        if not last:
            act = mods[mods.index(lin) + 1]
            if isinstance(act, nn.ReLU):
                cur = graph.add_activation(f"act{i}", cur, "relu")
            elif hasattr(act, "nn2mip_unit_kinds"):
                cur = graph.add_activation(f"act{i}", cur, np.asarray(act.nn2mip_unit_kinds()))
            else:
                raise UnsupportedModelError(f"DynamicsMLP layer net.{mods.index(act)} is a "
                                            f"{type(act).__name__}; only nn.ReLU and gated units lower")
    graph.set_outputs([cur])
    return graph
