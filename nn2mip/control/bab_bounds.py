"""Sound lower bounds of the planning cost over boxes of action sequences, batched in torch.

The branch-and-bound planner (:mod:`nn2mip.control.bab`) needs, for each of a batch of
*subdomains* (boxes ``f_lo <= f <= f_hi`` of the flattened plan ``f = (u_0, ..., u_{H-1})``),
a number that is provably below the cost of every plan in the box. This module computes it
from the IR of the dynamics model (any model :func:`nn2mip.lower` takes: MLPs, GNNs, torch
export programs), unrolled over the horizon with the initial window fixed:

* **Linear bounds through the unroll** (forward mode of the CROWN/DeepPoly relaxation that
  :mod:`nn2mip.passes.symbolic_bounds` runs backward): every unit carries a lower and an
  upper linear form in ``f``, ``A_lo f + c_lo <= v <= A_hi f + c_hi``, plus an interval.
  Affine nodes map forms exactly (positive weights take the lower form, negative the upper);
  an unstable ReLU with pre-activation interval ``[l, u]`` takes the chord ``u (z - l)/(u - l)``
  above and ``a z`` below (``a = 1`` if ``u > -l`` else 0). The forms of the predicted state
  become the next step's window, so correlations survive from step to step. Forward mode
  costs ``O(units x parents x free variables)`` per layer and step, the free variables being
  the ``t A`` actions planned so far (``H A`` at most), which is what makes thousands of
  subdomains a second affordable on a 768-ReLU model. All arithmetic is float64 by default.
* **The cost from the state forms**, per term (:data:`TERM_BOUNDS`, one entry per norm of
  :class:`~nn2mip.control.costs.Cost`; new terms, e.g. obstacle penalties, register there):
  each term ``w |e|`` (``e`` an entry of ``y_t - g`` or an action difference) is bounded
  below by its interval (``dist(0, [lo, hi])``) or by a linear piece valid everywhere
  (``e``'s lower form when ``e > 0`` at the box centre, ``-e``'s when ``e < 0``; for
  ``l2sq`` the tangent at the centre); the linear pieces of all terms are summed and
  minimised over the box exactly (``min of a sum >= sum of mins``, so this beats the
  intervals where the pieces are chosen), the rest add their interval bounds. ``linf`` uses
  intervals only.

At a point box every ReLU is stable, the forms are exact and the bound equals the cost (up to
float rounding); bounds are widened outward by ``1e-9`` relative to the summed magnitudes, and
never below 0 (every cost term is a non-negative weight times a norm).

A second linear bound back-substitutes the summed pieces through the whole unroll (CROWN, at the
forward pass's intervals: :meth:`HorizonBounds.backward`, one vector per box, cheap); the best of
intervals, forms and back-substitution is kept per box.

**alpha-CROWN** (``cost_lower_bound(..., alpha_iters=k)``): the back-substitution is a function
of the lower slope ``a`` of every unstable ReLU of every unrolled step (``a z <= relu(z)`` on
``[l, u]`` for any ``a`` in ``[0, 1]``) and of the cost's own linear pieces (``|e| >= p e`` for
any ``p`` in ``[-1, 1]``; ``e^2 >= 2 d e - d^2`` for any ``d``): every choice gives a sound bound.
:func:`optimise_bound` runs ``k`` projected Adam steps per box up the concretised bound from
CROWN's choice (half the steps on the slopes alone, then slopes and pieces together) and keeps
each box's best iterate, so the result is never below CROWN's. The pieces matter on large
models: over a wide box no entry of ``y_t - g`` has a known sign at the centre, CROWN's pieces are
all 0 and so is its bound, while tilted pieces certify one. The forward intervals stay as they are.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from nn2mip.errors import Nn2mipError, ShapeError
from nn2mip.ir import ID, RELU, Graph

_OUTWARD = 1e-9
#: the cost pieces' learning rate relative to the ReLU slopes' in alpha-CROWN (optimise_bound)
PIECE_LR = 1.0
#: alpha-CROWN stops a phase early after this many steps without any box's bound improving
STALL = 10


class UnsupportedCostError(Nn2mipError, ValueError):
    """A cost the branch-and-bound planner has no sound lower bound for."""


@dataclass
class Forms:
    """Batched linear bounds of a vector ``v`` (``k`` entries) in ``nf`` free variables, for
    ``B`` boxes: ``f @ Al + cl <= v <= f @ Au + cu`` and ``l <= v <= u`` on each box.
    ``Al, Au``: ``(B, nf, k)`` (free variables first: an affine layer is then one
    ``(B nf, m) @ (m, k)`` product); ``cl, cu, l, u``: ``(B, k)``."""

    Al: torch.Tensor
    cl: torch.Tensor
    Au: torch.Tensor
    cu: torch.Tensor
    l: torch.Tensor  # noqa: E741 - the interval's lower end, as in the IR
    u: torch.Tensor

    @classmethod
    def constant(cls, values: torch.Tensor, nf: int) -> "Forms":
        """Known values ``(B, k)``: zero coefficients."""
        b, k = values.shape
        z = values.new_zeros((b, nf, k))
        return cls(z, values, z, values, values, values)

    @classmethod
    def free(cls, f_lo: torch.Tensor, f_hi: torch.Tensor, start: int, size: int, nf: int) -> "Forms":
        """``v = f[start:start + size]`` over the boxes ``(B, nf)``."""
        b = f_lo.shape[0]
        A = f_lo.new_zeros((b, nf, size))
        idx = torch.arange(size, device=f_lo.device)
        A[:, start + idx, idx] = 1.0
        c = f_lo.new_zeros((b, size))
        return cls(A, c, A, c, f_lo[:, start:start + size], f_hi[:, start:start + size])

    def pad(self, nf: int) -> "Forms":
        """The same forms over ``nf`` free variables (the new ones with zero coefficients)."""
        extra = nf - self.Al.shape[1]
        if extra <= 0:
            return self
        pad = (0, 0, 0, extra)
        return Forms(torch.nn.functional.pad(self.Al, pad), self.cl, torch.nn.functional.pad(self.Au, pad),
                     self.cu, self.l, self.u)

    def cat(parts) -> "Forms":  # noqa: N805 - used as Forms.cat(list)
        parts = list(parts)
        return Forms(*(torch.cat([getattr(p, k) for p in parts], dim=2 if k[0] == "A" else 1)
                       for k in ("Al", "cl", "Au", "cu", "l", "u")))

    def slice(self, a: int, b: int) -> "Forms":
        return Forms(self.Al[:, :, a:b], self.cl[:, a:b], self.Au[:, :, a:b], self.cu[:, a:b], self.l[:, a:b],
                     self.u[:, a:b])


def concretize(A: torch.Tensor, c: torch.Tensor, f_lo: torch.Tensor, f_hi: torch.Tensor, upper: bool):
    """``min`` (or ``max`` with ``upper``) of ``f @ A + c`` over the boxes, widened outward
    (``A (B, nf, k)``, ``c (B, k)``)."""
    nf = A.shape[1]
    lo, hi = f_lo[:, :nf, None], f_hi[:, :nf, None]
    Aabs = A.abs()
    dev = torch.einsum("bn,bnk->bk", 0.5 * (hi - lo)[..., 0], Aabs)
    v = torch.einsum("bn,bnk->bk", 0.5 * (lo + hi)[..., 0], A) + c + (dev if upper else -dev)
    scale = torch.einsum("bn,bnk->bk", torch.maximum(lo.abs(), hi.abs())[..., 0], Aabs) + c.abs()
    eps = _OUTWARD * (1.0 + v.abs() + scale)
    return v + eps if upper else v - eps


class StepNet:
    """One step of the dynamics model (its IR graph) as torch tensors on ``device``, with the
    batched forward linear-bound propagation (:meth:`bound`) and plain evaluation (:meth:`forward`)."""

    def __init__(self, graph: Graph, *, device=None, dtype=torch.float64):
        self.device, self.dtype = torch.device(device or "cpu"), dtype
        t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dtype, device=self.device)  # noqa: E731
        self.inputs, start = [], 0
        for n in graph.inputs:
            s = graph.node(n)["size"]
            self.inputs.append((n, start, s))
            start += s
        self.input_size = start
        self.ops = []
        for n in graph.topo():
            d = graph.node(n)
            if d["op"] == "input":
                continue
            if d["op"] == "affine":
                ws = [(p, t(graph.weight(p, n))) for p in graph.parents(n)]
                self.ops.append(("affine", n, [(p, W, W.abs(), W.clamp(min=0), W.clamp(max=0)) for p, W in ws],
                                 t(d["bias"])))
            else:
                (p,) = graph.parents(n)
                k = np.asarray(d["kinds"])
                self.ops.append(("act", n, p, t(k == RELU).bool(), t(k == ID).bool()))
        self.outputs = list(graph.outputs)
        self.output_sizes = [graph.node(n)["size"] for n in self.outputs]
        self.output_size = sum(self.output_sizes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The graph's output on a batch ``x (B, input_size)`` (float, the IR's semantics)."""
        vals = {n: x[:, a:a + s] for n, a, s in self.inputs}
        for op in self.ops:
            if op[0] == "affine":
                _, n, ws, b = op
                vals[n] = b + sum(vals[p] @ W.T for p, W, *_ in ws)
            else:
                _, n, p, relu, ident = op
                z = vals[p]
                vals[n] = torch.where(relu, z.clamp(min=0), torch.where(ident, z, torch.zeros_like(z)))
        return torch.cat([vals[n] for n in self.outputs], dim=1)

    def bound(self, x: Forms, f_lo: torch.Tensor, f_hi: torch.Tensor, trace: dict | None = None) -> Forms:
        """Linear bounds of the output given linear bounds ``x`` of the input (module doc);
        ``trace`` (a dict) receives every activation's pre-activation interval, for :meth:`backward`."""
        vals = {n: x.slice(a, a + s) for n, a, s in self.inputs}
        for op in self.ops:
            if op[0] == "affine":
                _, n, ws, b = op
                Al = Au = None
                cl = cu = l = u = b  # noqa: E741
                for p, W, Wabs, Wp, Wn in ws:
                    v = vals[p]
                    # mid and half-difference of the two forms: W maps the mid exactly, |W| the
                    # difference (two (B nf, m) @ (m, k) products instead of four)
                    mid = (0.5 * (v.Al + v.Au)) @ W.T
                    half = (0.5 * (v.Au - v.Al)) @ Wabs.T
                    Al = mid - half if Al is None else Al + (mid - half)
                    Au = mid + half if Au is None else Au + (mid + half)
                    cl = cl + v.cl @ Wp.T + v.cu @ Wn.T
                    cu = cu + v.cu @ Wp.T + v.cl @ Wn.T
                    l = l + v.l @ Wp.T + v.u @ Wn.T  # noqa: E741
                    u = u + v.u @ Wp.T + v.l @ Wn.T
                l = torch.maximum(l, concretize(Al, cl, f_lo, f_hi, upper=False))  # noqa: E741
                u = torch.minimum(u, concretize(Au, cu, f_lo, f_hi, upper=True))
                vals[n] = Forms(Al, cl, Au, cu, l, torch.maximum(u, l))
            else:
                _, n, p, relu, ident = op
                vals[n] = _relax(vals[p], relu, ident)
                if trace is not None:
                    trace[n] = (vals[p].l, vals[p].u)
        return Forms.cat([vals[n] for n in self.outputs])

    def backward(self, L: torch.Tensor, trace: dict, alpha: dict | None = None):
        """Back-substitution of ``L @ output`` (``L (B, output_size)``) to the inputs through the
        relaxations at the intervals of ``trace`` (CROWN): ``(Lin (B, input_size), c (B,))`` with
        ``L @ output >= Lin @ input + c`` for every input whose activations stay in ``trace``'s intervals.
        One vector per box (no free-variable axis): far cheaper than :meth:`bound`. ``alpha``:
        activation node -> lower slopes ``(B, size)`` in ``[0, 1]`` for its unstable ReLUs
        (alpha-CROWN: any such slope is sound; elsewhere CROWN's choice stays)."""
        coef, a = {}, 0
        for n, size in zip(self.outputs, self.output_sizes):
            coef[n] = coef[n] + L[:, a:a + size] if n in coef else L[:, a:a + size]
            a += size
        const = L.new_zeros(L.shape[0])

        def add(p, M):
            coef[p] = coef[p] + M if p in coef else M

        for op in reversed(self.ops):  # topological order reversed: a node's children are done
            n = op[1]
            C = coef.pop(n, None)
            if C is None:
                continue
            if op[0] == "affine":
                _, _, ws, b = op
                const = const + C @ b
                for p, W, *_ in ws:
                    add(p, C @ W)
            else:
                _, _, p, relu, ident = op
                s, t, alpha_n = _slopes(*trace[n], relu, ident)
                if alpha is not None and n in alpha:
                    alpha_n = torch.where(_unstable(*trace[n], relu), alpha[n], alpha_n)
                Cp, Cn = C.clamp(min=0), C.clamp(max=0)  # positive: the lower relaxation; negative: the upper
                const = const + (Cn * t).sum(1)
                add(p, Cp * alpha_n + Cn * s)
        zeros = L.new_zeros((L.shape[0], 0))
        return torch.cat([coef.get(n, zeros.new_zeros((L.shape[0], size))) for n, _, size in self.inputs], 1), const


