"""Smooth activations as piecewise-linear interpolants with a stated maximum error.

tanh, sigmoid, softplus and SiLU have no exact MIP encoding. Only when asked
(``nn2mip.compile(model, input_bounds=..., approximate={"tanh": 0.01})``) does a frontend
replace such a unit by the piecewise-linear *interpolant* of the function over the unit's
pre-activation bound interval ``[l, u]``, with breakpoints placed so that
``max |f(x) - pwl(x)| <= tol`` on ``[l, u]``. The interpolant is then encoded exactly, as a
sum of ReLUs of shifted pre-activations (exact for any continuous piecewise-linear function)::

    pwl(x) = f(l) + s_0 (x - l) + sum_k (s_k - s_{k-1}) relu(x - b_k)

with ``b_k`` the interior breakpoints and ``s_k`` the slope of piece ``k``; each ReLU is
unstable on ``[l, u]`` and costs one binary. Everything downstream (bounds passes, big-M,
the other formulations) is the ReLU machinery.

Breakpoints (:func:`grid`): per layer one grid over the union of its units' intervals. The
grid contains the function's inflection points, so every cell lies where ``f`` is convex or
concave; there the chord error of a cell ``[a, b]`` is attained where ``f'(x)`` equals the
chord's slope (found by bisection, :func:`chord_error`) and grows with ``b``, so each cell is
made as wide as ``tol`` allows by bisection (greedy, left to right). A unit uses the grid
points inside its own interval plus its ends: a chord over a sub-interval of a convex cell
is closer to ``f`` than the cell's chord, so the bound holds for every unit. The realised
error of each unit is computed again segment by segment (:func:`realised_error`) and
recorded in ``graph.meta["approximations"]``, which ``nn2mip inspect`` prints.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from nn2mip.errors import Nn2mipError

#: the activations that ``approximate=`` accepts, by key
KINDS = ("tanh", "sigmoid", "softplus", "silu")
#: the most pieces one layer's grid may have (a tolerance needing more is refused)
MAX_PIECES = 20_000


class ApproximationError(Nn2mipError, ValueError):
    """A bad ``approximate=`` spec, or an activation that cannot be approximated (unbounded)."""


# ---------------------------------------------------------------------------- the functions
def _sig(x):
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(x, float)))  # overflow-free logistic


def _silu_inflection() -> float:
    # f'' = s'(x) (2 + x (1 - 2 s(x))): even in x, one root on (2, 3)
    lo, hi = 2.0, 3.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if 2.0 + mid * (1.0 - 2.0 * float(_sig(mid))) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


_SILU_X = _silu_inflection()


@dataclass(frozen=True)
class Function:
    """A smooth activation: value, derivative, and inflection points (sorted)."""

    name: str
    beta: float = 1.0

    def f(self, x):
        x = np.asarray(x, float)
        if self.name == "tanh":
            return np.tanh(x)
        if self.name == "sigmoid":
            return _sig(x)
        if self.name == "softplus":
            return np.logaddexp(0.0, self.beta * x) / self.beta
        return x * _sig(x)  # silu

    def df(self, x):
        x = np.asarray(x, float)
        if self.name == "tanh":
            return 1.0 - np.tanh(x) ** 2
        if self.name == "sigmoid":
            s = _sig(x)
            return s * (1.0 - s)
        if self.name == "softplus":
            return _sig(self.beta * x)
        s = _sig(x)
        return s * (1.0 + x * (1.0 - s))

    @property
    def inflections(self) -> tuple:
        return {"tanh": (0.0,), "sigmoid": (0.0,), "softplus": (), "silu": (-_SILU_X, _SILU_X)}[self.name]

    def convex_at(self, x: float) -> bool:
        """Whether ``f`` is convex around ``x`` (not an inflection point)."""
        if self.name in ("tanh", "sigmoid"):
            return x < 0
        if self.name == "softplus":
            return True
        return abs(x) < _SILU_X


def function(kind: str, beta: float = 1.0) -> Function:
    if kind not in KINDS:
        raise ApproximationError(f"unknown smooth activation {kind!r}; approximate= takes {', '.join(KINDS)}")
    return Function(kind, float(beta))


# ---------------------------------------------------------------------------- errors of chords
def chord_error(fn: Function, a, b, convex) -> np.ndarray:
    """``max |f(x) - chord(x)|`` over ``[a, b]`` (arrays) for cells where ``f`` is convex
    (``convex`` True) or concave: the extremum sits where ``f'`` equals the chord's slope."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    convex = np.broadcast_to(np.asarray(convex, bool), a.shape)
    fa, fb = fn.f(a), fn.f(b)
    width = b - a
    safe = np.where(width > 0, width, 1.0)
    m = np.where(width > 0, (fb - fa) / safe, 0.0)
    lo, hi = a.copy(), b.copy()
    for _ in range(60):  # f' is monotone on the cell: increasing where convex
        mid = 0.5 * (lo + hi)
        up = fn.df(mid) < m
        go_right = np.where(convex, up, ~up)
        lo, hi = np.where(go_right, mid, lo), np.where(go_right, hi, mid)
    x = 0.5 * (lo + hi)
    err = np.abs(fn.f(x) - (fa + m * (x - a)))
    return np.where(width > 0, err, 0.0)


