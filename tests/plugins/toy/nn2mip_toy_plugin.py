"""A third-party plugin, as a package would ship it: a frontend for :class:`ToyAffine`
models, a pass (``toy_mark``), a planner (``toy_zero``) and a task (``toy_push``)."""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from nn2mip.envs.registry import TaskSpec
from nn2mip.ir import Graph
from nn2mip.pipeline import Pass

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


@dataclass
class ToyMark(Pass):
    """Counts its runs in ``graph.meta[tag]`` and changes nothing else."""

    name: ClassVar[str] = "toy_mark"
    bounds_only: ClassVar[bool] = True
    tag: str = "toy_mark"

    def run(self, graph):
        graph.meta[self.tag] = graph.meta.get(self.tag, 0) + 1
        return graph, False


class ToyZeroPlanner:
    """Plans all-zero actions (built by nn2mip.control.factory.make_planner like the samplers)."""

    def __init__(self, model, *, horizon, action_dim, time_budget=None, seed=0, **kw):
        self.horizon, self.action_dim, self.time_budget = horizon, action_dim, time_budget

    def plan(self, history, goal):
        return np.zeros((self.horizon, self.action_dim))


TOY_PUSH = TaskSpec("toy_push", "nn2mip.envs.push_t:PushTEnv", 123, 5, 12, doc="Push-T under another name")