def _unstable(l, u, relu):  # noqa: E741
    """The ReLUs whose interval straddles 0 (the only ones with a free lower slope)."""
    return relu & (l < 0) & (u > 0)


def _slopes(l, u, relu, ident):  # noqa: E741
    """Per unit, the relaxation ``alpha z <= act(z) <= s z + t`` on ``[l, u]`` (module doc)."""
    active = ident | (relu & (l >= 0))
    unstable = _unstable(l, u, relu)
    width = torch.where(unstable, u - l, torch.ones_like(u))
    s = torch.where(unstable, u / width, active.to(u.dtype))  # upper slope
    t = torch.where(unstable, -s * l, torch.zeros_like(u))  # upper intercept
    alpha = torch.where(unstable, (u > -l).to(u.dtype), active.to(u.dtype))  # lower slope
    return s, t, alpha


def _relax(z: Forms, relu: torch.Tensor, ident: torch.Tensor) -> Forms:
    """Linear bounds of an activation layer's output (ReLU / ID / ZERO per unit)."""
    l, u = z.l, z.u  # noqa: E741
    s, t, alpha = _slopes(l, u, relu, ident)
    out_l = torch.where(relu, l.clamp(min=0), torch.where(ident, l, torch.zeros_like(l)))
    out_u = torch.where(relu, u.clamp(min=0), torch.where(ident, u, torch.zeros_like(u)))
    return Forms(z.Al * alpha[:, None], z.cl * alpha, z.Au * s[:, None], z.cu * s + t, out_l, out_u)


