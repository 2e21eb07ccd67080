"""The mean of K dynamics models over the same window: one model, exact in the MIP.

An ensemble's mean prediction has a smaller error than its members' where their errors
are independent, and an optimiser (the MIP above all, which finds the best action under the
model's errors too) has less error to exploit. Each member keeps its own units, bounds and
binaries; the lowering (:mod:`nn2mip.frontends.ensemble`) joins them at the shared input
and averages their outputs in one affine node, so ``nn2mip.compile`` and every planner
take the ensemble like any model.
"""

from __future__ import annotations

import torch
from torch import nn

from nn2mip.errors import ShapeError, UnsupportedModelError
from nn2mip.models import register_model

_SHAPE = ("obs_dim", "action_dim", "history", "in_dim")


@register_model
class MeanEnsemble(nn.Module):
    """``y = (1/K) sum_k member_k(x)`` for K models of nn2mip's flat-window contract.

    Args:
        members: the models (registered nn2mip model classes, e.g. sparse
            :class:`~nn2mip.models.mlp.DynamicsMLP`), or their checkpoint specs
            ``{"class": name, "config": {...}}`` (what :meth:`config` stores; the weights come
            with the state dict). All must read the same window and predict the same state.
    """

    def __init__(self, members):
        super().__init__()
        members = list(members)
        if len(members) < 2:
            raise ShapeError(f"MeanEnsemble needs at least 2 members, got {len(members)}")
        self.members = nn.ModuleList(_build(m) for m in members)
        first = self.members[0]
        for i, m in enumerate(self.members):
            missing = [a for a in _SHAPE if getattr(m, a, None) is None]
            if missing:
                raise UnsupportedModelError(f"MeanEnsemble member {i} ({type(m).__name__}) has no {', '.join(missing)}: "
                                            "members must be flat-window dynamics models such as DynamicsMLP")
            for attr in _SHAPE:
                if getattr(m, attr) != getattr(first, attr):
                    raise ShapeError(f"MeanEnsemble member {i} has {attr}={getattr(m, attr)}, member 0 "
                                     f"{getattr(first, attr)}: members must read the same window")
        self.obs_dim, self.action_dim = first.obs_dim, first.action_dim
        self.history, self.in_dim = first.history, first.in_dim

    def config(self) -> dict:
        return {"members": [{"class": type(m).__name__, "config": m.config()} for m in self.members]}

    def relu_count(self) -> int:
        """ReLUs of all members together (each gets its own binaries in the MIP)."""
        return int(sum(m.relu_count() for m in self.members))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(x) for m in self.members]).mean(dim=0)


def _build(member):
    if isinstance(member, nn.Module):
        return member
    if isinstance(member, dict) and {"class", "config"} <= set(member):
        import nn2mip.models.all  # noqa: F401  (registers the built-in classes)
        from nn2mip.models import registry

        if member["class"] not in registry:
            raise UnsupportedModelError(f"MeanEnsemble member class {member['class']!r} is not a registered "
                                        "nn2mip model class")
        return registry.get(member["class"])(**member["config"])
    raise ShapeError(f"MeanEnsemble members are models or {{'class', 'config'}} specs, got {type(member).__name__}")
