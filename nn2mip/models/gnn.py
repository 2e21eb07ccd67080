"""Interaction-network dynamics for N objects pushed by a pusher (reference §4, object sorting).

The model predicts every object's next 2-D position from the object positions and one push
action, with weights shared across objects and pairs, so one model runs on any number of
objects N (trained on 2, used on up to 8).

Flat input layout (the compiler and the planners rely on it; the same rule as
:class:`nn2mip.models.mlp.DynamicsMLP`, states oldest first, then actions oldest first)::

    x = concat(y_{t-h+1}, ..., y_t, u_{t-h+1}, ..., u_t)     size h * (2N + 4)
    y_k = (x_0, y_0, x_1, y_1, ..., x_{N-1}, y_{N-1})         object positions at step k
    u_k = (start_x, start_y, end_x, end_y)                     the straight push at step k

Output: the next positions ``y_{t+1}`` (2N numbers, same object order).

Per-object features (e.g. a colour one-hot, ``feature_dim`` numbers per object) are
*constants*, not decision variables: pass ``forward(x, features=...)`` or store them with
:meth:`InteractionGNN.set_features`; the lowering takes them as an argument.

The network, with ``p_i = y_t[i]`` the receiver's current position and every position
divided by ``pos_std`` (normalisation buffers)::

    edge j -> i (ordered pairs, i != j):
        e_ij = edge_mlp([y_k[j] - p_i for k in window], [s_k - p_i, e_k - p_i for k], f_i, f_j)
    pusher -> i:
        q_i  = pusher_mlp([s_k - p_i, e_k - p_i for k], [y_k[i] - p_i for k < t], f_i)
    node i:
        d_i  = node_mlp([y_k[i] - p_i for k < t], f_i, [(p_i - pos_mean)], sum_j e_ij, q_i)
        y_{t+1}[i] = p_i + d_i * delta_std + delta_mean

(the bracketed absolute position only with ``absolute=True``; it breaks translation
invariance but lets a model learn walls). Every MLP is ``Linear, act, ..., Linear`` with
``act`` an ``nn.ReLU`` or the sparsifier's per-unit
:class:`~nn2mip.sparsify.gates.GatedActivation`, so :func:`nn2mip.sparsify.sparsify`
works on the model unchanged. The paper's model has 64 hidden units per layer and 512
ReLUs: the defaults here are edge (64, 64, 64) + pusher (64, 64) + node (64, 64, 64).

Training: :func:`rollout_loss` is the ``loss_fn`` for ``nn2mip.sparsify.sparsify`` / ``fit``
on :class:`nn2mip.train.WindowLoader` batches. With 2-object data there is always exactly
one edge per node, so a constant part of the edge effect is indistinguishable from the
node bias and adds up wrongly on more objects; ``nn2mip.envs.sorting.add_far_objects``
(``FarObjectLoader``) adds resting objects clear of everything to the training batches to pin
it to zero.

:func:`nn2mip.frontends.gnn.lower_gnn` (``nn2mip.lower(gnn, ..., n_objects=N)``) lowers the
model for N objects: each edge and node instance gets its own IR units (copies of the
shared weights) and so its own bounds and binaries.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from nn2mip.errors import ShapeError, UnsupportedModelError
from nn2mip.models import register_model

ACTION_DIM = 4  # push start (x, y), push end (x, y)


def _gated_activation_class():
    # imported lazily: a ReLU model must not need the sparsifier
    try:
        from nn2mip.sparsify.gates import GatedActivation
    except ModuleNotFoundError as exc:
        raise UnsupportedModelError("InteractionGNN(gated=True) needs nn2mip.sparsify.gates.GatedActivation, "
                                    f"which cannot be imported ({exc}); use gated=False for a ReLU model") from exc
    return GatedActivation


def _mlp(in_dim: int, hidden, out_dim: int, gated: bool, tau: float, hard: bool) -> nn.Sequential:
    gate_cls = _gated_activation_class() if gated else None
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        layers.append(nn.Linear(width, h))
        layers.append(gate_cls(h, tau=tau, hard=hard) if gated else nn.ReLU())
        width = h
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


def unit_kinds(act: nn.Module, width: int) -> np.ndarray:
    """Eval-mode kinds (0 ReLU, 1 ID, 2 Zero) of a hidden activation module."""
    if isinstance(act, nn.ReLU):
        return np.zeros(width, dtype=np.int8)
    if isinstance(act, nn.Identity):
        return np.ones(width, dtype=np.int8)
    if hasattr(act, "nn2mip_unit_kinds"):
        return np.asarray(act.nn2mip_unit_kinds(), dtype=np.int8).reshape(width)
    raise UnsupportedModelError(f"activation {type(act).__name__} is not supported in an InteractionGNN; "
                                "use nn.ReLU, nn.Identity or a module with nn2mip_unit_kinds()")


def rollout_loss(model, batch) -> torch.Tensor:
    """Multi-step simulation error of an :class:`InteractionGNN` on a batch of windows.

    ``batch = (obs, actions)`` as :class:`nn2mip.train.WindowLoader` yields: ``obs``
    (B, h + r, 2N), ``actions`` (B, h + r - 1, 4). The model sees the first ``h`` states and
    predicts ``r`` autoregressively; the loss is the mean of ``((y_hat - y) / delta_std)^2``
    over windows, steps, objects and axes (normalised displacement units, as
    ``nn2mip.train.rollout_loss`` for MLPs). Use it as ``loss_fn`` of
    ``nn2mip.sparsify.sparsify`` / ``fit``. ``model.features`` (set with ``set_features``)
    are used when the model has per-object features.
    """
    obs, actions = batch
    h = model.history
    if obs.dim() != 3 or obs.shape[1] <= h or obs.shape[-1] % 2:
        raise ShapeError(f"a batch for a history-{h} GNN needs windows (B, > {h}, 2N), got obs {tuple(obs.shape)}")
    pred = model.rollout(obs[:, :h], actions[:, :h - 1], actions[:, h - 1:])
    err = (pred - obs[:, h:]).reshape(*pred.shape[:2], -1, 2) / model.delta_std
    return (err ** 2).mean()


@register_model
class InteractionGNN(nn.Module):
    """Interaction-network dynamics model for N pushed objects (see the module docstring).

    Args:
        history: number h of past (positions, action) pairs the model reads.
        feature_dim: constant per-object features (0: none; e.g. 2 or 3 for a colour one-hot).
        edge_hidden, pusher_hidden, node_hidden: hidden widths of the three MLPs.
        effect_dim: size of the edge and pusher effects summed into each node.
        absolute: give the node network the object's absolute (normalised) position.
        gated: use ``nn2mip.sparsify.gates.GatedActivation`` units instead of ``nn.ReLU``.
        tau, hard: temperature and straight-through flag of the gated units.

    Normalisation buffers (identity until :meth:`set_normalization`): ``pos_mean``,
    ``pos_std`` (2,) for positions, ``delta_mean``, ``delta_std`` (2,) for the per-object
    displacement ``y_{t+1}[i] - y_t[i]``.
    """

    def __init__(self, history: int = 1, feature_dim: int = 0, edge_hidden=(64, 64, 64),
                 pusher_hidden=(64, 64), node_hidden=(64, 64, 64), effect_dim: int = 64,
                 absolute: bool = False, gated: bool = False, tau: float = 1.0, hard: bool = True):
        super().__init__()
        if history < 1 or feature_dim < 0 or effect_dim < 1:
            raise ShapeError(f"InteractionGNN needs history >= 1, feature_dim >= 0, effect_dim >= 1; got "
                             f"history={history}, feature_dim={feature_dim}, effect_dim={effect_dim}")
        self.history, self.feature_dim, self.effect_dim = int(history), int(feature_dim), int(effect_dim)
        self.edge_hidden = [int(h) for h in edge_hidden]
        self.pusher_hidden = [int(h) for h in pusher_hidden]
        self.node_hidden = [int(h) for h in node_hidden]
        self.absolute, self.gated = bool(absolute), bool(gated)
        self.tau, self.hard = float(tau), bool(hard)
        h, f, e = self.history, self.feature_dim, self.effect_dim
        self.edge_in = 2 * h + 4 * h + 2 * f
        self.pusher_in = 4 * h + 2 * (h - 1) + f
        self.node_in = 2 * (h - 1) + f + (2 if self.absolute else 0) + 2 * e
        args = dict(gated=self.gated, tau=self.tau, hard=self.hard)
        self.edge_mlp = _mlp(self.edge_in, self.edge_hidden, e, **args)
        self.pusher_mlp = _mlp(self.pusher_in, self.pusher_hidden, e, **args)
        self.node_mlp = _mlp(self.node_in, self.node_hidden, 2, **args)
        self.register_buffer("pos_mean", torch.zeros(2))
        self.register_buffer("pos_std", torch.ones(2))
        self.register_buffer("delta_mean", torch.zeros(2))
        self.register_buffer("delta_std", torch.ones(2))
        self.register_buffer("normalization_fitted", torch.tensor(False))
        self._features: torch.Tensor | None = None  # constants, not part of the state dict

    # ------------------------------------------------------------------ config & layout
    def config(self) -> dict:
        """Plain-value constructor arguments: ``InteractionGNN(**model.config())`` rebuilds it."""
        return {"history": self.history, "feature_dim": self.feature_dim,
                "edge_hidden": list(self.edge_hidden), "pusher_hidden": list(self.pusher_hidden),
                "node_hidden": list(self.node_hidden), "effect_dim": self.effect_dim,
                "absolute": self.absolute, "gated": self.gated, "tau": self.tau, "hard": self.hard}

    @staticmethod
    def input_dim(n_objects: int, history: int = 1) -> int:
        """Size of the flat input for ``n_objects`` objects: ``h * (2N + 4)``."""
        return int(history) * (2 * int(n_objects) + ACTION_DIM)

    def n_objects_of(self, width: int) -> int:
        """The number of objects N a flat input of ``width`` numbers describes."""
        h = self.history
        if width % h or (width // h - ACTION_DIM) < 2 or (width // h - ACTION_DIM) % 2:
            raise ShapeError(f"InteractionGNN (history {h}) takes h * (2N + 4) inputs for N >= 1 objects; "
                             f"got {width}")
        return (width // h - ACTION_DIM) // 2

    def input_layout(self, n_objects: int) -> dict:
        """Slices of the flat input for N objects: ``{"states": [...], "actions": [...]}``, oldest first."""
        d, a, h = 2 * int(n_objects), ACTION_DIM, self.history
        return {"states": [(i * d, (i + 1) * d) for i in range(h)],
                "actions": [(h * d + i * a, h * d + (i + 1) * a) for i in range(h)]}

    def set_normalization(self, pos_mean, pos_std, delta_mean, delta_std, min_std: float = 1e-6) -> None:
        """Set the normalisation buffers (each 2 numbers, x then y); a std below ``min_std`` becomes 1."""
        def vec(v, what):
            t = torch.as_tensor(np.asarray(v, dtype=np.float64), dtype=self.pos_mean.dtype).reshape(-1)
            if t.numel() != 2 or not torch.all(torch.isfinite(t)):
                raise ShapeError(f"{what} must be 2 finite numbers (x, y), got {t.tolist()}")
            return t.to(self.pos_mean.device)
        pos_std, delta_std = vec(pos_std, "pos_std"), vec(delta_std, "delta_std")
        self.pos_mean.copy_(vec(pos_mean, "pos_mean"))
        self.pos_std.copy_(torch.where(pos_std < min_std, torch.ones_like(pos_std), pos_std))
        self.delta_mean.copy_(vec(delta_mean, "delta_mean"))
        self.delta_std.copy_(torch.where(delta_std < min_std, torch.ones_like(delta_std), delta_std))
        self.normalization_fitted.fill_(True)

    def fit_normalization(self, states: np.ndarray, next_states: np.ndarray) -> None:
        """Fit the buffers from positions ``states`` and ``next_states`` of shape (M, 2N) (any N)."""
        s = np.asarray(states, dtype=np.float64).reshape(-1, 2)
        d = (np.asarray(next_states, dtype=np.float64) - np.asarray(states, dtype=np.float64)).reshape(-1, 2)
        self.set_normalization(s.mean(0), s.std(0), d.mean(0), d.std(0))

    def set_features(self, features) -> None:
        """Store constant per-object features (N, feature_dim) used when ``forward`` gets none."""
        self._features = None if features is None else self._check_features(features, None)

    @property
    def features(self) -> torch.Tensor | None:
        return self._features

    def _check_features(self, features, n: int | None) -> torch.Tensor:
        t = features if torch.is_tensor(features) else torch.as_tensor(np.asarray(features, dtype=np.float64))
        if t.dim() not in (2, 3) or t.shape[-1] != self.feature_dim or (n is not None and t.shape[-2] != n):
            want = f"({'N' if n is None else n}, {self.feature_dim})"
            raise ShapeError(f"per-object features must have shape {want} or (B, {'N' if n is None else n}, "
                             f"{self.feature_dim}); got {tuple(t.shape)}")
        return t

    def features_for(self, n: int, features=None) -> torch.Tensor:
        """The (N, F) or (B, N, F) features to use: ``features``, else the stored ones, else none (F = 0)."""
        if features is None:
            features = self._features
        if features is None:
            if self.feature_dim:
                raise ShapeError(f"this InteractionGNN uses {self.feature_dim} features per object: pass "
                                 "features=(N, F) to forward / nn2mip.lower, or call set_features first")
            return torch.zeros(n, 0)
        return self._check_features(features, n)

    # ------------------------------------------------------------------ sparsifier support
    def mlps(self) -> dict:
        """The three shared MLPs by name."""
        return {"edge": self.edge_mlp, "pusher": self.pusher_mlp, "node": self.node_mlp}

    def gates(self) -> list[nn.Module]:
        """The gated activation modules (empty for a ReLU model)."""
        return [m for mlp in self.mlps().values() for m in mlp if hasattr(m, "nn2mip_unit_kinds")]

    def relu_counts(self) -> dict:
        """Eval-mode ReLU units per shared MLP: ``{"edge": ., "pusher": ., "node": .}``."""
        out = {}
        for name, mlp in self.mlps().items():
            mods = list(mlp)
            out[name] = sum(int((unit_kinds(m, mods[i - 1].out_features) == 0).sum())
                            for i, m in enumerate(mods) if not isinstance(m, nn.Linear))
        return out

    def relu_count(self) -> int:
        """ReLU units of the shared weights (the paper's count: 512 for the full default model)."""
        return sum(self.relu_counts().values())

    def binaries_upper_bound(self, n_objects: int) -> int:
        """ReLUs of the model lowered for N objects (binaries before any bounds make units stable):
        ``N (N - 1) * edge + N * (pusher + node)``."""
        c, n = self.relu_counts(), int(n_objects)
        return n * (n - 1) * c["edge"] + n * (c["pusher"] + c["node"])

    # ------------------------------------------------------------------ forward passes
    def forward(self, x: torch.Tensor, features=None) -> torch.Tensor:
        """Next positions (B, 2N) from flat windows ``x`` (B, h(2N+4)) in the documented order."""
        squeeze = x.dim() == 1
        if squeeze:
            x = x[None]
        if x.dim() != 2:
            raise ShapeError(f"InteractionGNN takes flat windows (B, h(2N+4)), got shape {tuple(x.shape)}")
        B, h = x.shape[0], self.history
        n = self.n_objects_of(x.shape[1])
        feats = self.features_for(n, features).to(x)
        feats = feats.expand(B, n, self.feature_dim) if feats.dim() == 2 else feats
        if feats.shape[0] != B:
            raise ShapeError(f"features have batch {feats.shape[0]}, inputs {B}")
        scale = self.pos_std
        pos = x[:, :h * 2 * n].reshape(B, h, n, 2)
        act = x[:, h * 2 * n:].reshape(B, h, 2, 2)                       # (B, h, start/end, xy)
        cur = pos[:, -1]                                                 # (B, N, 2)
        # every geometric input is relative to the receiver's current position
        act_rel = (act[:, :, None] - cur[:, None, :, None]) / scale      # (B, h, N, 2, 2)
        act_rel = act_rel.permute(0, 2, 1, 3, 4).reshape(B, n, 4 * h)
        own_hist = ((pos[:, :-1] - cur[:, None]) / scale).permute(0, 2, 1, 3).reshape(B, n, 2 * (h - 1))

        push_eff = self.pusher_mlp(torch.cat([act_rel, own_hist, feats], dim=-1))   # (B, N, E)
        agg = x.new_zeros(B, n, self.effect_dim)
        if n > 1:
            recv, send = (t.reshape(-1) for t in torch.nonzero(~torch.eye(n, dtype=torch.bool), as_tuple=True))
            recv, send = recv.to(x.device), send.to(x.device)
            send_hist = (pos[:, :, send] - cur[:, None, recv]) / scale                  # (B, h, P, 2)
            send_hist = send_hist.permute(0, 2, 1, 3).reshape(B, recv.numel(), 2 * h)
            edge_in = torch.cat([send_hist, act_rel[:, recv], feats[:, recv], feats[:, send]], dim=-1)
            agg = agg.index_add(1, recv, self.edge_mlp(edge_in))
        parts = [own_hist, feats]
        if self.absolute:
            parts.append((cur - self.pos_mean) / scale)
        delta = self.node_mlp(torch.cat(parts + [agg, push_eff], dim=-1))
        y = (cur + delta * self.delta_std + self.delta_mean).reshape(B, 2 * n)
        return y[0] if squeeze else y

    def step(self, states: torch.Tensor, actions: torch.Tensor, features=None) -> torch.Tensor:
        """Next positions from ``states`` (B, h, 2N) and ``actions`` (B, h, 4), oldest first."""
        if states.dim() != 3 or actions.dim() != 3 or states.shape[1] != self.history \
                or actions.shape[1:] != (self.history, ACTION_DIM):
            raise ShapeError(f"step needs states (B, {self.history}, 2N) and actions (B, {self.history}, 4); "
                             f"got {tuple(states.shape)} and {tuple(actions.shape)}")
        return self(torch.cat([states.flatten(-2), actions.flatten(-2)], dim=-1), features)

    def rollout(self, y_hist: torch.Tensor, u_hist: torch.Tensor | None, future_actions: torch.Tensor,
                features=None) -> torch.Tensor:
        """Predict ``H`` steps autoregressively (the same contract as ``DynamicsMLP.rollout``).

        Args:
            y_hist: (B, h, 2N) positions y_{t-h+1..t}, oldest first (B = 1 broadcasts).
            u_hist: (B, h-1, 4) actions before now (``None`` for h = 1).
            future_actions: (B, H, 4) the pushes u_t..u_{t+H-1}.
            features: constant per-object features, as for :meth:`forward`.

        Returns:
            (B, H, 2N) predicted positions y_{t+1..t+H}.
        """
        h = self.history
        if future_actions.dim() != 3 or future_actions.shape[-1] != ACTION_DIM:
            raise ShapeError(f"future_actions must be (B, H, 4), got {tuple(future_actions.shape)}")
        if y_hist.dim() != 3 or y_hist.shape[1] != h:
            raise ShapeError(f"y_hist must be (B, {h}, 2N), got {tuple(y_hist.shape)}")
        B, H, d = future_actions.shape[0], future_actions.shape[1], y_hist.shape[2]
        if u_hist is None:
            if h > 1:
                raise ShapeError(f"a history-{h} model needs u_hist of shape (B, {h - 1}, 4)")
            u_hist = future_actions.new_zeros((1, 0, ACTION_DIM))
        if u_hist.dim() != 3 or u_hist.shape[1:] != (h - 1, ACTION_DIM):
            raise ShapeError(f"u_hist must be (B, {h - 1}, 4), got {tuple(u_hist.shape)}")
        states = y_hist.expand(B, h, d) if y_hist.shape[0] == 1 else y_hist
        acts = u_hist.expand(B, h - 1, ACTION_DIM) if u_hist.shape[0] == 1 else u_hist
        preds = []
        for k in range(H):
            window_u = torch.cat([acts, future_actions[:, k:k + 1]], dim=1)[:, -h:]
            y_next = self.step(states, window_u, features)
            preds.append(y_next)
            states = torch.cat([states[:, 1:], y_next[:, None]], dim=1)
            acts = window_u[:, 1:]
        return torch.stack(preds, dim=1) if preds else future_actions.new_zeros((B, 0, d))

    def extra_repr(self) -> str:
        c = self.relu_counts()
        return (f"history={self.history}, feature_dim={self.feature_dim}, effect_dim={self.effect_dim}, "
                f"relus edge:{c['edge']} pusher:{c['pusher']} node:{c['node']}")