class HorizonBounds:
    """The dynamics unrolled over ``horizon`` steps from a fixed window: state forms per box.

    Args:
        step: the model's :class:`StepNet` (flat-window contract: ``h*S + h*A`` inputs, ``S`` outputs).
        horizon, state_dim, action_dim, history: the planning contract.
    """

    def __init__(self, step: StepNet, *, horizon: int, state_dim: int, action_dim: int, history: int = 1):
        self.step, self.H, self.S, self.A, self.h = step, int(horizon), int(state_dim), int(action_dim), int(history)
        if step.input_size != self.h * (self.S + self.A) or step.output_size != self.S:
            raise ShapeError(f"the dynamics model maps {step.input_size} inputs to {step.output_size} outputs, but "
                             f"history={self.h} x (state_dim={self.S} + action_dim={self.A}) -> state_dim={self.S} "
                             "is the contract")

    @property
    def nf(self) -> int:
        return self.H * self.A

    def states(self, states_hist, actions_hist, f_lo: torch.Tensor, f_hi: torch.Tensor) -> list[Forms]:
        """Forms of ``y_1 .. y_H`` over the boxes ``(B, H*A)``, each over all ``H*A`` variables."""
        return self.unroll(states_hist, actions_hist, f_lo, f_hi)[0]

    def unroll(self, states_hist, actions_hist, f_lo: torch.Tensor, f_hi: torch.Tensor):
        """``(states, traces)``: the forms of :meth:`states` and, per step, the activations'
        pre-activation intervals (for :meth:`backward`)."""
        b, dev, dt = f_lo.shape[0], f_lo.device, f_lo.dtype
        t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dt, device=dev)  # noqa: E731
        sh = t(states_hist).reshape(self.h, self.S)
        ah = t(actions_hist).reshape(-1, self.A)
        s_win = [Forms.constant(sh[i].expand(b, -1), self.A) for i in range(self.h)]
        a_win = [Forms.constant(ah[i].expand(b, -1), self.A) for i in range(ah.shape[0])]
        out, traces = [], []
        for k in range(self.H):
            nf = (k + 1) * self.A  # only the actions planned so far appear in step k's forms
            a_win = a_win + [Forms.free(f_lo, f_hi, k * self.A, self.A, nf)]
            x = Forms.cat([p.pad(nf) for p in s_win + a_win[-self.h:]])
            trace = {}
            y = self.step.bound(x, f_lo[:, :nf], f_hi[:, :nf], trace)
            out.append(y)
            traces.append(trace)
            s_win = (s_win + [y])[-self.h:]
            a_win = a_win[-(self.h - 1):] if self.h > 1 else []
        return [y.pad(self.nf) for y in out], traces

    def crown_slopes(self, traces) -> list[dict]:
        """CROWN's lower slopes at ``traces`` (:meth:`unroll`), per step a dict activation node ->
        ``(B, size)``: the starting point of alpha-CROWN (:meth:`backward`'s ``alphas``)."""
        out = []
        for trace in traces:
            d = {}
            for op in self.step.ops:
                if op[0] == "act" and op[1] in trace:
                    d[op[1]] = _slopes(*trace[op[1]], op[3], op[4])[2]
            out.append(d)
        return out

    def backward(self, lam, traces, states_hist, actions_hist, alphas=None):
        """Back-substitution of ``sum_t lam[t] @ y_{t+1}`` (``lam``: H tensors ``(B, S)`` or None)
        through the unrolled steps at the intervals of ``traces`` (:meth:`unroll`) down to the plan:
        ``(G (B, H*A), c (B,))`` with ``sum_t lam[t] @ y_{t+1} >= G @ f + c`` on the boxes.
        ``alphas``: per step the lower slopes of its unstable ReLUs (:meth:`crown_slopes`'s layout,
        values in ``[0, 1]``; None: CROWN's)."""
        ref = next(x for x in lam if x is not None)
        b, dev, dt = ref.shape[0], ref.device, ref.dtype
        t_ = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dt, device=dev)  # noqa: E731
        sh = t_(states_hist).reshape(self.h, self.S)
        ah = t_(actions_hist).reshape(-1, self.A)
        S, A, h = self.S, self.A, self.h
        G = ref.new_zeros((b, self.nf))
        const = ref.new_zeros(b)
        carry = [ref.new_zeros((b, S)) for _ in range(self.H)]  # coefficients on y_{k+1} from later windows
        for k in reversed(range(self.H)):
            L = carry[k] if lam[k] is None else carry[k] + lam[k]
            if not bool(L.any()):
                continue
            Lin, c = self.step.backward(L, traces[k], None if alphas is None else alphas[k])
            const = const + c
            for i in range(h):
                j = k - (h - 1) + i  # the window's i-th state is y_j, its i-th action u_j
                Ls, La = Lin[:, i * S:(i + 1) * S], Lin[:, h * S + i * A:h * S + (i + 1) * A]
                if j >= 1:
                    carry[j - 1] = carry[j - 1] + Ls
                else:
                    const = const + Ls @ sh[h - 1 + j]
                if j >= 0:
                    G[:, j * A:(j + 1) * A] += La
                else:
                    const = const + La @ ah[h - 1 + j]
        return G, const

    def rollout(self, states_hist, actions_hist, plans: torch.Tensor) -> torch.Tensor:
        """The IR's predicted states ``(B, H+1, S)`` under ``plans (B, H, A)`` (the bound's own model)."""
        b, dev, dt = plans.shape[0], plans.device, plans.dtype
        t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dt, device=dev)  # noqa: E731
        s_win = t(states_hist).reshape(self.h, self.S).expand(b, -1, -1)
        a_win = t(actions_hist).reshape(-1, self.A).expand(b, -1, -1)
        out = [s_win[:, -1]]
        for k in range(self.H):
            a_full = torch.cat([a_win, plans[:, k:k + 1]], dim=1)
            y = self.step.forward(torch.cat([s_win.reshape(b, -1), a_full.reshape(b, -1)], dim=1))
            out.append(y)
            s_win = torch.cat([s_win[:, 1:], y[:, None]], dim=1)
            a_win = a_full[:, 1:]
        return torch.stack(out, dim=1)


