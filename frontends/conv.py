"""Convolution and pooling as sparse matrices, shared by the frontends (:mod:`.torch_export`,
:mod:`.onnx`).

A convolution or an average pooling of a tensor ``(N, C, *spatial)`` is a linear map of its
flattened (C-order, NCHW: torch's ``flatten``) entries; :func:`conv_matrix` and
:func:`avg_pool_matrix` build that map as a ``scipy.sparse`` CSR array with one entry per
(output, kernel tap) pair inside the input, so a 3x3 kernel on a 28x28 image costs 9 entries a
row, never a 784-wide dense row. Max pooling is not linear: :func:`pool_windows` gives its
windows (flat input indices per output), which become an IR ``max`` node. Padding follows
torch and ONNX: zeros for convolutions, excluded elements for max pooling, and for average
pooling counted or not (``count_include_pad``). Every builder is checked against torch's and
onnxruntime's own ops in ``tests/frontends/test_conv.py``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def out_size(n: int, k: int, s: int, lo: int, hi: int, d: int = 1, ceil_mode: bool = False) -> int:
    """Output length of a sliding window (torch's and ONNX's rule, ``ceil_mode`` included: the
    last window must start inside the input or its left padding)."""
    span = d * (k - 1) + 1
    num = n + lo + hi - span
    out = (-(-num // s) if ceil_mode else num // s) + 1
    if ceil_mode and (out - 1) * s >= n + lo:
        out -= 1
    return max(int(out), 0)


def _taps_1d(n: int, k: int, s: int, lo: int, hi: int, d: int, ceil_mode: bool):
    """Per output position its window's input positions (``(out, k)``, -1 outside the input)
    and how many window positions lie in the input plus padding (the count_include_pad divisor)."""
    m = out_size(n, k, s, lo, hi, d, ceil_mode)
    pos = np.arange(m)[:, None] * s - lo + np.arange(k)[None, :] * d
    in_pad = (pos < n + hi).sum(1)  # positions left of the input are padding, always counted
    inside = (pos >= 0) & (pos < n)
    return np.where(inside, pos, -1), in_pad, m


def _select_1d(taps: np.ndarray, n: int):
    """The 0/1 matrix ``(out, n)`` with a one where an output's window reads an input."""
    r, j = np.nonzero(taps >= 0)
    return sp.csr_array((np.ones(r.size), (r, taps[r, j])), shape=(taps.shape[0], n))


def _kron_all(mats):
    out = mats[0]
    for M in mats[1:]:
        out = sp.kron(out, M, format="csr")
    return sp.csr_array(out)


def _per_dim(x, d: int, name: str):
    """An int or a sequence broadcast to ``d`` spatial dimensions."""
    v = [int(x)] * d if np.ndim(x) == 0 else [int(a) for a in x]
    if len(v) == 1 and d > 1:
        v = v * d
    if len(v) != d:
        raise ValueError(f"{name} has {len(v)} entries for {d} spatial dimensions")
    return v


