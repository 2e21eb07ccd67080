"""Piecewise affine (PWA) test functions and their datasets (the paper's §4 recovery task).

Each function is continuous with four affine pieces on the box ``[-1, 1]^2``, cut by two
crossing lines ``l_i(x) = a_i . x + b_i``::

    f(x) = c . x + c0 + k_1 ReLU(l_1(x)) + k_2 ReLU(l_2(x))

so a network with two ReLU units represents it exactly; piece ``p`` of a point is the
pattern ``2 * [l_1 > 0] + [l_2 > 0]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nn2mip.errors import ShapeError

BOX = (-1.0, 1.0)


@dataclass(frozen=True)
class PWAFunction:
    """``f(x) = c . x + c0 + sum_i k_i ReLU(a_i . x + b_i)`` on ``[-1, 1]^2``."""

    name: str
    lines: tuple  # ((a1, a2, b), ...): the region boundaries a . x + b = 0
    kinks: tuple  # k_i, the slope change across line i
    linear: tuple  # (c1, c2, c0)

    def _check(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != 2:
            raise ShapeError(f"PWA functions take points of shape (N, 2), got {x.shape}")
        return x

    def line_values(self, x) -> np.ndarray:
        """(N, n_lines): ``l_i(x)``."""
        x = self._check(x)
        A = np.array([ln[:2] for ln in self.lines])
        b = np.array([ln[2] for ln in self.lines])
        return x @ A.T + b

    def __call__(self, x) -> np.ndarray:
        """Values, shape (N,)."""
        x = self._check(x)
        c1, c2, c0 = self.linear
        lv = self.line_values(x)
        return c1 * x[:, 0] + c2 * x[:, 1] + c0 + np.maximum(lv, 0.0) @ np.asarray(self.kinks)

    def piece(self, x) -> np.ndarray:
        """(N,) int: the affine piece of each point (bit i set when ``l_i(x) > 0``)."""
        lv = self.line_values(x) > 0
        return (lv * (2 ** np.arange(lv.shape[1])[::-1])).sum(1)

    @property
    def n_pieces(self) -> int:
        return 2 ** len(self.lines)

    def sympy(self):
        """The function as a ``sympy.Piecewise`` in symbols ``x1, x2``."""
        import sympy as sp

        x1, x2 = sp.symbols("x1 x2")
        c1, c2, c0 = (sp.nsimplify(v) for v in self.linear)
        base = c1 * x1 + c2 * x2 + c0
        ls = [sp.nsimplify(a) * x1 + sp.nsimplify(b) * x2 + sp.nsimplify(c) for a, b, c in self.lines]
        pieces = []
        for p in range(self.n_pieces):
            bits = [(p >> (len(ls) - 1 - i)) & 1 for i in range(len(ls))]
            expr = base + sum(sp.nsimplify(k) * ln for k, ln, on in zip(self.kinks, ls, bits) if on)
            cond = sp.And(*[(ln > 0) if on else (ln <= 0) for ln, on in zip(ls, bits)])
            pieces.append((sp.expand(expr), cond))
        return sp.Piecewise(*pieces)


# Two hand-designed functions: slanted lines crossing inside the box, distinct slopes on all pieces.
FUNCTIONS = {
    "pwa1": PWAFunction("pwa1", lines=((1.0, 0.3, -0.1), (-0.4, 1.0, 0.2)), kinks=(1.5, -1.2),
                        linear=(0.5, -0.3, 0.2)),
    "pwa2": PWAFunction("pwa2", lines=((1.0, 1.0, 0.0), (1.0, -1.0, -0.3)), kinks=(-1.3, 1.6),
                        linear=(-0.2, 0.4, 0.1)),
}


def get_function(name: str) -> PWAFunction:
    if name not in FUNCTIONS:
        raise KeyError(f"unknown PWA function {name!r}; available: {', '.join(FUNCTIONS)}")
    return FUNCTIONS[name]


def sample(fn: PWAFunction | str, n: int = 1600, seed: int = 0):
    """``n`` points uniform on ``[-1, 1]^2`` and their values: ``(X (n, 2), Y (n, 1))`` float32."""
    fn = get_function(fn) if isinstance(fn, str) else fn
    rng = np.random.default_rng(seed)
    X = rng.uniform(*BOX, size=(n, 2))
    return X.astype(np.float32), fn(X)[:, None].astype(np.float32)


def grid(n: int = 201) -> np.ndarray:
    """An ``n x n`` grid over the box, shape (n*n, 2), row-major with x2 varying slowest."""
    t = np.linspace(*BOX, n)
    g1, g2 = np.meshgrid(t, t)
    return np.stack([g1.ravel(), g2.ravel()], axis=1)


def save_npz(path, fn: PWAFunction | str, n: int = 1600, seed: int = 0, force: bool = False):
    """Write a supervised dataset ``{X, Y}`` (what ``nn2mip sparsify`` reads for PWA)."""
    from nn2mip.fileio import atomic_path

    X, Y = sample(fn, n, seed)
    with atomic_path(path, force=force, suffix=".npz") as tmp:
        np.savez_compressed(tmp, X=X, Y=Y)
    return path