# ---- cost terms ---------------------------------------------------------------------------
@dataclass
class Terms:
    """Cost pieces of ``B`` boxes accumulated by the term bounders: ``lin_G f + lin_c`` (summed
    linear pieces, minimised jointly at the end) plus ``const`` (interval bounds of the other terms)."""

    G: torch.Tensor  # (B, nf)
    c: torch.Tensor  # (B,)
    const: torch.Tensor  # (B,)
    scale: torch.Tensor  # (B,) magnitude of what was summed, for the outward widening
    interval: torch.Tensor  # (B,) the sum of every term's interval bound (the fallback)


def abs_terms(terms: Terms, e: Forms, weight: torch.Tensor, centre: torch.Tensor, square: bool = False) -> "Pieces":
    """Add ``sum_k weight_k |e_k|`` (or ``weight_k e_k^2`` with ``square``) of expressions ``e``
    (``(B, K)`` forms) to ``terms``: per entry the better (at the box centre) of its interval
    bound and a linear piece (module doc). ``weight``: ``(K,)``, non-negative. Returns the
    pieces as a function of ``e`` (:class:`Pieces`), for back-substitution."""
    zero = torch.zeros_like(e.l)
    dist = torch.maximum(torch.maximum(e.l, -e.u), zero)  # dist(0, [l, u])
    interval = dist * dist if square else dist
    lo_c = (e.Al * centre[:, :, None]).sum(1) + e.cl  # the lower form at the centre
    hi_c = (e.Au * centre[:, :, None]).sum(1) + e.cu
    pos = lo_c > 0  # e > 0 near the centre: |e| >= e >= lower form
    neg = ~pos & (hi_c < 0)
    if square:
        # (e)^2 >= 2 d e - d^2 for any d; d > 0 takes e's lower form, d < 0 its upper form
        d = torch.where(pos, lo_c, torch.where(neg, hi_c, zero))
        G = torch.where(pos[:, None], 2 * d[:, None] * e.Al, 2 * d[:, None] * e.Au)
        c = torch.where(pos, 2 * d * e.cl, 2 * d * e.cu) - d * d
        val_c = d * d
    else:
        G = torch.where(pos[:, None], e.Al, -e.Au)
        c = torch.where(pos, e.cl, -e.cu)
        val_c = torch.where(pos, lo_c, -hi_c)
    use = (pos | neg) & (val_c > interval)
    w = weight.to(e.l.dtype)
    wl = torch.where(use, w, zero)
    terms.G = terms.G + (wl[:, None] * G).sum(2)
    terms.c = terms.c + (wl * c).sum(1)
    terms.const = terms.const + (torch.where(use, zero, w * interval)).sum(1)
    terms.interval = terms.interval + (w * interval).sum(1)
    terms.scale = terms.scale + (w * (e.l.abs() + e.u.abs() + c.abs())).sum(1)
    # the same pieces as a function of e itself, for back-substitution: sum lam e + lam_c. An
    # entry whose interval bound is 0 (and so adds nothing) gets a piece too, at slope 0: as
    # sound, equal at the start, and alpha-CROWN may tilt it (Pieces)
    free = use | (interval <= 0)
    if square:
        return Pieces(torch.where(free, w, zero), torch.where(use, d, zero), 0.5 * (e.u - e.l), True)
    return Pieces(torch.where(free, w, zero), torch.where(use, torch.where(pos, 1.0, -1.0).to(w.dtype), zero),
                  None, False)


