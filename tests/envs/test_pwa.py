"""The PWA test functions: continuity, four affine pieces, data, sympy form."""

import numpy as np
import pytest
import sympy as sp

from nn2mip.envs import pwa


@pytest.mark.parametrize("name", list(pwa.FUNCTIONS))
def test_four_distinct_affine_pieces_that_meet_continuously(name):
    fn = pwa.get_function(name)
    G = pwa.grid(81)
    y, piece = fn(G), fn.piece(G)
    assert sorted(np.unique(piece)) == [0, 1, 2, 3]  # both lines cross inside the box
    coefs = []
    for p in range(4):
        pts = G[piece == p]
        A = np.c_[pts, np.ones(len(pts))]
        c, res, *_ = np.linalg.lstsq(A, y[piece == p], rcond=None)
        assert np.allclose(A @ c, y[piece == p], atol=1e-10)  # affine on each piece
        coefs.append(c)
    assert min(np.abs(a - b).max() for i, a in enumerate(coefs) for b in coefs[i + 1:]) > 0.1
    # continuous: tiny steps never jump
    x = np.random.default_rng(0).uniform(-1, 1, (500, 2))
    assert np.max(np.abs(fn(x + 1e-7) - fn(x))) < 1e-5


@pytest.mark.parametrize("name", list(pwa.FUNCTIONS))
def test_sympy_form_matches_numeric(name):
    fn = pwa.get_function(name)
    expr = fn.sympy()
    x1, x2 = sp.symbols("x1 x2")
    f = sp.lambdify((x1, x2), expr, "numpy")
    pts = np.random.default_rng(1).uniform(-1, 1, (200, 2))
    assert np.allclose(f(pts[:, 0], pts[:, 1]), fn(pts), atol=1e-12)


def test_samples_are_uniform_deterministic_and_shaped(tmp_path):
    X, Y = pwa.sample("pwa1", 1600, seed=3)
    assert X.shape == (1600, 2) and Y.shape == (1600, 1) and X.dtype == np.float32
    assert X.min() >= -1 and X.max() <= 1 and abs(X.mean()) < 0.05
    X2, _ = pwa.sample("pwa1", 1600, seed=3)
    assert np.array_equal(X, X2)
    path = pwa.save_npz(tmp_path / "d.npz", "pwa2", n=50)
    with np.load(path) as f:
        assert f["X"].shape == (50, 2) and f["Y"].shape == (50, 1)
    with pytest.raises(FileExistsError):
        pwa.save_npz(tmp_path / "d.npz", "pwa2", n=50)
    with pytest.raises(KeyError, match="available"):
        pwa.get_function("nope")
