"""Affine pieces read from the IR: exact on a hand-built 2-ReLU model of a known PWA function."""

import numpy as np
import sympy as sp
import torch

import nn2mip
from nn2mip.envs import pwa
from nn2mip.sparsify import SparseMLP
from nn2mip.sparsify.regions import affine_pieces, pattern_codes, region_agreement, to_sympy


def exact_model(fn):
    """SparseMLP(2, 1, [4]) computing fn exactly: 2 ReLU units for the lines, 2 ID units for x."""
    m = SparseMLP(2, 1, [4])
    lin1, gate, lin2 = m[0], m[1], m[2]
    with torch.no_grad():
        lin1.weight.copy_(torch.tensor([list(fn.lines[0][:2]), list(fn.lines[1][:2]), [1.0, 0.0], [0.0, 1.0]]))
        lin1.bias.copy_(torch.tensor([fn.lines[0][2], fn.lines[1][2], 0.0, 0.0]))
        lin2.weight.copy_(torch.tensor([[fn.kinks[0], fn.kinks[1], fn.linear[0], fn.linear[1]]]))
        lin2.bias.fill_(fn.linear[2])
    gate.fix([0, 1], "relu")
    gate.fix([2, 3], "id")
    return m.eval()


def test_pieces_of_an_exact_model_are_the_true_pieces():
    fn = pwa.get_function("pwa1")
    m = exact_model(fn)
    # random points: grid points on a boundary line may fall either side in float32
    G = np.random.default_rng(0).uniform(-1, 1, (5000, 2))
    with torch.no_grad():
        assert np.allclose(m(torch.as_tensor(G, dtype=torch.float32)).numpy()[:, 0], fn(G), atol=1e-5)
    g = nn2mip.lower(m, input_bounds=(-np.ones(2), np.ones(2)))
    assert g.summary().binaries == 2
    pieces = affine_pieces(g)
    assert len(pieces) == 4
    codes = pattern_codes(g, G)
    # same bit convention as the true function (line 1 = MSB): agreement 1 with the identity mapping
    agree, mapping = region_agreement(fn.piece(G), codes)
    assert agree == 1.0 and mapping == {0: 0, 1: 1, 2: 2, 3: 3}
    for p in pieces:
        pts = G[codes == int("".join(map(str, p.pattern)), 2)]
        assert np.allclose(pts @ p.A.T + p.c, fn(pts)[:, None], atol=1e-5)
    expr = to_sympy(pieces, points=G, digits=6)
    assert isinstance(expr, sp.Piecewise) and len(expr.args) == 4
    f = sp.lambdify(sp.symbols("x1 x2"), expr, "numpy")
    assert np.allclose(f(G[:, 0], G[:, 1]), fn(G), atol=1e-4)


def test_region_agreement_matches_pieces_optimally():
    ref = np.array([0, 0, 1, 1, 2, 2, 3, 3])
    found = np.array([5, 5, 7, 7, 6, 6, 8, 9])  # relabelled; one point in a fifth piece
    agree, mapping = region_agreement(ref, found)
    assert agree == 7 / 8
    assert mapping[5] == 0 and mapping[7] == 1 and mapping[6] == 2
    assert region_agreement(ref, np.zeros(8, int))[0] == 2 / 8