@dataclass
class Pieces:
    """The linear lower pieces of ``sum_k w_k |e_k|`` (or ``w_k e_k^2``) that a bounder adds, as a
    function of a parameter ``p (B, K)`` in :attr:`range`: ``|e| >= p e`` for any ``p`` in
    ``[-1, 1]`` (l1); ``e^2 >= 2 d e - d^2`` for any ``d = p0 + half p`` (l2sq, the tangent at ``d``).
    ``p0`` is the bounder's own choice (:func:`abs_terms`: the sign or the tangent at the box centre,
    0 where the interval is chosen); alpha-CROWN optimises ``p`` from there."""

    w: torch.Tensor  # (B, K): the weight where the entry has a piece, else 0
    p0: torch.Tensor  # (B, K): the starting parameter (l1: the slope; l2sq: the tangent point)
    half: torch.Tensor | None  # (B, K): l2sq's step scale (half the entry's interval)
    square: bool

    def start(self) -> torch.Tensor:
        """The free parameter at the bounder's choice (l1: the slope; l2sq: 0, the offset of ``d``)."""
        return self.p0.clone() if not self.square else torch.zeros_like(self.p0)

    @property
    def range(self) -> tuple[float, float]:
        # l2sq: any tangent point is sound; two half-widths either side of the start are enough
        return (-2.0, 2.0) if self.square else (-1.0, 1.0)

    def lam(self, p: torch.Tensor):
        """``(lam (B, K), lam_c (B,))``: the pieces are ``lam @ e + lam_c``."""
        if self.square:
            d = self.p0 + self.half * p
            return self.w * 2 * d, -(self.w * d * d).sum(1)
        return self.w * p, self.w.new_zeros(self.w.shape[0])


