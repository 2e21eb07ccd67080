"""Random IR graphs and random torch Sequentials for the pass tests.

Tests draw them through the session fixture ``gen`` and hypothesis' ``st.data()``
(a conftest cannot be imported by name under ``--import-mode=importlib``).
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from hypothesis import strategies as st
from torch import nn

from nn2mip.frontends.torch_sequential import lower as lower_sequential
from nn2mip.ir import Graph
from nn2mip.pipeline import random_points
from nn2mip.sparsify import FixedGate as Gate  # per-unit kinds, as the sparsifier makes


def _kinds(rng, size, mode):
    if mode == "relu":
        return np.zeros(size, int)
    if mode == "id":
        return np.ones(size, int)
    p = rng.dirichlet([1.0, 1.0, 1.0])
    return rng.choice(3, size=size, p=p)


def _weights(rng, rows, cols, density):
    W = rng.normal(size=(rows, cols)) / np.sqrt(max(cols, 1))
    if density < 1.0:
        W *= rng.random((rows, cols)) < density
    return W


def build_ir(seed, in_size, widths, mode="mixed", skips=0.0, density=1.0, affine_skips=True, extra_output=False):
    """A random IR graph: input -> [affine -> act]* -> affine output, with optional skips."""
    rng = np.random.default_rng(seed)
    g = Graph("rand")
    lo = rng.uniform(-2, 0.5, in_size)
    hi = lo + rng.uniform(0.05, 3, in_size)
    g.add_input("x", in_size, lo, hi)
    earlier, cur = ["x"], "x"
    for k, w in enumerate(widths):
        weights = {cur: _weights(rng, w, g.node(cur)["size"], density)}
        for e in earlier:
            if e != cur and rng.random() < skips and (affine_skips or g.op(e) != "affine"):
                weights[e] = _weights(rng, w, g.node(e)["size"], 0.5)
        h = g.add_affine(f"h{k}", weights, rng.normal(size=w) * 0.5)
        a = g.add_activation(f"a{k}", h, _kinds(rng, w, mode))
        earlier += [h, a]
        cur = a
    out_size = int(rng.integers(1, 5))
    weights = {cur: _weights(rng, out_size, g.node(cur)["size"], density)}
    for e in earlier:
        if e != cur and rng.random() < skips and (affine_skips or g.op(e) != "affine"):
            weights[e] = _weights(rng, out_size, g.node(e)["size"], 0.5)
    g.add_affine("out", weights, rng.normal(size=out_size))
    g.set_outputs(["out", cur] if extra_output and cur != "x" else ["out"])
    return g


def build_torch(seed, in_size, widths, mode="mixed"):
    """A random nn.Sequential of Linear and gated activations (plus a plain ReLU/Identity)."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed % (2**31))
    layers, prev = [], in_size
    for w in widths:
        layers.append(nn.Linear(prev, w))
        kinds = _kinds(rng, w, mode)
        if mode == "relu" and rng.random() < 0.5:
            layers.append(nn.ReLU())
        elif mode == "id" and rng.random() < 0.5:
            layers.append(nn.Identity())
        else:
            layers.append(Gate(kinds))
        prev = w
    layers.append(nn.Linear(prev, int(rng.integers(1, 5))))
    net = nn.Sequential(*layers).double()
    return net


@st.composite
def ir_graphs(draw, modes=("mixed", "relu", "id"), max_width=64, max_depth=4, skips=True, affine_skips=True):
    seed = draw(st.integers(0, 2**32 - 1))
    in_size = draw(st.integers(1, 8))
    widths = draw(st.lists(st.integers(1, max_width), min_size=1, max_size=max_depth))
    mode = draw(st.sampled_from(modes))
    skip = draw(st.sampled_from([0.0, 0.3])) if skips else 0.0
    density = draw(st.sampled_from([1.0, 0.5, 0.15]))
    extra = draw(st.booleans()) if skips else False
    return build_ir(seed, in_size, widths, mode, skip, density, affine_skips, extra)


@st.composite
def torch_graphs(draw, modes=("mixed", "relu", "id"), max_width=64, max_depth=4):
    """``(net, graph)``: a random Sequential and its lowering with random input bounds."""
    seed = draw(st.integers(0, 2**32 - 1))
    in_size = draw(st.integers(1, 8))
    widths = draw(st.lists(st.integers(1, max_width), min_size=1, max_size=max_depth))
    mode = draw(st.sampled_from(modes))
    net = build_torch(seed, in_size, widths, mode)
    g = lower_sequential(net)
    rng = np.random.default_rng(seed + 1)
    lo = rng.uniform(-2, 0.5, in_size)
    g.set_input_bounds(lo, lo + rng.uniform(0.05, 3, in_size))
    return net, g


def points(graph, n=128, seed=1):
    """Random points inside the input bounds, plus the box corners' extremes."""
    return random_points(graph, n=n, seed=seed)


def assert_same_function(before, after, pts, rtol=1e-7, atol=1e-7):
    y0, y1 = before.evaluate(pts), after.evaluate(pts)
    assert y0.shape == y1.shape
    np.testing.assert_allclose(y1, y0, rtol=rtol, atol=atol)


@pytest.fixture(scope="session")
def gen():
    return types.SimpleNamespace(ir_graphs=ir_graphs, torch_graphs=torch_graphs, build_ir=build_ir,
                                 build_torch=build_torch, points=points, same=assert_same_function,
                                 Gate=Gate)
