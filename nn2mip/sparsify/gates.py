"""Gated activations: one learnable choice of {ReLU, identity, zero} per hidden unit.

This is the paper's relaxation (§3.2-3.3): unit ``j`` carries logits over three kinds,
``pi_j = softmax(logits_j)``; in training mode a Gumbel-softmax sample ``z_j`` (temperature
``tau``; with ``hard=True`` a one-hot straight-through sample) mixes the kinds::

    x+ = z^1 * ReLU(x) + z^2 * x + z^3 * 0

In evaluation mode every unit takes its most likely kind, or the kind it was fixed to with
:meth:`GatedActivation.fix`. Kind codes are those of :mod:`nn2mip.ir`: 0 = ReLU, 1 = ID,
2 = Zero. The compiler's ``torch_sequential`` frontend lowers the module through
:meth:`GatedActivation.nn2mip_unit_kinds`.

The logits are a parameter and the fixed kinds a buffer, so ``state_dict`` round-trips the
whole gate state. Any torch module that contains ``GatedActivation`` modules can be
sparsified by :func:`nn2mip.sparsify.sparsify`.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from nn2mip.errors import ShapeError
from nn2mip.ir import ID, KIND_CODES, RELU, ZERO

PER_EXAMPLE_MAX_FREE = 32  # per-element noise up to this many free units in a layer (the rounds)
FREE = -1  # value of ``fixed`` for a unit still chosen by its logits
KINDS = (RELU, ID, ZERO)


def _kind_code(kind) -> int:
    if isinstance(kind, str):
        if kind not in KIND_CODES:
            raise ValueError(f"unknown unit kind {kind!r}; use 'relu', 'id' or 'zero' (or 0, 1, 2)")
        return KIND_CODES[kind]
    code = int(kind)
    if code not in KINDS:
        raise ValueError(f"unknown unit kind {kind!r}; use 0 (relu), 1 (id) or 2 (zero)")
    return code


class FixedGate(nn.Module):
    """Per-unit activations of fixed kinds (0 ReLU, 1 identity, 2 zero): what a sparsified
    layer computes, without the learned gate. Compiles like :class:`GatedActivation`
    (through ``nn2mip_unit_kinds``); handy to build a sparse network by hand or in tests."""

    def __init__(self, kinds):
        super().__init__()
        self.register_buffer("kinds", torch.as_tensor(np.asarray(kinds), dtype=torch.int64))

    def forward(self, x):
        k = self.kinds
        return torch.where(k == RELU, torch.relu(x), torch.where(k == ID, x, torch.zeros_like(x)))

    def nn2mip_unit_kinds(self) -> np.ndarray:
        return self.kinds.cpu().numpy()


class GatedActivation(nn.Module):
    """Per-unit choice of ReLU / identity / zero, relaxed with Gumbel-softmax.

    Args:
        num_units: number of units (the size of the last input dimension).
        tau: Gumbel-softmax temperature (may be changed between steps to anneal it).
        hard: straight-through estimator: one-hot samples in the forward pass, the
            softmax relaxation's gradient in the backward pass.
        init_probs: initial ``pi`` of every unit as (p_relu, p_id, p_zero); uniform if None.
        per_example: draw the noise per element (per sample and unit) instead of one
            sample per unit and forward pass; ``None`` (default): per element while at most
            ``PER_EXAMPLE_MAX_FREE`` units of the layer are free, else per pass.

    The input may have any leading dimensions (``(B, num_units)``, ``(B, nodes, num_units)``):
    the units are the last dimension. With many free units one sample ``z`` per unit is
    drawn per forward pass and shared by the batch (one sampled architecture
    ``alpha ~ pi`` per step, as cheap as a plain ReLU layer; per-element noise over a whole
    wide layer costs ~10x its time on a CPU). With few free units (the later rounds) the
    noise is drawn per element for the free units only: the same expected loss with much
    less variance in the logits' gradients, which is what ranks the last units.
    """

    def __init__(self, num_units: int, tau: float = 1.0, hard: bool = True, init_probs=None,
                 per_example: bool | None = None):
        super().__init__()
        if num_units < 1:
            raise ShapeError(f"GatedActivation needs at least one unit, got {num_units}")
        self.num_units = int(num_units)
        self.tau = float(tau)
        self.hard = bool(hard)
        self.per_example = per_example
        if init_probs is None:
            logits = torch.zeros(self.num_units, 3)
        else:
            p = torch.as_tensor(init_probs, dtype=torch.float32).reshape(3)
            if torch.any(p <= 0):
                raise ValueError(f"init_probs must be positive, got {p.tolist()}")
            logits = torch.log(p / p.sum()).expand(self.num_units, 3).clone()
        self.logits = nn.Parameter(logits)
        self.register_buffer("fixed", torch.full((self.num_units,), FREE, dtype=torch.long))

    # ------------------------------------------------------------------ state
    def probs(self) -> torch.Tensor:
        """``pi``: (num_units, 3) probabilities of (ReLU, ID, Zero) from the logits (detached).

        Fixed units keep their logits; their ``pi`` no longer matters for the forward pass.
        """
        return torch.softmax(self.logits.detach(), dim=-1)

    def free_mask(self) -> torch.Tensor:
        """Bool (num_units,): units whose kind is still chosen by their logits."""
        return self.fixed == FREE

    def fix(self, indices, kind) -> None:
        """Fix units ``indices`` (ints, a bool mask, or ``slice(None)``) to ``kind``
        ('relu'/'id'/'zero' or 0/1/2), in training and evaluation alike."""
        code = _kind_code(kind)
        idx = self._index(indices)
        self.fixed[idx] = code

    def unfix(self, indices=None) -> None:
        """Let units (all if None) be chosen by their logits again."""
        self.fixed[self._index(slice(None) if indices is None else indices)] = FREE

    def _index(self, indices):
        if isinstance(indices, slice):
            return indices
        idx = torch.as_tensor(np.asarray(indices))
        if idx.dtype == torch.bool:
            if idx.shape != (self.num_units,):
                raise ShapeError(f"a unit mask needs {self.num_units} entries, got {tuple(idx.shape)}")
            return idx
        idx = idx.long().reshape(-1)
        if idx.numel() and (idx.min() < 0 or idx.max() >= self.num_units):
            raise IndexError(f"unit indices must lie in [0, {self.num_units}), got {idx.tolist()[:10]}")
        return idx

    def eval_kinds(self) -> torch.Tensor:
        """(num_units,) long: the kind each unit has in evaluation mode."""
        most_likely = torch.argmax(self.logits.detach(), dim=-1)
        return torch.where(self.fixed == FREE, most_likely, self.fixed)

    def nn2mip_unit_kinds(self) -> np.ndarray:
        """Per-unit kinds for the compiler (0 = ReLU, 1 = ID, 2 = Zero): the eval-mode kinds."""
        return self.eval_kinds().cpu().numpy().astype(np.int64)

    def relu_count(self) -> int:
        """Number of ReLU units in evaluation mode."""
        return int((self.eval_kinds() == RELU).sum())

    # ------------------------------------------------------------------ forward
    def sample(self, shape) -> torch.Tensor:
        """A Gumbel-softmax sample ``z`` of shape ``shape + (3,)`` for the free units;
        fixed units get their one-hot kind. ``shape`` ends with ``num_units``."""
        z = self._sample_logits(self.logits, shape)
        fixed_oh = torch.nn.functional.one_hot(self.fixed.clamp(min=0), 3).to(z.dtype)
        return torch.where(self.free_mask()[:, None], z, fixed_oh)

    def _sample_logits(self, logits: torch.Tensor, shape) -> torch.Tensor:
        log_pi = torch.log_softmax(logits, dim=-1)
        g = -torch.empty(*shape, 3, device=logits.device).exponential_().log_()  # Gumbel(0, 1)
        s = (log_pi + g) / self.tau
        z = torch.softmax(s, dim=-1)
        if self.hard:
            one_hot = (s == s.amax(-1, keepdim=True)).to(z.dtype)
            z = one_hot + (z - z.detach())
        return z

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != self.num_units:
            raise ShapeError(f"GatedActivation has {self.num_units} units but got input of shape "
                             f"{tuple(x.shape)} (units are the last dimension)")
        free = self.free_mask()
        n_free = int(free.sum()) if self.training else 0
        if n_free:
            per_example = self.per_example if self.per_example is not None else n_free <= PER_EXAMPLE_MAX_FREE
            if not per_example or n_free == self.num_units:
                z = self.sample(x.shape if per_example else (self.num_units,))
                return z[..., 0] * torch.relu(x) + z[..., 1] * x
            # per-element noise for the free units only; the fixed ones are deterministic
            idx = torch.nonzero(free).reshape(-1)
            kinds = self.fixed.clamp(min=0)
            out = torch.where(kinds == RELU, torch.relu(x), torch.where(kinds == ID, x, torch.zeros_like(x)))
            xf = x.index_select(-1, idx)
            z = self._sample_logits(self.logits[idx], xf.shape)
            return out.index_copy(-1, idx, z[..., 0] * torch.relu(xf) + z[..., 1] * xf)
        kinds = self.eval_kinds()
        return torch.where(kinds == RELU, torch.relu(x), torch.where(kinds == ID, x, torch.zeros_like(x)))

    def extra_repr(self) -> str:
        k = self.eval_kinds()
        free = int(self.free_mask().sum())
        return (f"{self.num_units}, tau={self.tau}, hard={self.hard}; eval kinds relu:{int((k == RELU).sum())} "
                f"id:{int((k == ID).sum())} zero:{int((k == ZERO).sum())}, free:{free}")


def gates_of(model: nn.Module) -> list[tuple[str, GatedActivation]]:
    """All ``GatedActivation`` submodules of ``model`` as (name, module), in module order."""
    return [(n, m) for n, m in model.named_modules() if isinstance(m, GatedActivation)]


def relu_count(model: nn.Module) -> int:
    """Eval-mode ReLU units over all gates of ``model`` (plain ``nn.ReLU`` layers are not counted)."""
    return sum(g.relu_count() for _, g in gates_of(model))