def _l1(terms, e, w, centre):
    return abs_terms(terms, e, w, centre)


def _l2sq(terms, e, w, centre):
    return abs_terms(terms, e, w, centre, square=True)


def _linf(terms, e, w, centre):
    """``w_t max_i |e_i|`` per step: the largest interval bound (``e`` holds one step's entries)."""
    dist = torch.maximum(torch.maximum(e.l, -e.u), torch.zeros_like(e.l))
    terms.const = terms.const + w[0] * dist.amax(1)
    terms.interval = terms.interval + w[0] * dist.amax(1)
    terms.scale = terms.scale + w[0] * (e.l.abs() + e.u.abs()).amax(1)
    return None


#: ``norm -> bounder(terms, e, weights, centre)`` for the goal term of one step: ``e`` the forms
#: of ``y_t - goal`` ``(B, S)``, ``weights`` ``(S,)`` (the step's weight per entry). A new cost
#: term registers its bounder here (sound: it must only add lower bounds of its value). It returns
#: None, or ``(lam (B, S), lam_c (B,))`` when the linear pieces it added to ``terms.G, terms.c``
#: are ``lam @ e + lam_c`` with ``e``'s forms substituted (then they are also back-substituted),
#: or a :class:`Pieces` (the same pieces as a function of parameters alpha-CROWN may move).
TERM_BOUNDS = {"l1": _l1, "l2sq": _l2sq, "linf": _linf}


def check_cost(cost) -> None:
    """Refuse a cost with no sound lower bound here (naming what is supported)."""
    from nn2mip.control.costs import Cost

    if type(cost) is not Cost:
        raise UnsupportedCostError(f"the branch-and-bound planner bounds nn2mip.control.costs.Cost only, got "
                                   f"{type(cost).__name__}: its torch cost may differ from Cost's; register a "
                                   "bounder in nn2mip.control.bab_bounds.TERM_BOUNDS and use a plain Cost")
    if cost.norm not in TERM_BOUNDS:
        raise UnsupportedCostError(f"no lower bound for norm {cost.norm!r}; the branch-and-bound planner bounds "
                                   f"{', '.join(TERM_BOUNDS)}")
    w = np.asarray(cost.step_weights, float)
    if np.any(w < 0) or cost.terminal_weight < 0 or cost.action_weight < 0:
        raise UnsupportedCostError("the branch-and-bound planner needs non-negative step, terminal and action "
                                   "weights (a negative weight rewards distance: the bound would not be sound)")