def grid(fn: Function, lo: float, hi: float, tol: float) -> np.ndarray:
    """Breakpoints covering ``[lo, hi]`` whose chords are each within ``tol`` of ``f``: the ends,
    the inflection points inside, and greedy cells of maximal width in between."""
    return _grid(fn, float(lo), float(hi), float(tol)).copy()


@functools.lru_cache(maxsize=64)  # a model's layers and a test's repeated builds share grids
def _grid(fn: Function, lo: float, hi: float, tol: float) -> np.ndarray:
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ApproximationError(f"a {fn.name} interval must be finite, got [{lo}, {hi}]")
    if hi <= lo:
        return np.array([lo, hi]) if hi == lo else np.array([lo])
    stops = [lo] + [p for p in fn.inflections if lo < p < hi] + [hi]
    points = [lo]
    for p, q in zip(stops[:-1], stops[1:]):
        convex = fn.convex_at(0.5 * (p + q))
        a = p
        while a < q:
            if float(chord_error(fn, a, q, convex)) <= tol:
                points.append(q)
                break
            left, right = a, q  # chord_error(a, left) <= tol < chord_error(a, right)
            for _ in range(6):  # a vector of candidate ends per round: the bracket shrinks 64x
                cand = np.linspace(left, right, 65)[1:-1]
                ok = chord_error(fn, np.full(cand.size, a), cand, convex) <= tol  # monotone in the end
                k = int(ok.sum())
                left, right = (cand[k - 1] if k else left), (cand[k] if k < cand.size else right)
            if left <= a:  # no progress at float precision
                raise ApproximationError(f"tolerance {tol:g} is too small for {fn.name} near {a:.6g}")
            points.append(left)
            a = left
            if len(points) > MAX_PIECES:
                raise ApproximationError(
                    f"approximating {fn.name} over [{lo:.4g}, {hi:.4g}] within {tol:g} needs more than "
                    f"{MAX_PIECES} pieces; raise the tolerance or tighten the input bounds")
    return np.asarray(points, float)


