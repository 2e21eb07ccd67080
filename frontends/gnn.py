"""Frontend for :class:`nn2mip.models.gnn.InteractionGNN`: lower the GNN for N objects.

A GNN has one set of weights but its computation depends on N: there are N (N - 1)
object-object edge instances, N pusher-edge instances and N node instances. The lowering
unrolls them: every instance gets its own IR units (copies of the shared weights), so
every unit has its own bounds and, in the MIP, its own binary. The graph has

* one input node ``x`` with the model's flat layout for N objects
  (``h * (2N + 4)`` numbers: positions oldest first, then pushes oldest first);
* per ordered pair ``j -> i``: ``edge{j}>{i}/lin{k}``, ``edge{j}>{i}/act{k}`` (hidden layers);
* per object ``i``: ``agg{i}`` — the sum aggregation, one affine node whose parents are the
  last hidden layers of all edges into ``i`` (the edge MLP's output layer folded in);
  ``push{i}/...`` and ``push{i}/effect`` (the pusher edge); ``node{i}/...`` (node MLP);
  ``out{i}`` = the object's next position (residual skip from ``x``);
* outputs ``[out0, ..., out{N-1}]``, i.e. the flat next positions (2N).

The receiver-relative geometry (``y_k[j] - p_i``, ``s_k - p_i``), the position
normalisation and the constant per-object features are folded into the first affine
layer of each instance; the output normalisation into ``out{i}``. The bound passes
(``nn2mip.passes.default_passes()``) then work per instance: an edge between two objects
that are provably far apart can have all its ReLUs stable and so no binaries.

``nn2mip.lower(gnn, input_bounds, n_objects=N)`` and
``nn2mip.compile(gnn, horizon=H, state_dim=2N, action_dim=4, n_objects=N, ...)`` reach
:func:`lower_gnn` through this frontend.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

import nn2mip
from nn2mip.errors import ShapeError, UnsupportedModelError
from nn2mip.ir import Graph
from nn2mip.models.gnn import InteractionGNN, unit_kinds

name = "gnn"
ACTION_DIM = 4


def accepts(model) -> bool:
    return isinstance(model, InteractionGNN)


def lower(model, **options) -> Graph:
    """Frontend entry point: :func:`lower_gnn` with the options ``nn2mip.lower`` forwards."""
    return lower_gnn(model, **options)


# ---------------------------------------------------------------------------- helpers
def _np64(t: torch.Tensor) -> np.ndarray:
    return t.detach().to(torch.float64).cpu().numpy()


def _mlp_layers(mlp: nn.Sequential, where: str):
    """``[(W, b, kinds_after or None)]`` of ``Linear, act, ..., Linear`` (float64)."""
    mods = list(mlp)
    layers, i = [], 0
    while i < len(mods):
        lin = mods[i]
        if not isinstance(lin, nn.Linear):
            raise UnsupportedModelError(f"{where}[{i}] is a {type(lin).__name__} where a Linear was expected; "
                                        "an InteractionGNN MLP is Linear, activation, ..., Linear")
        W = _np64(lin.weight)
        b = _np64(lin.bias) if lin.bias is not None else np.zeros(W.shape[0])
        kinds = None
        if i + 1 < len(mods):
            kinds = unit_kinds(mods[i + 1], lin.out_features)
            i += 1
        layers.append((W, b, kinds))
        i += 1
    if layers[-1][2] is not None:
        raise UnsupportedModelError(f"{where} ends with an activation; its last layer must be a Linear")
    return layers


def _add_form(acc: dict, parent: str, W: np.ndarray) -> None:
    acc[parent] = acc[parent] + W if parent in acc else W


def _mlp_instance(graph: Graph, prefix: str, inputs: list, const: np.ndarray, layers):
    """Add one instance of an MLP whose input vector is ``sum_p A_p @ v_p + const``.

    ``inputs`` lists ``(parent node, A_p)``. Hidden layers become ``prefix/lin{k}`` and
    ``prefix/act{k}`` nodes; the output layer is returned as a linear form
    ``({parent: W}, bias)`` so the caller can fold it into an aggregation or skip.
    """
    weights, bias = {}, const
    for parent, A in inputs:
        _add_form(weights, parent, A)
    for k, (W, b, kinds) in enumerate(layers):
        form = {p: W @ A for p, A in weights.items()}
        fbias = W @ bias + b
        if kinds is None:
            return form, fbias
        lin = graph.add_affine(f"{prefix}/lin{k}", form, fbias)
        act = graph.add_activation(f"{prefix}/act{k}", lin, kinds)
        weights, bias = {act: np.eye(W.shape[0])}, np.zeros(W.shape[0])
    raise AssertionError("unreachable: the last layer has no activation")


def _resolve_n(model, n_objects, state_dim) -> int:
    if n_objects is None and state_dim is not None:
        if int(state_dim) % 2:
            raise ShapeError(f"an InteractionGNN state is 2 numbers per object; state_dim={state_dim} is odd")
        n_objects = int(state_dim) // 2
    if n_objects is None:
        raise ShapeError("lowering an InteractionGNN needs the number of objects: pass n_objects=N "
                         "(e.g. nn2mip.lower(gnn, bounds, n_objects=3) or nn2mip.compile(gnn, ..., n_objects=3))")
    n = int(n_objects)
    if n < 1:
        raise ShapeError(f"n_objects must be >= 1, got {n_objects}")
    if state_dim is not None and int(state_dim) != 2 * n:
        raise ShapeError(f"state_dim={state_dim} disagrees with n_objects={n} (an object state is 2 numbers)")
    return n


# ---------------------------------------------------------------------------- lowering
def lower_gnn(model, n_objects: int | None = None, features=None, *, state_dim: int | None = None,
              action_dim: int | None = None, history: int | None = None, name_: str | None = None,
              **_ignored) -> Graph:
    """Lower an :class:`~nn2mip.models.gnn.InteractionGNN` for ``n_objects`` objects.

    Args:
        model: the GNN (its gated units lower with their evaluation-mode kinds).
        n_objects: N; inferred from ``state_dim`` (= 2N) when only that is given.
        features: (N, feature_dim) constant per-object features; default the model's stored ones.
        state_dim, action_dim, history: checked against the model when given (the
            compiler forwards them to every frontend).
        name_: graph name (default ``gnn_N{N}``).
        _ignored: options other frontends use.

    Returns:
        an :class:`~nn2mip.ir.Graph` with one input ``x`` of size ``h (2N + 4)`` and outputs
        ``out0..out{N-1}`` (2 units each), without bounds: pass ``input_bounds`` to
        ``nn2mip.lower`` so the passes can make units stable.
    """
    if not isinstance(model, InteractionGNN):
        raise UnsupportedModelError(f"the gnn frontend lowers nn2mip.models.gnn.InteractionGNN, got "
                                    f"{type(model).__name__}")
    n = _resolve_n(model, n_objects, state_dim)
    h, E, F = model.history, model.effect_dim, model.feature_dim
    if action_dim is not None and int(action_dim) != ACTION_DIM:
        raise ShapeError(f"an InteractionGNN action is a push (start, end) = 4 numbers; got action_dim={action_dim}")
    if history is not None and int(history) != h:
        raise ShapeError(f"history={history} disagrees with the model's history={h}")
    feats = model.features_for(n, features)
    if feats.dim() != 2:
        raise ShapeError("features for lowering are constants shared by the whole horizon: shape (N, F), "
                         f"got {tuple(feats.shape)}")
    feats = _np64(feats)
    inv = 1.0 / _np64(model.pos_std)
    pos_mean = _np64(model.pos_mean)
    d_std, d_mean = _np64(model.delta_std), _np64(model.delta_mean)
    edge_l = _mlp_layers(model.edge_mlp, "edge_mlp")
    push_l = _mlp_layers(model.pusher_mlp, "pusher_mlp")
    node_l = _mlp_layers(model.node_mlp, "node_mlp")

    D = model.input_dim(n, h)

    def pos(k, i):  # index of object i's x coordinate at window step k
        return k * 2 * n + 2 * i

    def act(k):  # index of push k's start x
        return h * 2 * n + ACTION_DIM * k

    cur = {i: pos(h - 1, i) for i in range(n)}

    def rel(A, row, col, i):
        """Row ``row``, ``row+1`` of A: (x[col:col+2] - p_i) / pos_std."""
        for a in range(2):
            A[row + a, col + a] += inv[a]
            A[row + a, cur[i] + a] -= inv[a]

    def act_rel(A, row, i):  # [s_k - p_i, e_k - p_i for k]: 4h rows
        for k in range(h):
            rel(A, row + 4 * k, act(k), i)
            rel(A, row + 4 * k + 2, act(k) + 2, i)

    def own_hist(A, row, i):  # [y_k[i] - p_i for k < t]: 2(h-1) rows
        for k in range(h - 1):
            rel(A, row + 2 * k, pos(k, i), i)

    graph = Graph(name_ or f"gnn_N{n}")
    x = graph.add_input("x", D)
    outputs = []
    for i in range(n):
        # object-object edges j -> i, summed into agg{i}
        agg_w, agg_b = {}, np.zeros(E)
        for j in range(n):
            if j == i:
                continue
            A, c = np.zeros((model.edge_in, D)), np.zeros(model.edge_in)
            for k in range(h):
                rel(A, 2 * k, pos(k, j), i)
            act_rel(A, 2 * h, i)
            o = 6 * h
            c[o:o + F], c[o + F:o + 2 * F] = feats[i], feats[j]
            form, b = _mlp_instance(graph, f"edge{j}>{i}", [(x, A)], c, edge_l)
            for p, W in form.items():
                _add_form(agg_w, p, W)
            agg_b = agg_b + b
        agg = graph.add_affine(f"agg{i}", agg_w, agg_b) if n > 1 else None

        # pusher edge -> i
        A, c = np.zeros((model.pusher_in, D)), np.zeros(model.pusher_in)
        act_rel(A, 0, i)
        own_hist(A, 4 * h, i)
        c[4 * h + 2 * (h - 1):] = feats[i]
        form, b = _mlp_instance(graph, f"push{i}", [(x, A)], c, push_l)
        push = graph.add_affine(f"push{i}/effect", form, b)

        # node i: [own history, features, (absolute position), agg, pusher effect]
        A, c = np.zeros((model.node_in, D)), np.zeros(model.node_in)
        own_hist(A, 0, i)
        o = 2 * (h - 1)
        c[o:o + F] = feats[i]
        o += F
        if model.absolute:
            for a in range(2):
                A[o + a, cur[i] + a] = inv[a]
                c[o + a] = -pos_mean[a] * inv[a]
            o += 2
        inputs = [(x, A)]
        if agg is not None:
            S = np.zeros((model.node_in, E))
            S[o:o + E] = np.eye(E)
            inputs.append((agg, S))
        P = np.zeros((model.node_in, E))
        P[o + E:o + 2 * E] = np.eye(E)
        inputs.append((push, P))
        form, b = _mlp_instance(graph, f"node{i}", inputs, c, node_l)

        # out{i} = p_i + delta_std * d_i + delta_mean
        weights = {p: d_std[:, None] * W for p, W in form.items()}
        sel = np.zeros((2, D))
        sel[0, cur[i]], sel[1, cur[i] + 1] = 1.0, 1.0
        _add_form(weights, x, sel)
        outputs.append(graph.add_affine(f"out{i}", weights, d_std * b + d_mean))
    graph.set_outputs(outputs)
    return graph


# ---------------------------------------------------------------------------- reports
def _xy_bounds(bounds, D: int):
    """Every input coordinate alternates x, y (positions and push points): tile per-axis bounds."""
    lo, hi = bounds
    lo = np.broadcast_to(np.asarray(lo, float), (2,))
    hi = np.broadcast_to(np.asarray(hi, float), (2,))
    return np.tile(lo, D // 2), np.tile(hi, D // 2)


def lower_for(model, n_objects: int, pos_bounds=None, features=None, passes="default"):
    """``nn2mip.lower`` of the GNN for N objects with every position and push point inside
    ``pos_bounds = (lo, hi)`` (scalars or per axis (x, y)); ``None``: no bounds."""
    bounds = None
    if pos_bounds is not None:
        bounds = _xy_bounds(pos_bounds, model.input_dim(n_objects, model.history))
    return nn2mip.lower(model, bounds, passes=passes, n_objects=n_objects, features=features)


def instance_binaries(graph: Graph) -> dict:
    """Binaries of a lowered GNN graph by instance type: ``{"edge", "pusher", "node", "other"}``.

    Units are grouped by their node-name prefix (``edge{j}>{i}/``, ``push{i}/``,
    ``node{i}/``); units of nodes that passes renamed count as ``other``.
    """
    out = {"edge": 0, "pusher": 0, "node": 0, "other": 0}
    for n in graph.topo():
        if graph.node(n)["op"] != "act":
            continue
        # ReLUs with lb < 0 < ub (nn2mip.ir.binary_relus): what Summary.binaries and emit count
        count = int(graph.binary_relus(n)[0].sum())
        key = "edge" if n.startswith("edge") else "pusher" if n.startswith("push") else \
            "node" if n.startswith("node") else "other"
        out[key] += count
    return out


def binaries_table(models, ns=range(2, 9), pos_bounds=None, features=None, passes="default") -> list[dict]:
    """Binaries of the lowered GNN as a function of N and of the ReLUs left in the model.

    Args:
        models: one InteractionGNN or several (e.g. a sparsified spectrum).
        ns: numbers of objects.
        pos_bounds: box for every position and push point; without it no unit can be proven
            stable and the binaries are ``N (N - 1) edge + N (pusher + node)`` ReLUs.
        features: a callable ``N -> (N, F)`` array for models with per-object features.

    Returns:
        rows ``{"relus", "n_objects", "edges", "relu_units", "binaries", "upper_bound"}``
        (``relus`` = ReLUs of the shared weights; ``binaries`` = ``Summary.binaries``, the ReLU
        units with ``lb < 0 < ub`` (:func:`nn2mip.ir.binary_relus`), which is what the emitted MIP
        holds when every such unit has finite bounds; ``upper_bound`` = binaries without bounds);
        :func:`format_binaries_table` prints them.
    """
    models = [models] if isinstance(models, InteractionGNN) else list(models)
    rows = []
    for m in models:
        for n in ns:
            g = lower_for(m, n, pos_bounds, None if features is None else features(n), passes)
            s = g.summary()
            rows.append({"relus": m.relu_count(), "n_objects": int(n), "edges": int(n) * (int(n) - 1),
                         "relu_units": s.relu, "binaries": s.binaries, "upper_bound": m.binaries_upper_bound(n)})
    return rows


def format_binaries_table(rows: list[dict]) -> str:
    """A text table of :func:`binaries_table` rows: one line per (model, N)."""
    head = f"{'model relus':>11} {'N':>3} {'edges':>5} {'relu units':>10} {'binaries':>9} {'no-bounds':>9}"
    lines = [head]
    for r in rows:
        lines.append(f"{r['relus']:>11} {r['n_objects']:>3} {r['edges']:>5} {r['relu_units']:>10} "
                     f"{r['binaries']:>9} {r['upper_bound']:>9}")
    return "\n".join(lines)