def cost_lower_bound(cost, states: list[Forms], goal, f_lo: torch.Tensor, f_hi: torch.Tensor,
                     action_dim: int, backward=None, slopes: list[dict] | None = None, alpha_iters: int = 0,
                     alpha_lr: float = 0.3, alpha_pieces: bool = True, alpha_deadline: float | None = None):
    """A :class:`CostBound`: lower bounds ``(B,)`` of ``cost`` over the boxes ``(B, nf)`` from the
    forms of ``y_1 .. y_H`` (:meth:`HorizonBounds.states`), a sensitivity per free variable and a
    candidate plan. ``backward``: ``lam -> (G, c)`` (:meth:`HorizonBounds.backward` at the unroll's
    traces): the summed linear pieces are then also back-substituted through the unroll as one
    function of the states (CROWN), usually much tighter than composing the states' own forms;
    the best of the three bounds (intervals, forms, back-substitution) is kept.

    alpha-CROWN: with ``alpha_iters > 0`` and ``slopes`` (:meth:`HorizonBounds.crown_slopes` at
    the same traces; ``backward`` then takes ``(lam, alphas)``), the lower slopes of the unstable
    ReLUs of every step are free parameters in ``[0, 1]``, started at ``slopes`` and moved by
    ``alpha_iters`` projected Adam steps (learning rate ``alpha_lr``) up the concretised
    back-substituted bound (:func:`optimise_bound`); with ``alpha_pieces`` the goal terms' linear
    pieces move too (:class:`Pieces`: the slope of ``|e|`` in ``[-1, 1]``, the tangent point of
    ``e^2``; entries the intervals bounded by 0 start at slope 0). Per box the best iterate's
    bound is kept, so the result is never below CROWN's and every iterate is sound. The forward
    intervals (the relaxations' ``[l, u]``) are not re-derived. ``alpha_deadline``: a
    ``time.perf_counter()`` time after which no further step starts."""
    b, nf = f_lo.shape
    dt, dev = f_lo.dtype, f_lo.device
    horizon = len(states)
    g = torch.as_tensor(np.asarray(goal, float), dtype=dt, device=dev)
    w = cost.weights(horizon)
    centre = 0.5 * (f_lo + f_hi)
    zero = f_lo.new_zeros(b)
    terms = Terms(f_lo.new_zeros((b, nf)), zero, zero.clone(), zero.clone(), zero.clone())
    bounder = TERM_BOUNDS[cost.norm]
    influence = f_lo.new_zeros((b, nf))
    lam = [None] * horizon
    pieces = [None] * horizon  # per step, the goal term's Pieces (parameters alpha-CROWN may move)
    back_ok = backward is not None
    back_G, back_c = f_lo.new_zeros((b, nf)), zero.clone()
    for t, y in enumerate(states):
        if w[t] == 0:
            continue
        e = Forms(y.Al, y.cl - g, y.Au, y.cu - g, y.l - g, y.u - g)
        got = bounder(terms, e, torch.full((y.l.shape[1],), float(w[t]), dtype=dt, device=dev), centre)
        if got is None:
            back_ok = False  # this term's pieces are not linear in the state: no back-substitution
        elif isinstance(got, Pieces):
            pieces[t] = got
            lam[t] = got.lam(got.start())[0]
        else:
            lam[t] = got[0]
            back_c = back_c + got[1] - got[0] @ g  # lam @ (y - g) + lam_c
        influence = influence + w[t] * (0.5 * (y.Al + y.Au)).abs().sum(2)
    if cost.action_weight:
        # the action terms |u_t[i] - u_t[j]| (or |u_t[i]|): exact linear forms of the free variables
        pairs = cost.action_diff
        rows = []
        for t in range(nf // action_dim):
            if pairs is None:
                rows += [(t * action_dim + i, None) for i in range(action_dim)]
            else:
                rows += [(t * action_dim + i, t * action_dim + j) for i, j in pairs]
        E = f_lo.new_zeros((len(rows), nf))
        for r, (i, j) in enumerate(rows):
            E[r, i] += 1.0
            if j is not None:
                E[r, j] -= 1.0
        A = E.T.expand(b, -1, -1)
        c = f_lo.new_zeros((b, len(rows)))
        e = Forms(A, c, A, c, concretize(A, c, f_lo, f_hi, False), concretize(A, c, f_lo, f_hi, True))
        pa = abs_terms(terms, e, torch.full((len(rows),), float(cost.action_weight), dtype=dt, device=dev), centre)
        la, lc = pa.lam(pa.start())  # exact forms in f: kept at the bounder's choice
        back_G, back_c = back_G + la @ E, back_c + lc
    widen = lambda v, scale: v - _OUTWARD * (1.0 + v.abs() + scale)  # noqa: E731 - float rounding
    lin = widen(concretize(terms.G[:, :, None], terms.c[:, None], f_lo, f_hi, upper=False)[:, 0] + terms.const,
                terms.scale)
    # the chosen pieces may lose to the intervals over the whole box: keep the better bound. The
    # interval sum adds non-negative terms of already widened intervals: its own rounding is relative
    lb = torch.maximum(lin, widen(terms.interval, terms.interval))
    G = terms.G
    if back_ok and any(x is not None for x in lam):
        steps = [t for t in range(horizon) if pieces[t] is not None]

        def back_bound(alphas=None, ps=None):
            lam_t, c = list(lam), back_c
            for t in steps:  # the pieces at their parameters: lam @ (y - g) + lam_c
                lam_t[t], lc = pieces[t].lam(pieces[t].start() if ps is None else ps[t])
                c = c + lc - lam_t[t] @ g
            Gb, cb = backward(lam_t) if alphas is None else backward(lam_t, alphas)
            Gb, cb = Gb + back_G, cb + c
            blin = widen(concretize(Gb[:, :, None], cb[:, None], f_lo, f_hi, upper=False)[:, 0] + terms.const,
                         terms.scale + cb.abs())
            return blin, Gb

        if alpha_iters > 0 and slopes is not None:
            # the parameters: every step's ReLU slopes in [0, 1], then (alpha_pieces) with the cost's
            # pieces too. Two phases: moving the pieces from the start slows the slopes' progress
            # on small models (24-ReLU pushing at H = 10), while on large ones the pieces are what
            # lifts the root from 0 (every entry's sign unknown at the centre: no piece to start)
            groups = [(v, 0.0, 1.0) for d in slopes for v in d.values()]
            n_alpha = len(groups)

            def bound_of(values):
                it = iter(values)
                alphas = [{k: next(it) for k in d} for d in slopes]
                ps = {t: next(it) for t in steps} if len(values) > n_alpha else None
                return back_bound(alphas, ps)

            first = alpha_iters - alpha_iters // 2 if alpha_pieces and steps else alpha_iters
            if alpha_pieces and steps and not any(bool(lam[t].any()) for t in steps):
                first = 0  # no piece at the start anywhere (wide boxes): the slopes alone cannot move the bound
            blin, Gb, last = optimise_bound(bound_of, groups, first, alpha_lr, alpha_deadline)  # 0: the start's
            if first < alpha_iters and (alpha_deadline is None or time.perf_counter() < alpha_deadline):
                groups = [(v, 0.0, 1.0) for v in last[:n_alpha]]
                groups += [(pieces[t].start(), *pieces[t].range, alpha_lr * PIECE_LR) for t in steps]
                lb2, G2, _ = optimise_bound(bound_of, groups, alpha_iters - first, alpha_lr, alpha_deadline)
                Gb = torch.where((lb2 > blin)[:, None], G2, Gb)
                blin = torch.maximum(blin, lb2)
        else:
            blin, Gb = back_bound()
        G = torch.where((blin > lin)[:, None], Gb, G)
        lb = torch.maximum(lb, blin)
    lb = lb.clamp(min=0.0)  # every term is a non-negative weight times a norm (check_cost)
    # the corner minimising the summed linear pieces: a candidate plan (exact where the model is linear)
    corner = torch.where(G > 0, f_lo, torch.where(G < 0, f_hi, centre))
    return CostBound(lb, G.abs() + influence, corner)


def optimise_bound(bound, groups: list, iters: int, lr: float = 0.3, deadline: float | None = None):
    """alpha-CROWN's loop: ``bound(values) -> (lb (B,), G (B, nf))`` is maximised per box over the
    parameters ``values`` (one tensor per ``(start, low, high)`` of ``groups``, started at
    ``start``: CROWN's slopes, the cost's own pieces) by ``iters`` steps of Adam on ``sum(lb)``
    (the boxes do not interact: each box's parameters follow its own bound's gradient), each step
    projected onto ``[low, high]`` (where every value gives a sound bound). Returns the best
    ``(lb, G)`` seen per box over the ``iters + 1`` evaluations (the first is the start's), detached,
    and the last parameters (a start for a further phase). Stops early after :data:`STALL` steps in
    which no box's bound improved, or once ``time.perf_counter()`` passes ``deadline``."""
    leaves = [v.detach().clone().requires_grad_(True) for v, *_ in groups]
    rates = [g[3] if len(g) > 3 else lr for g in groups]  # a group may carry its own learning rate
    # Adam by hand (ascent): torch.optim's first construction in a process takes seconds here
    m = [torch.zeros_like(v) for v in leaves]
    s = [torch.zeros_like(v) for v in leaves]
    b1, b2, eps = 0.9, 0.999, 1e-8
    best_lb = best_G = None
    stall = 0
    for i in range(iters + 1):
        last = i == iters or not leaves
        with torch.enable_grad() if not last else torch.no_grad():
            lb, G = bound(leaves)
        if best_lb is None:
            best_lb, best_G = lb.detach().clone(), G.detach().clone()
        else:
            better = lb.detach() > best_lb
            gain = float((lb.detach() - best_lb).clamp(min=0).sum())
            best_lb = torch.where(better, lb.detach(), best_lb)
            best_G = torch.where(better[:, None], G.detach(), best_G)
            # converged: no box gained over the last STALL steps (relative to the bounds' size)
            stall = stall + 1 if gain <= 1e-6 * (1.0 + float(best_lb.abs().sum())) else 0
            if stall >= STALL:
                break
        if deadline is not None and time.perf_counter() >= deadline:
            break
        if last:
            break
        if not lb.requires_grad:
            break
        grads = torch.autograd.grad(lb.sum(), leaves, allow_unused=True)
        with torch.no_grad():
            for j, (v, gr, (_, low, high, *_)) in enumerate(zip(leaves, grads, groups)):
                if gr is None:
                    continue
                m[j].mul_(b1).add_(gr, alpha=1 - b1)
                s[j].mul_(b2).addcmul_(gr, gr, value=1 - b2)
                step = rates[j] * (m[j] / (1 - b1 ** (i + 1))) / ((s[j] / (1 - b2 ** (i + 1))).sqrt() + eps)
                v.add_(step).clamp_(low, high)  # the projection: every value there gives a sound relaxation
    return best_lb, best_G, [v.detach() for v in leaves]


@dataclass
class CostBound:
    """What :func:`cost_lower_bound` returns per box: ``lb`` ``(B,)`` the sound lower bound;
    ``sensitivity`` ``(B, nf)`` how much each free variable moves the bounds (for branching);
    ``corner`` ``(B, nf)`` the box corner minimising the linear part of the bound (a candidate plan)."""

    lb: torch.Tensor
    sensitivity: torch.Tensor
    corner: torch.Tensor