# ---------------------------------------------------------------------------- per-unit interpolants
@dataclass
class Interpolant:
    """The piecewise-linear interpolants of one layer's units.

    Unit ``i`` has breakpoints ``points[i]`` (its interval's ends first and last); its pwl is
    ``value0[i] + slope0[i] (x - lo[i]) + sum_k jumps[i][k] relu(x - points[i][1 + k])``.
    """

    fn: Function
    tol: float
    lo: np.ndarray
    hi: np.ndarray
    points: list
    value0: np.ndarray
    slope0: np.ndarray
    jumps: list
    errors: np.ndarray  # the realised max error per unit

    @property
    def relus(self) -> int:
        """ReLUs (one binary each) the encoding needs."""
        return int(sum(j.size for j in self.jumps))

    @property
    def pieces(self) -> int:
        return int(sum(max(p.size - 1, 1) for p in self.points))

    @property
    def max_error(self) -> float:
        return float(self.errors.max()) if self.errors.size else 0.0

    def __call__(self, x) -> np.ndarray:
        """The interpolants on a batch ``x`` of shape (N, units)."""
        x = np.atleast_2d(np.asarray(x, float))
        y = self.value0 + self.slope0 * (x - self.lo)
        for i, (p, j) in enumerate(zip(self.points, self.jumps)):
            if j.size:
                y[:, i] += np.maximum(x[:, i:i + 1] - p[1:-1][None, :], 0.0) @ j
        return y

    def range(self):
        """``(min, max)`` per unit of the interpolant over its interval (attained at breakpoints)."""
        vals = [self.fn.f(p) for p in self.points]
        return np.array([v.min() for v in vals]), np.array([v.max() for v in vals])


def interpolate(fn: Function, lo, hi, tol: float) -> Interpolant:
    """The interpolants of ``fn`` over the unit intervals ``[lo[i], hi[i]]`` within ``tol``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    bad = ~(np.isfinite(lo) & np.isfinite(hi))
    if bad.any():
        raise ApproximationError(f"units {np.flatnonzero(bad)[:10].tolist()} have an infinite bound")
    g = grid(fn, float(lo.min()), float(hi.max()), tol) if lo.size else np.zeros(0)
    points, jumps, v0, s0 = [], [], np.zeros(lo.size), np.zeros(lo.size)
    for i, (a, b) in enumerate(zip(lo.tolist(), hi.tolist())):
        inner = g[(g > a) & (g < b)]
        # drop a grid point within rounding distance of an end: a near-empty piece, no gain
        inner = inner[(inner - a > 1e-12 * (1 + abs(a))) & (b - inner > 1e-12 * (1 + abs(b)))]
        p = np.concatenate([[a], inner, [b]]) if b > a else np.array([a, a])
        fp = fn.f(p)
        dp = np.diff(p)
        slopes = np.diff(fp) / np.where(dp > 0, dp, 1.0) * (dp > 0)
        points.append(p)
        v0[i], s0[i] = fp[0], slopes[0]
        jumps.append(np.diff(slopes))
    return Interpolant(fn, float(tol), lo, hi, points, v0, s0, jumps, realised_errors(fn, points))


def realised_errors(fn: Function, points: list) -> np.ndarray:
    """Per unit, the largest chord error over the segments between its ``points``: the
    interpolant's max error (all segments at once)."""
    if not points:
        return np.zeros(0)
    a = np.concatenate([p[:-1] for p in points])
    b = np.concatenate([p[1:] for p in points])
    owner = np.repeat(np.arange(len(points)), [p.size - 1 for p in points])
    cross = np.zeros(a.size, bool)
    for q in fn.inflections:  # grid() never makes a segment across one; be exact if a caller does
        cross |= (a < q) & (q < b)
    mid = 0.5 * (a + b)
    convex = np.array([fn.convex_at(m) for m in mid.tolist()], bool)
    err = chord_error(fn, a, b, convex)
    for k in np.flatnonzero(cross).tolist():
        err[k] = realised_error(fn, np.array([a[k], b[k]]))
    out = np.zeros(len(points))
    np.maximum.at(out, owner, err)
    return out


def realised_error(fn: Function, points: np.ndarray) -> float:
    """The largest chord error over the segments between ``points`` (each within a convex or
    concave part of ``f``, as :func:`grid` makes them): the interpolant's max error."""
    a, b = points[:-1], points[1:]
    if a.size == 0:
        return 0.0
    # a segment may straddle an inflection only if the unit's interval is one grid cell's
    # sub-interval, which never contains one; split at inflections anyway, to be exact
    errs = []
    for lo_, hi_ in zip(a.tolist(), b.tolist()):
        stops = [lo_] + [q for q in fn.inflections if lo_ < q < hi_] + [hi_]
        if len(stops) == 2:
            errs.append(float(chord_error(fn, lo_, hi_, fn.convex_at(0.5 * (lo_ + hi_)))))
        else:  # dense evaluation for a chord across an inflection (not produced by grid)
            x = np.linspace(lo_, hi_, 20001)
            m = (fn.f(hi_) - fn.f(lo_)) / (hi_ - lo_)
            errs.append(float(np.max(np.abs(fn.f(x) - (fn.f(lo_) + m * (x - lo_))))))
    return max(errs)


