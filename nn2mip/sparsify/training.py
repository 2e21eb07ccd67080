"""The training loop the sparsifier and the pruning baseline share: data, objective, Adam.

Data (``train_data`` / ``val_data``) is one of

* a tuple ``(X, Y)`` (or any tuple of tensors with the same first dimension): shuffled into
  minibatches of ``batch_size`` rows; the default loss is ``MSE(model(X), Y)``;
* any iterable of batches (a ``torch.utils.data.DataLoader``, a list of batches), iterated
  once per epoch, for a custom ``loss_fn``.

``loss_fn(model, batch) -> scalar tensor`` is the hook for other losses (for instance a
multi-step rollout loss on trajectory batches): it receives the model (in training mode
while fitting, in eval mode for validation) and one batch as given by the data.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import nn

from nn2mip.errors import Nn2mipError, ShapeError
from nn2mip.ir import ID, RELU
from nn2mip.sparsify.gates import GatedActivation, gates_of


class SparsifyError(Nn2mipError, RuntimeError):
    """A sparsification run that cannot go on (bad data, a schedule that does not decrease, ...)."""


def mse_loss(model: nn.Module, batch) -> torch.Tensor:
    """The default loss on an ``(X, Y)`` batch: mean squared error of ``model(X)`` against ``Y``."""
    x, y = batch[0], batch[1]
    pred = model(x)
    if pred.shape != y.shape:
        raise ShapeError(f"the model maps inputs {tuple(x.shape)} to {tuple(pred.shape)} but the targets are "
                         f"{tuple(y.shape)}; pass (X, Y) with Y shaped like the model output")
    return torch.mean((pred - y) ** 2)


def _is_tensor_tuple(data) -> bool:
    return isinstance(data, (tuple, list)) and len(data) >= 1 and all(torch.is_tensor(t) for t in data)


def check_data(data, what: str):
    """Validate a data argument early, with an error that says what is accepted."""
    if _is_tensor_tuple(data):
        n = data[0].shape[0]
        if any(t.shape[0] != n for t in data):
            raise ShapeError(f"{what}: the tensors in the tuple disagree on the number of rows: "
                             f"{[tuple(t.shape) for t in data]}")
        if n == 0:
            raise SparsifyError(f"{what} is empty")
        return
    if isinstance(data, (tuple, list)) and len(data) == 2 and not all(torch.is_tensor(t) for t in data):
        raise SparsifyError(f"{what}: got a pair of {type(data[0]).__name__}/{type(data[1]).__name__}; pass "
                            "torch tensors (torch.as_tensor(X, dtype=torch.float32)) or an iterable of batches")
    try:
        iter(data)
    except TypeError:
        raise SparsifyError(f"{what} must be a tuple (X, Y) of tensors or an iterable of batches, got "
                            f"{type(data).__name__}") from None


def iterate(data, batch_size: int | None, shuffle: bool, generator: torch.Generator | None = None):
    """Batches of one epoch."""
    if _is_tensor_tuple(data):
        n = data[0].shape[0]
        bs = n if not batch_size or batch_size >= n else int(batch_size)
        order = torch.randperm(n, generator=generator) if shuffle else torch.arange(n)
        for s in range(0, n, bs):
            idx = order[s:s + bs]
            yield tuple(t[idx] for t in data)
    else:
        yield from data


def weight_params(model: nn.Module) -> list[torch.Tensor]:
    """The weights the L1/L2 regulariser acts on: parameters with >= 2 dimensions, gate logits excluded."""
    logits = {id(g.logits) for _, g in gates_of(model)}
    return [p for p in model.parameters() if p.ndim >= 2 and id(p) not in logits and p.numel() > 0]


def weight_regularizer(model: nn.Module) -> torch.Tensor:
    """``R_L1 + R_L2``: per weight tensor, mean |w| plus mean w^2, summed over tensors.

    The paper writes ``lambda_reg (R_L1 + R_L2)`` without fixing the normalisation; per-tensor
    means keep ``lambda_reg`` independent of the layer widths.
    """
    params = weight_params(model)
    if not params:
        return torch.zeros(())
    return sum(p.abs().mean() + (p * p).mean() for p in params)


def gate_regularizer(model: nn.Module):
    """``(sum pi^1, sum pi^2)`` over the *free* gated units (fixed units are constants)."""
    relu = torch.zeros(())
    ident = torch.zeros(())
    for _, g in gates_of(model):
        free = g.free_mask()
        if free.any():
            pi = torch.softmax(g.logits[free], dim=-1)
            relu = relu + pi[:, RELU].sum()
            ident = ident + pi[:, ID].sum()
    return relu, ident


def objective(model, batch, loss_fn, lam_relu: float, lam_id: float, lam_reg: float):
    """``E[L] + lam_relu sum pi^1 + lam_id sum pi^2 + lam_reg (R_L1 + R_L2)`` on one batch: (total, data loss)."""
    loss = loss_fn(model, batch)
    total = loss
    if lam_relu or lam_id:
        r, i = gate_regularizer(model)
        total = total + lam_relu * r + lam_id * i
    if lam_reg:
        total = total + lam_reg * weight_regularizer(model)
    return total, loss


@torch.no_grad()
def evaluate(model: nn.Module, data, loss_fn: Callable, batch_size: int | None = None) -> float:
    """Mean validation loss of ``model`` in eval mode (batches weighted by their size)."""
    was = model.training
    model.eval()
    total, count = 0.0, 0
    for batch in iterate(data, batch_size or 8192, shuffle=False):
        n = batch[0].shape[0] if isinstance(batch, (tuple, list)) and torch.is_tensor(batch[0]) else 1
        total += float(loss_fn(model, batch)) * n
        count += n
    model.train(was)
    if count == 0:
        raise SparsifyError("validation data produced no batches")
    return total / count


def fit(model: nn.Module, data, epochs: int, *, lr: float, loss_fn: Callable = mse_loss, lam_relu: float = 0.0,
        lam_id: float = 0.0, lam_reg: float = 0.0, batch_size: int | None = None, bar=None,
        generator: torch.Generator | None = None, grad_mask: Callable | None = None,
        lr_gates: float | None = None) -> float:
    """Train ``model`` for ``epochs`` epochs with Adam on the objective; return the last epoch's mean data loss.

    ``lr_gates`` is the learning rate of the gate logits (default ``lr``): the logits must
    travel several units in a few hundred steps, further than Adam moves weights at ``lr``.
    ``bar`` (a tqdm bar) is advanced once per epoch. ``grad_mask(model)`` is called after each
    backward pass (the pruning baseline uses it to keep pruned weights at zero).
    """
    logits = {id(g.logits) for _, g in gates_of(model) if bool(g.free_mask().any())}
    fixed_logits = {id(g.logits) for _, g in gates_of(model)} - logits
    params = [p for p in model.parameters() if p.requires_grad and p.numel() > 0 and id(p) not in logits
              and id(p) not in fixed_logits]
    groups = [{"params": params, "lr": lr}]
    gate_params = [p for p in model.parameters() if id(p) in logits]
    if gate_params:
        groups.append({"params": gate_params, "lr": lr if lr_gates is None else lr_gates})
    if not params or epochs <= 0:
        return math.nan
    opt = torch.optim.Adam(groups)
    model.train()
    last = math.nan
    for _ in range(int(epochs)):
        total_loss, batches = 0.0, 0
        for batch in iterate(data, batch_size, shuffle=True, generator=generator):
            opt.zero_grad(set_to_none=True)
            total, loss = objective(model, batch, loss_fn, lam_relu, lam_id, lam_reg)
            if not torch.isfinite(total):
                raise SparsifyError(f"the training objective became {float(total)}; lower the learning rate "
                                    f"(lr={lr}) or check the data for extreme values")
            total.backward()
            if grad_mask is not None:
                grad_mask(model)
            opt.step()
            total_loss += float(loss.detach())
            batches += 1
        last = total_loss / max(batches, 1)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{last:.3g}", refresh=False)
    return last


def set_tau(model: nn.Module, tau: float) -> None:
    """Set the Gumbel temperature of every gate of ``model``."""
    for _, g in gates_of(model):
        g.tau = float(tau)


__all__ = ["SparsifyError", "mse_loss", "fit", "evaluate", "objective", "weight_regularizer",
           "gate_regularizer", "iterate", "check_data", "set_tau", "GatedActivation"]
