"""A third-party frontend, as a plugin package would ship it: lowers :class:`ToyAffine`."""

import numpy as np

from nn2mip.ir import Graph

name = "toy"


class ToyAffine:
    """A toy model type no built-in frontend knows: ``y = relu(W x + b)``."""

    def __init__(self, W, b):
        self.W = np.asarray(W, float)
        self.b = np.asarray(b, float)

    def __call__(self, x):
        return np.maximum(np.asarray(x, float) @ self.W.T + self.b, 0.0)


def accepts(model) -> bool:
    return isinstance(model, ToyAffine)


def lower(model, graph_name: str = "toy") -> Graph:
    g = Graph(graph_name)
    x = g.add_input("x", model.W.shape[1])
    z = g.add_affine("z", {x: model.W}, model.b)
    g.set_outputs([g.add_activation("y", z, "relu")])
    return g