def conv_matrix(in_shape, weight, stride=1, pad_lo=0, pad_hi=None, dilation=1, groups: int = 1):
    """The convolution of one sample ``(C, *spatial)`` by ``weight`` ``(C_out, C / groups, *k)``
    (cross-correlation, as torch and ONNX define it; zero padding ``pad_lo`` before and
    ``pad_hi`` after each spatial dimension): ``(A, out_shape)`` with ``A`` the CSR matrix
    ``(prod(out_shape), prod(in_shape))``."""
    weight = np.asarray(weight, dtype=float)
    C, spatial = int(in_shape[0]), [int(s) for s in in_shape[1:]]
    d = len(spatial)
    cout, cg, *k = weight.shape
    if len(k) != d:
        raise ValueError(f"a {len(k)}-d kernel on a {d}-d input")
    if C != cg * groups or cout % groups:
        raise ValueError(f"{C} input channels, {cout} output channels and groups={groups} do not fit a "
                         f"weight of shape {weight.shape}")
    s, lo, dil = _per_dim(stride, d, "stride"), _per_dim(pad_lo, d, "padding"), _per_dim(dilation, d, "dilation")
    hi = lo if pad_hi is None else _per_dim(pad_hi, d, "padding")
    taps = [_taps_1d(spatial[i], k[i], s[i], lo[i], hi[i], dil[i], False) for i in range(d)]
    out_sp = [t[2] for t in taps]
    # one entry per (output channel, output position, input channel of the group, kernel tap)
    grids = np.meshgrid(np.arange(cout), *[np.arange(m) for m in out_sp], np.arange(cg),
                        *[np.arange(kk) for kk in k], indexing="ij", sparse=True)
    co, outs, ci_g, ks = grids[0], grids[1:1 + d], grids[1 + d], grids[2 + d:]
    full = np.broadcast_shapes(*[g.shape for g in grids])
    pos = [taps[i][0][outs[i], ks[i]] for i in range(d)]
    valid = np.ones(full, bool)
    for p in pos:
        valid &= p >= 0
    ci = (co // (cout // groups)) * cg + ci_g
    val = np.broadcast_to(weight[(co, ci_g) + tuple(ks)], full)
    keep = valid & (val != 0)
    row = np.ravel_multi_index(tuple(np.broadcast_to(a, full)[keep] for a in (co, *outs)), (cout, *out_sp))
    col = np.ravel_multi_index(tuple(np.broadcast_to(a, full)[keep] for a in (ci, *pos)), (C, *spatial))
    A = sp.csr_array((val[keep], (row, col)), shape=(cout * int(np.prod(out_sp)), C * int(np.prod(spatial))))
    A.sum_duplicates()
    return A, (cout, *out_sp)


def _window_params(in_shape, kernel, stride, pad_lo, pad_hi, dilation):
    """A pooling window's parameters per spatial dimension: ``(C, spatial, d, kernel, stride,
    pad_lo, pad_hi, dilation)``; the stride defaults to the kernel (torch's and ONNX's rule)."""
    C, spatial = int(in_shape[0]), [int(s) for s in in_shape[1:]]
    d = len(spatial)
    k = _per_dim(kernel, d, "kernel_size")
    s = k if stride is None or (np.ndim(stride) and len(stride) == 0) else _per_dim(stride, d, "stride")
    lo = _per_dim(pad_lo, d, "padding")
    hi = lo if pad_hi is None else _per_dim(pad_hi, d, "padding")
    return C, spatial, d, k, s, lo, hi, _per_dim(dilation, d, "dilation")


def avg_pool_matrix(in_shape, kernel, stride=None, pad_lo=0, pad_hi=None, ceil_mode: bool = False,
                    count_include_pad: bool = True, divisor_override=None, dilation=1):
    """Average pooling of one sample ``(C, *spatial)``: ``(A, out_shape)``, ``A`` CSR. The
    divisor is the window's size within input plus padding (``count_include_pad``), within the
    input alone (otherwise), or ``divisor_override``."""
    C, spatial, d, k, s, lo, hi, dil = _window_params(in_shape, kernel, stride, pad_lo, pad_hi, dilation)
    mats, div_in, div_pad, out_sp = [], [], [], []
    for i in range(d):
        taps, in_pad, m = _taps_1d(spatial[i], k[i], s[i], lo[i], hi[i], dil[i], ceil_mode)
        mats.append(_select_1d(taps, spatial[i]))
        div_in.append((taps >= 0).sum(1))
        div_pad.append(in_pad)
        out_sp.append(m)
    P = _kron_all(mats)
    if divisor_override:
        div = np.full(P.shape[0], float(divisor_override))
    else:
        parts = div_pad if count_include_pad else div_in
        div = parts[0].astype(float)
        for v in parts[1:]:
            div = np.outer(div, v).ravel()
    P = sp.csr_array(sp.diags_array(1.0 / np.maximum(div, 1)) @ P)
    return sp.csr_array(sp.kron(sp.eye_array(C), P, format="csr")), (C, *out_sp)


def adaptive_avg_pool_matrix(in_shape, output_size):
    """Adaptive average pooling of one sample ``(C, *spatial)`` to ``output_size`` (torch's windows
    ``[floor(i n / m), ceil((i + 1) n / m))``; ``None`` keeps a dimension): ``(A, out_shape)``."""
    C, spatial = int(in_shape[0]), [int(s) for s in in_shape[1:]]
    d = len(spatial)
    out = [spatial[i] if o is None else int(o) for i, o in enumerate(
        [output_size] * d if np.ndim(output_size) == 0 and output_size is not None else list(output_size))]
    mats = []
    for n, m in zip(spatial, out):
        i = np.arange(m)
        start, end = (i * n) // m, -((-(i + 1) * n) // m)
        r = np.repeat(i, end - start)
        j = np.concatenate([np.arange(a, b) for a, b in zip(start, end)])
        w = np.repeat(1.0 / (end - start), end - start)
        mats.append(sp.csr_array((w, (r, j)), shape=(m, n)))
    return sp.csr_array(sp.kron(sp.eye_array(C), _kron_all(mats), format="csr")), (C, *out)


def pool_windows(in_shape, kernel, stride=None, pad_lo=0, pad_hi=None, dilation=1, ceil_mode: bool = False):
    """Max-pooling windows of one sample ``(C, *spatial)``: ``(ptr, idx, out_shape)``, window ``i``
    (in C order over ``out_shape``) being the flat input indices ``idx[ptr[i]:ptr[i+1]]``
    (padding is never the max, so it is left out)."""
    C, spatial, d, k, s, lo, hi, dil = _window_params(in_shape, kernel, stride, pad_lo, pad_hi, dilation)
    mats, out_sp = [], []
    for i in range(d):
        taps, _, m = _taps_1d(spatial[i], k[i], s[i], lo[i], hi[i], dil[i], ceil_mode)
        mats.append(_select_1d(taps, spatial[i]))
        out_sp.append(m)
    P = sp.csr_array(sp.kron(sp.eye_array(C), _kron_all(mats), format="csr"))
    P.sort_indices()
    if np.any(np.diff(P.indptr) == 0):
        raise ValueError("a max-pooling window lies entirely in the padding")
    return P.indptr.astype(np.int64), P.indices.astype(np.int64), (C, *out_sp)


def batched(A, n: int):
    """A per-sample matrix applied to each of ``n`` samples (block diagonal)."""
    return A if n == 1 else sp.csr_array(sp.kron(sp.eye_array(n), A, format="csr"))
