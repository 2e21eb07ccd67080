"""Autoregressive MLP dynamics model ``y_{t+1} = f(y_{t-h+1..t}, u_{t-h+1..t})`` (reference §3.1).

Input layout (the compiler relies on it)::

    x = concat(y_{t-h+1}, ..., y_t, u_{t-h+1}, ..., u_t)      size h * (obs_dim + action_dim)

states oldest first, then actions oldest first. The network is

    f     = P x            (input_map=P)  or  x            optional fixed linear features
    x_n   = (f - in_mean) / in_std                       input normalisation (buffers)
    z     = Linear -> act -> ... -> Linear (x_n)          act: nn.ReLU or a gated unit per layer
    delta = z * out_std + out_mean                        output normalisation (buffers)
    y_{t+1} = y_t + delta   (residual=True)   or   delta   (residual=False)

Its lowering (:mod:`nn2mip.frontends.dynamics_mlp`) folds the input map and both
normalisations into the first and last affine layers and expresses the residual as a skip
edge, so the IR (and the MIP) works in raw units.

An input map makes a model see what the physics depends on: for pushing, the keypoints and
the push relative to the object's centre (:func:`relative_input_map`), so the network need
not learn translation invariance from data and its few ReLUs go to the contact itself.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from nn2mip.errors import ShapeError, UnsupportedModelError
from nn2mip.models import register_model


def _gated_activation_class():
    # imported lazily: the sparsifier is optional for plain ReLU models
    try:
        from nn2mip.sparsify.gates import GatedActivation
    except ModuleNotFoundError as exc:
        raise UnsupportedModelError("DynamicsMLP(gated=True) needs nn2mip.sparsify.gates.GatedActivation, "
                                    f"which cannot be imported ({exc}); use gated=False for a ReLU model") from exc
    return GatedActivation


def relative_input_map(obs_dim: int, action_dim: int, history: int, centre, state_points=(),
                       action_points=()) -> np.ndarray:
    """An ``input_map`` for :class:`DynamicsMLP` that expresses points relative to a reference point.

    ``centre`` is a ``(d, obs_dim)`` matrix ``C``: the reference point of an observation is
    ``C @ y`` (for pushing, the mean of the object's keypoints: ``env.center_map()[0]``; a
    constant offset does not matter, the normalisation absorbs it). ``state_points`` and
    ``action_points`` list the index tuples (``d`` indices each) of the observation's and the
    action's points, e.g. ``[(0, 1), (2, 3)]``. Every point of every history slot becomes
    ``point - C @ y_t`` (the *newest* state's reference point, one frame for the window);
    the other entries pass through. Returns the square ``(h (S + A), h (S + A))`` matrix.

    For a translation-invariant system (no walls, no absolute positions in the physics) the
    model then cannot depend on where the scene is, only on its shape and the push.
    """
    C = np.atleast_2d(np.asarray(centre, float))
    d = C.shape[0]
    if C.shape[1] != obs_dim:
        raise ShapeError(f"centre must be a (d, {obs_dim}) matrix; got shape {C.shape}")
    n = history * (obs_dim + action_dim)
    P = np.eye(n)
    newest = (history - 1) * obs_dim
    for what, points, size, base in (("state", state_points, obs_dim, lambda k: k * obs_dim),
                                     ("action", action_points, action_dim,
                                      lambda k: history * obs_dim + k * action_dim)):
        for point in points:
            point = tuple(int(i) for i in point)
            if len(point) != d or not all(0 <= i < size for i in point):
                raise ShapeError(f"{what} point {point} must be {d} indices below {size} (the centre has {d} rows)")
            for k in range(history):
                for j, i in enumerate(point):
                    P[base(k) + i, newest:newest + obs_dim] -= C[j]
    return P


@register_model
class DynamicsMLP(nn.Module):
    """An MLP dynamics model over a history window, with normalisation and an optional residual.

    Args:
        obs_dim: size of one observation y_t.
        action_dim: size of one action u_t.
        hidden: hidden layer widths; ``[]`` gives an affine model.
        history: number h of past (state, action) pairs the model reads.
        residual: predict ``y_t + f(x)`` instead of ``f(x)``.
        gated: use the sparsifier's per-unit gated activations
            (``nn2mip.sparsify.gates.GatedActivation``) instead of ``nn.ReLU``.
        tau, hard: temperature and straight-through flag of the gated units.
        input_map: an optional fixed ``(features, h * (obs_dim + action_dim))`` matrix ``P``:
            the network reads ``P x`` (normalised) instead of ``x``; e.g.
            :func:`relative_input_map`. Linear, so the MIP stays exact.

    The normalisation buffers ``in_mean, in_std`` (input size) and ``out_mean, out_std``
    (obs_dim; statistics of ``y_{t+1} - y_t`` for residual models) start as the identity
    and are set by :meth:`set_normalization` (``train_dynamics`` fits them on the training
    data). ``normalization_fitted`` records whether that happened.
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden=(256, 256, 256), history: int = 1,
                 residual: bool = True, gated: bool = False, tau: float = 1.0, hard: bool = True,
                 input_map=None):
        super().__init__()
        if obs_dim < 1 or action_dim < 0 or history < 1:
            raise ShapeError(f"DynamicsMLP needs obs_dim >= 1, action_dim >= 0, history >= 1; got "
                             f"obs_dim={obs_dim}, action_dim={action_dim}, history={history}")
        self.obs_dim, self.action_dim, self.history = int(obs_dim), int(action_dim), int(history)
        self.hidden = [int(h) for h in hidden]
        self.residual, self.gated = bool(residual), bool(gated)
        self.tau, self.hard = float(tau), bool(hard)
        self.in_dim = self.history * (self.obs_dim + self.action_dim)
        if input_map is not None:
            P = torch.as_tensor(np.asarray(input_map, dtype=np.float64), dtype=torch.get_default_dtype())
            if P.dim() != 2 or P.shape[1] != self.in_dim or P.shape[0] < 1:
                raise ShapeError(f"input_map must be a (features, {self.in_dim}) matrix for windows of "
                                 f"{self.in_dim} numbers; got shape {tuple(P.shape)}")
            if not torch.all(torch.isfinite(P)):
                raise ShapeError("input_map has non-finite entries")
            self.register_buffer("input_map", P)
        else:
            self.input_map = None
        #: size of what the first layer reads: the window, or the input map's features
        self.feature_dim = self.in_dim if input_map is None else int(self.input_map.shape[0])
        gate_cls = _gated_activation_class() if self.gated else None
        layers: list[nn.Module] = []
        width = self.feature_dim
        for h in self.hidden:
            layers.append(nn.Linear(width, h))
            layers.append(gate_cls(h, tau=self.tau, hard=self.hard) if gated else nn.ReLU())
            width = h
        layers.append(nn.Linear(width, self.obs_dim))
        self.net = nn.Sequential(*layers)
        self.register_buffer("in_mean", torch.zeros(self.feature_dim))
        self.register_buffer("in_std", torch.ones(self.feature_dim))
        self.register_buffer("out_mean", torch.zeros(self.obs_dim))
        self.register_buffer("out_std", torch.ones(self.obs_dim))
        self.register_buffer("normalization_fitted", torch.tensor(False))

    # ------------------------------------------------------------------ config & layout
    def config(self) -> dict:
        """Plain-value constructor arguments: ``DynamicsMLP(**model.config())`` rebuilds the model."""
        cfg = {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "hidden": list(self.hidden),
               "history": self.history, "residual": self.residual, "gated": self.gated,
               "tau": self.tau, "hard": self.hard}
        if self.input_map is not None:  # only when set: older checkpoints' configs stay valid
            cfg["input_map"] = self.input_map.detach().cpu().double().tolist()
        return cfg

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """What the first layer reads (before normalisation): ``P x`` with an input map, else ``x``."""
        return x if self.input_map is None else x @ self.input_map.to(x.dtype).T

    def input_layout(self) -> dict:
        """Slices of the flat input: ``{"states": [(start, stop) per step], "actions": [...]}``, oldest first."""
        d, a, h = self.obs_dim, self.action_dim, self.history
        return {"states": [(i * d, (i + 1) * d) for i in range(h)],
                "actions": [(h * d + i * a, h * d + (i + 1) * a) for i in range(h)]}

    def set_normalization(self, in_mean, in_std, out_mean, out_std, min_std: float = 1e-6) -> None:
        """Set the normalisation buffers; a std below ``min_std`` (a constant dimension) becomes 1."""
        def vec(v, n, what):
            t = torch.as_tensor(np.asarray(v, dtype=np.float64), dtype=self.in_mean.dtype).reshape(-1)
            if t.numel() != n:
                raise ShapeError(f"{what} has {t.numel()} entries, the model needs {n}")
            if not torch.all(torch.isfinite(t)):
                raise ShapeError(f"{what} has non-finite entries")
            return t.to(self.in_mean.device)
        in_std, out_std = vec(in_std, self.feature_dim, "in_std"), vec(out_std, self.obs_dim, "out_std")
        self.in_mean.copy_(vec(in_mean, self.feature_dim, "in_mean"))
        self.in_std.copy_(torch.where(in_std < min_std, torch.ones_like(in_std), in_std))
        self.out_mean.copy_(vec(out_mean, self.obs_dim, "out_mean"))
        self.out_std.copy_(torch.where(out_std < min_std, torch.ones_like(out_std), out_std))
        self.normalization_fitted.fill_(True)

    def normalization(self) -> dict:
        """The normalisation buffers as plain lists (for checkpoint metadata)."""
        return {k: getattr(self, k).detach().cpu().double().tolist()
                for k in ("in_mean", "in_std", "out_mean", "out_std")}

    def gates(self) -> list[nn.Module]:
        """The gated activation modules, first hidden layer first (empty for a ReLU model)."""
        return [m for m in self.net if hasattr(m, "nn2mip_unit_kinds")]

    def relu_count(self) -> int:
        """ReLU units in evaluation mode (all hidden units for a ReLU model)."""
        count = 0
        for m in self.net:
            if isinstance(m, nn.ReLU):
                count += self._width_before(m)
            elif hasattr(m, "nn2mip_unit_kinds"):
                count += int((np.asarray(m.nn2mip_unit_kinds()) == 0).sum())
        return count

    @torch.no_grad()
    def compact(self) -> "DynamicsMLP":
        """An equivalent, smaller model without the gated units fixed to Zero (they output 0).

        Used by ``nn2mip.sparsify.sparsify(compact=True)`` between rounds. Each layer keeps
        at least one unit (still Zero if all were), so the function is unchanged; gate state
        and normalisation are carried over. A ReLU model is returned as is.
        """
        if not self.gated:
            return self
        from nn2mip.ir import ZERO

        gates, lins = self.gates(), [m for m in self.net if isinstance(m, nn.Linear)]
        keep = []
        for g in gates:
            k = torch.nonzero(g.fixed != ZERO).reshape(-1)
            keep.append(k if k.numel() else torch.zeros(1, dtype=torch.long, device=k.device))
        out = type(self)(**dict(self.config(), hidden=[int(k.numel()) for k in keep]))
        out.to(device=self.in_mean.device, dtype=self.in_mean.dtype)
        prev = torch.arange(self.feature_dim, device=self.in_mean.device)
        for i, (dst, src) in enumerate(zip([m for m in out.net if isinstance(m, nn.Linear)], lins)):
            rows = keep[i] if i < len(keep) else torch.arange(src.out_features, device=prev.device)
            dst.weight.copy_(src.weight[rows][:, prev])
            dst.bias.copy_(src.bias[rows])
            prev = rows
        for dst, src, k in zip(out.gates(), gates, keep):
            dst.logits.copy_(src.logits[k])
            dst.fixed.copy_(src.fixed[k])
            for attr in ("tau", "hard", "per_example"):  # plain settings of the gate, when it has them
                if hasattr(src, attr):
                    setattr(dst, attr, getattr(src, attr))
        for name in ("in_mean", "in_std", "out_mean", "out_std", "normalization_fitted"):
            getattr(out, name).copy_(getattr(self, name))
        if self.input_map is not None:
            out.input_map.copy_(self.input_map)
        out.train(self.training)
        return out

    def _width_before(self, act: nn.Module) -> int:
        mods = list(self.net)
        return mods[mods.index(act) - 1].out_features

    # ------------------------------------------------------------------ forward passes
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Next state from flat windows ``x`` of shape (..., in_dim) in the documented order."""
        if x.shape[-1] != self.in_dim:
            raise ShapeError(f"DynamicsMLP takes windows of {self.in_dim} numbers "
                             f"({self.history} x ({self.obs_dim} state + {self.action_dim} action)), "
                             f"got {x.shape[-1]}")
        z = self.net((self.features(x) - self.in_mean) / self.in_std)
        delta = z * self.out_std + self.out_mean
        if self.residual:
            start = (self.history - 1) * self.obs_dim
            return x[..., start:start + self.obs_dim] + delta
        return delta

    def step(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Next state from ``states`` (B, h, obs_dim) and ``actions`` (B, h, action_dim), oldest first."""
        h = self.history
        if states.shape[-2:] != (h, self.obs_dim) or actions.shape[-2:] != (h, self.action_dim):
            raise ShapeError(f"step needs states (B, {h}, {self.obs_dim}) and actions (B, {h}, {self.action_dim}); "
                             f"got {tuple(states.shape)} and {tuple(actions.shape)}")
        x = torch.cat([states.flatten(-2), actions.flatten(-2)], dim=-1)
        return self(x)

    def rollout(self, y_hist: torch.Tensor, u_hist: torch.Tensor | None, future_actions: torch.Tensor) -> torch.Tensor:
        """Predict ``H`` states autoregressively, feeding predictions back.

        Args:
            y_hist: (B, h, obs_dim) states y_{t-h+1..t}, oldest first (B = 1 broadcasts).
            u_hist: (B, h-1, action_dim) actions u_{t-h+1..t-1} taken before now (``None`` or
                empty for h = 1; B = 1 broadcasts).
            future_actions: (B, H, action_dim) the actions u_t..u_{t+H-1} to simulate.

        Returns:
            (B, H, obs_dim) predicted states y_{t+1..t+H}. Unbatched inputs ((h, obs_dim),
            (h-1, action_dim), (H, action_dim)) give (H, obs_dim).
        """
        h, d, a = self.history, self.obs_dim, self.action_dim
        if future_actions.dim() == 2 and y_hist.dim() == 2:  # one unbatched sequence
            u = None if u_hist is None else u_hist[None]
            return self.rollout(y_hist[None], u, future_actions[None])[0]
        if future_actions.dim() != 3 or future_actions.shape[-1] != a:
            raise ShapeError(f"future_actions must be (B, H, {a}), got {tuple(future_actions.shape)}")
        B, H = future_actions.shape[0], future_actions.shape[1]
        if y_hist.dim() != 3 or y_hist.shape[1:] != (h, d):
            raise ShapeError(f"y_hist must be (B, {h}, {d}), got {tuple(y_hist.shape)}")
        if u_hist is None:
            if h > 1:
                raise ShapeError(f"a history-{h} model needs u_hist of shape (B, {h - 1}, {a})")
            u_hist = future_actions.new_zeros((1, 0, a))
        if u_hist.dim() != 3 or u_hist.shape[1:] != (h - 1, a):
            raise ShapeError(f"u_hist must be (B, {h - 1}, {a}), got {tuple(u_hist.shape)}")
        states = y_hist.expand(B, h, d) if y_hist.shape[0] == 1 else y_hist
        acts = u_hist.expand(B, h - 1, a) if u_hist.shape[0] == 1 else u_hist
        if states.shape[0] != B or acts.shape[0] != B:
            raise ShapeError(f"batch sizes disagree: y_hist {y_hist.shape[0]}, u_hist {u_hist.shape[0]}, "
                             f"future_actions {B}")
        preds = []
        for k in range(H):
            window_u = torch.cat([acts, future_actions[:, k:k + 1]], dim=1)[:, -h:]
            y_next = self.step(states, window_u)
            preds.append(y_next)
            states = torch.cat([states[:, 1:], y_next[:, None]], dim=1)
            acts = window_u[:, 1:]
        return torch.stack(preds, dim=1) if preds else future_actions.new_zeros((B, 0, d))