# ---------------------------------------------------------------------------- the approximate= spec
@dataclass
class Approximate:
    """A checked ``approximate=`` spec: ``tolerances`` maps an activation (:data:`KINDS`) to its
    maximum error; ``input_bounds`` the model's input box, which the intervals come from."""

    tolerances: dict
    input_bounds: tuple | None = None

    def tolerance(self, kind: str) -> float | None:
        return self.tolerances.get(kind)


def as_spec(approximate, input_bounds=None) -> Approximate | None:
    """Check an ``approximate=`` value: None, a dict ``{"tanh": 0.01, ...}``, a string
    ``"tanh=0.01,sigmoid=0.01"`` (the CLI form), or an :class:`Approximate`.

    Raises ApproximationError for an unknown key or a tolerance that is not a finite number > 0.
    """
    if approximate is None:
        return None
    if isinstance(approximate, Approximate):
        if input_bounds is not None and approximate.input_bounds is None:
            return Approximate(dict(approximate.tolerances), input_bounds)
        return approximate
    if isinstance(approximate, str):
        approximate = parse(approximate)
    if not isinstance(approximate, dict):
        raise ApproximationError(f"approximate= takes a dict like {{'tanh': 0.01}} (activation -> maximum "
                                 f"error), got {type(approximate).__name__}")
    if not approximate:
        raise ApproximationError("approximate= is empty; name the activations, e.g. {'tanh': 0.01}")
    out = {}
    for key, tol in approximate.items():
        k = str(key).lower()
        if k not in KINDS:
            raise ApproximationError(f"approximate= has key {key!r}; the smooth activations it approximates are "
                                     f"{', '.join(KINDS)}")
        try:
            t = float(tol)
        except (TypeError, ValueError):
            raise ApproximationError(f"approximate[{key!r}] must be a number (the maximum error), "
                                     f"got {tol!r}") from None
        if not (math.isfinite(t) and t > 0):
            raise ApproximationError(f"approximate[{key!r}] = {tol!r}: the maximum error must be a finite "
                                     "number > 0")
        out[k] = t
    return Approximate(out, input_bounds)


def parse(text: str) -> dict:
    """``"tanh=0.01,sigmoid=0.02"`` -> ``{"tanh": 0.01, "sigmoid": 0.02}`` (the CLI's form)."""
    out = {}
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise ApproximationError(f"--approximate entry {part!r} is not NAME=TOL (e.g. tanh=0.01); "
                                     f"names: {', '.join(KINDS)}")
        k, v = part.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def refusal(kind: str) -> str:
    """Why a smooth activation is refused without ``approximate=``, and how to ask for it."""
    return (f"is a smooth nonlinear activation ({kind}), which has no exact MIP encoding; nn2mip replaces it "
            f"by a piecewise-linear interpolant with a stated maximum error only when asked: "
            f"approximate={{'{kind}': 0.01}} (CLI: --approximate {kind}=0.01), with input_bounds")


def report_lines(graph) -> list[str]:
    """One line per approximated layer of ``graph.meta["approximations"]`` (for ``inspect``)."""
    lines = []
    for r in getattr(graph, "meta", {}).get("approximations", []):
        lines.append(f"  {r['node']:<24} {r['op']:<8} {r['units']:>5} units  tol {r['tolerance']:.3g}  "
                     f"max error {r['max_error']:.3g}  pieces {r['pieces']}  relus {r['relus']}  "
                     f"on [{r['interval'][0]:.3g}, {r['interval'][1]:.3g}]")
    return lines
