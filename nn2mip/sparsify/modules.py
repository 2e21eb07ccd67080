"""Model classes built from gated units, registered for nn2mip checkpoints."""

from __future__ import annotations

import warnings

import torch
from torch import nn

from nn2mip.errors import ShapeError
from nn2mip.models import register_model
from nn2mip.sparsify.gates import GatedActivation


@register_model
class SparseMLP(nn.Sequential):
    """An MLP whose hidden units are :class:`GatedActivation` s: ``Linear, Gate, ..., Linear``.

    It is an ``nn.Sequential``, so ``nn2mip.lower(model)`` lowers it through the
    ``torch_sequential`` frontend (eval-mode kinds). ``config()`` and ``cls(**config)``
    make it loadable from nn2mip checkpoints; the gate state lives in the state dict.

    Args:
        in_dim, out_dim: input and output sizes.
        hidden: hidden layer widths, e.g. ``[96, 192, 192, 96]``.
        tau, hard: passed to every gate.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden=(256, 256, 256), tau: float = 1.0, hard: bool = True):
        hidden = [int(h) for h in hidden]
        if in_dim < 1 or out_dim < 1 or not hidden or min(hidden) < 1:
            raise ShapeError(f"SparseMLP needs positive sizes, got in_dim={in_dim}, out_dim={out_dim}, "
                             f"hidden={hidden}")
        layers: list[nn.Module] = []
        prev = int(in_dim)
        for h in hidden:
            layers += [nn.Linear(prev, h), GatedActivation(h, tau=tau, hard=hard)]
            prev = h
        layers.append(nn.Linear(prev, int(out_dim)))
        super().__init__(*layers)
        self._config = {"in_dim": int(in_dim), "out_dim": int(out_dim), "hidden": hidden,
                        "tau": float(tau), "hard": bool(hard)}

    def config(self) -> dict:
        """Plain-value constructor arguments (for checkpoints)."""
        return dict(self._config, hidden=list(self._config["hidden"]))

    @property
    def gates(self) -> list[GatedActivation]:
        return [m for m in self if isinstance(m, GatedActivation)]

    def set_tau(self, tau: float) -> None:
        for g in self.gates:
            g.tau = float(tau)

    @torch.no_grad()
    def compact(self) -> "SparseMLP":
        """An equivalent, smaller SparseMLP without the units fixed to Zero (they output 0).

        Each layer keeps at least one unit (a layer of only Zero units keeps one, still Zero),
        so the sequence of layers and the function are unchanged. Gate state is carried over.
        """
        from nn2mip.ir import ZERO

        lins = [m for m in self if isinstance(m, nn.Linear)]
        gates = self.gates
        keep = []
        for g in gates:
            k = torch.nonzero(g.fixed != ZERO).reshape(-1)
            keep.append(k if k.numel() else torch.zeros(1, dtype=torch.long))
        cfg = self.config()
        out = type(self)(cfg["in_dim"], cfg["out_dim"], [int(k.numel()) for k in keep], tau=cfg["tau"],
                         hard=cfg["hard"])
        new_lins = [m for m in out if isinstance(m, nn.Linear)]
        prev = torch.arange(cfg["in_dim"])
        for i, (dst, src) in enumerate(zip(new_lins, lins)):
            rows = keep[i] if i < len(keep) else torch.arange(src.out_features)
            dst.weight.copy_(src.weight[rows][:, prev])
            dst.bias.copy_(src.bias[rows])
            prev = rows
        for dst, src, k in zip(out.gates, gates, keep):
            dst.logits.copy_(src.logits[k])
            dst.fixed.copy_(src.fixed[k])
            dst.per_example = src.per_example
            dst.tau = src.tau
        out.train(self.training)
        return out

    def fold_normalization(self, x_mean=None, x_std=None, y_mean=None, y_std=None) -> "SparseMLP":
        """See :func:`fold_normalization` (in place)."""
        return fold_normalization(self, x_mean, x_std, y_mean, y_std)


@torch.no_grad()
def fold_normalization(model: nn.Module, x_mean=None, x_std=None, y_mean=None, y_std=None):
    """Fold ``x_n = (x - x_mean) / x_std`` into the first Linear layer and ``y = y_n * y_std + y_mean``
    into the last, so a model trained on normalised data works in raw units (in place; returns it)."""
    lins = [m for m in model.modules() if isinstance(m, nn.Linear)]
    if not lins:
        raise ShapeError(f"{type(model).__name__} has no Linear layer to fold the normalisation into")
    first, last = lins[0], lins[-1]
    if x_mean is not None or x_std is not None:
        mean = torch.as_tensor(0.0 if x_mean is None else x_mean, dtype=first.weight.dtype).expand(first.in_features)
        std = torch.as_tensor(1.0 if x_std is None else x_std, dtype=first.weight.dtype).expand(first.in_features)
        first.weight.div_(std[None, :])
        first.bias.sub_(first.weight @ mean)
    if y_mean is not None or y_std is not None:
        mean = torch.as_tensor(0.0 if y_mean is None else y_mean, dtype=last.weight.dtype).expand(last.out_features)
        std = torch.as_tensor(1.0 if y_std is None else y_std, dtype=last.weight.dtype).expand(last.out_features)
        last.weight.mul_(std[:, None])
        last.bias.mul_(std).add_(mean)
    return model


@register_model
class PrunedMLP(nn.Sequential):
    """A plain ReLU MLP (``Linear, ReLU, ..., Linear``) of arbitrary widths: what L1 channel
    pruning leaves after the pruned units are removed (the paper's Appendix C)."""

    def __init__(self, in_dim: int, out_dim: int, hidden=(256, 256, 256)):
        hidden = [int(h) for h in hidden]
        layers: list[nn.Module] = []
        prev = int(in_dim)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # zero-width layers (all units pruned) warn on init
            for h in hidden:
                layers += [nn.Linear(prev, h), nn.ReLU()]
                prev = h
            layers.append(nn.Linear(prev, int(out_dim)))
        super().__init__(*layers)
        self._config = {"in_dim": int(in_dim), "out_dim": int(out_dim), "hidden": hidden}

    def config(self) -> dict:
        return dict(self._config, hidden=list(self._config["hidden"]))

    def relu_count(self) -> int:
        return sum(m.out_features for m, nxt in zip(self, list(self)[1:]) if isinstance(nxt, nn.ReLU))
