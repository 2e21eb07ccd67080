"""Sparsification in rounds (paper §3.4): from a full ReLU model to a spectrum of models
with at most ``eps_1 > eps_2 > ... > eps_K`` ReLUs.

The procedure, for any module containing :class:`~nn2mip.sparsify.gates.GatedActivation` s:

1. *initial*: all gated units fixed to ReLU, train ``epochs_initial`` epochs. This is the
   spectrum's first entry, the full model (the pruning baseline starts from it too).
2. *search*: free every unit (its logits start at ``init_probs``) and train weights and
   logits for ``epochs_search`` epochs on the objective
   ``E[L] + lam_relu sum pi^1 + lam_id sum pi^2 + lam_reg (R_L1 + R_L2)``.
   (The paper trains the full model jointly with the logits from the start; separating the
   two gives the all-ReLU full model the spectrum starts with.)
3. for each ``eps_k``: rank the still-free units by ``max(pi^2, pi^3)``, descending; fix all
   but the bottom ``eps_k`` to ID (``pi^2 >= pi^3``) or Zero; train ``epochs_per_round``
   epochs; save a copy with every unit fixed to its eval-mode kind: it has at most
   ``eps_k`` ReLUs (asserted).

Departures from the paper's text, each an option (measured on the PWA task, see
``nn2mip.sparsify.pwa_demo``): the gate logits get their own learning rate ``lr_gates``
(at the weights' lr they barely move in a few hundred steps); the free units' ``pi`` is
reset to ``init_probs`` after each ranking step (``reset_gates``; otherwise every ReLU in
use saturates at ``pi^1 ~ 1`` and the next ranking is arbitrary); a saved model may be
polished with its kinds frozen (``epochs_polish``); Zero units are dropped between rounds
(``compact``; same function).
"""

from __future__ import annotations

import copy
import time
from typing import Callable, Sequence

import torch
from torch import nn

from nn2mip.ir import ID, RELU, ZERO
from nn2mip.sparsify.gates import gates_of
from nn2mip.sparsify.spectrum import Spectrum, count_relus
from nn2mip.sparsify.training import SparsifyError, check_data, evaluate, fit, mse_loss, set_tau


def freeze_kinds(model: nn.Module) -> nn.Module:
    """A copy of ``model`` in eval mode with every gated unit fixed to its eval-mode kind."""
    m = copy.deepcopy(model)
    for _, g in gates_of(m):
        g.fixed.copy_(g.eval_kinds())
    return m.eval()


def fix_round(model: nn.Module, eps: int) -> dict:
    """One ranking step: keep the ``eps`` free units least likely to be ID/Zero, fix the rest.

    Returns counts ``{"fixed_id", "fixed_zero", "free"}``.
    """
    gates = [g for _, g in gates_of(model)]
    scores, where = [], []
    for gi, g in enumerate(gates):
        free = torch.nonzero(g.free_mask()).reshape(-1)
        pi = g.probs()[free]
        scores.append(torch.maximum(pi[:, ID], pi[:, ZERO]))
        where += [(gi, int(u), bool(pi[j, ID] >= pi[j, ZERO])) for j, u in enumerate(free)]
    if not where:
        return {"fixed_id": 0, "fixed_zero": 0, "free": 0}
    score = torch.cat(scores)
    n_fix = max(0, len(where) - int(eps))
    # descending by max(pi2, pi3); a stable sort keeps ties in module order (deterministic)
    order = torch.sort(score, descending=True, stable=True).indices[:n_fix]
    n_id = n_zero = 0
    for j in order.tolist():
        gi, u, is_id = where[j]
        gates[gi].fix([u], ID if is_id else ZERO)
        n_id += is_id
        n_zero += not is_id
    return {"fixed_id": n_id, "fixed_zero": n_zero, "free": len(where) - n_fix}


def _init_logits(model: nn.Module, init_probs, free_only: bool = False) -> None:
    if init_probs is None:
        return
    p = torch.as_tensor(init_probs, dtype=torch.float32).reshape(3)
    if torch.any(p <= 0):
        raise SparsifyError(f"init_probs must be three positive numbers, got {p.tolist()}")
    with torch.no_grad():
        for _, g in gates_of(model):
            rows = g.free_mask() if free_only else torch.ones(g.num_units, dtype=torch.bool)
            g.logits[rows] = torch.log(p / p.sum())


def check_schedule(schedule: Sequence[int], total: int) -> list[int]:
    sched = [int(e) for e in schedule]
    if not sched:
        raise SparsifyError("the schedule is empty; give decreasing ReLU budgets, e.g. [25, 20, 15, 10, 6, 4, 2]")
    if any(e < 0 for e in sched) or any(a <= b for a, b in zip(sched, sched[1:])):
        raise SparsifyError(f"the schedule must be strictly decreasing non-negative ReLU budgets, got {sched}")
    if sched[0] >= total:
        raise SparsifyError(f"the first budget {sched[0]} is not below the model's {total} gated units")
    return sched


def sparsify(net: nn.Module, train_data, val_data, schedule: Sequence[int] = (25, 20, 15, 10, 6, 4, 2), *,
             epochs_initial: int = 200, epochs_per_round: int = 100, epochs_search: int | None = None,
             lam_relu: float = 2e-3, lam_id: float = 1e-4, lam_reg: float = 0.0, lr: float = 1e-3,
             lr_gates: float | None = 1e-2, epochs_polish: int = 0,
             tau: float = 1.0, straight_through: bool = True, init_probs=(0.6, 0.2, 0.2),
             progress: bool = True, loss_fn: Callable | None = None, batch_size: int | None = 256,
             seed: int | None = 0, pretrained: bool = False, compact: bool = True,
             reset_gates: bool = True, retries: int = 0, retry_ratio: float = 10.0,
             retry_floor: float = 1e-3, on_round: Callable | None = None) -> Spectrum:
    """Sparsify ``net`` in rounds and return the :class:`Spectrum` of models (full model first).

    Args:
        net: any module containing :class:`GatedActivation` units (trained in place: pass a copy
            to keep the original; with ``compact`` the rounds may go on with a smaller copy).
        train_data, val_data: ``(X, Y)`` tensors, or iterables of batches for a custom ``loss_fn``
            (see :mod:`nn2mip.sparsify.training`).
        schedule: strictly decreasing ReLU budgets ``eps_k``.
        epochs_initial: epochs of the all-ReLU full model (0 with ``pretrained=True``).
        epochs_per_round: fine-tuning epochs after each ranking step.
        epochs_search: epochs learning the logits with every unit free (default ``epochs_per_round``).
        lam_relu, lam_id, lam_reg: weights of ``sum pi^1``, ``sum pi^2`` and ``R_L1 + R_L2``.
        lr: Adam learning rate of the weights. lr_gates: of the gate logits (None: ``lr``).
        epochs_polish: after each round, train the saved copy (kinds frozen) this many epochs
            more, weights only; the rounds go on from the unpolished model.
        tau: Gumbel temperature. straight_through: one-hot samples.
        init_probs: ``pi`` every unit starts the search with (None: keep the model's logits).
        loss_fn: ``loss_fn(model, batch) -> loss``; default MSE on ``(X, Y)`` batches.
        batch_size: minibatch rows for ``(X, Y)`` data (None: full batch).
        seed: seeds torch for reproducible runs (None: leave the global RNG alone).
        pretrained: ``net`` is already trained as a ReLU model; skip the initial phase.
        reset_gates: after each ranking step, reset the free units' ``pi`` to ``init_probs``.
            Fine-tuning drives the ``pi^1`` of every ReLU the fit uses to ~1 (the softmax
            saturates and ``lam_relu`` no longer moves it), which makes the next ranking
            arbitrary; re-arming the gates lets each round re-rank the remaining units.
            ``False`` keeps ``pi`` across rounds as the paper describes.
        retries, retry_ratio, retry_floor: a round whose validation error exceeds both
            ``retry_ratio`` x the previous round's and ``retry_floor`` is redone up to ``retries``
            times from the model before its cut (pi re-learned among the same free units for
            ``epochs_per_round`` epochs, then ranked and cut again); the best attempt is kept.
            (A cut that keeps the wrong units cannot be repaired by fine-tuning.)
        compact: after each ranking step, drop Zero units of models that have ``compact()``
            (:class:`SparseMLP`): same function, fewer flops, smaller saved models.
        on_round: ``on_round(k, eps, model, info)`` called after each round (logging hooks).
    """
    gates = gates_of(net)
    if not gates:
        raise SparsifyError(f"{type(net).__name__} contains no GatedActivation units; build it from "
                            "nn2mip.sparsify.GatedActivation (or use SparseMLP) to sparsify it")
    total = sum(g.num_units for _, g in gates)
    sched = check_schedule(schedule, total)
    check_data(train_data, "train_data")
    check_data(val_data, "val_data")
    loss_fn = loss_fn or mse_loss
    epochs_search = epochs_per_round if epochs_search is None else int(epochs_search)
    if seed is not None:
        torch.manual_seed(seed)
    gen = torch.Generator()  # minibatch order
    if seed is not None:
        gen.manual_seed(seed)
    else:
        gen.seed()
    for _, g in gates:
        g.hard = bool(straight_through)
    set_tau(net, tau)
    kw = dict(lr=lr, loss_fn=loss_fn, batch_size=batch_size, generator=gen)
    n_epochs = ((0 if pretrained else epochs_initial) + epochs_search
                + (epochs_per_round + epochs_polish) * len(sched))
    bar = _bar(n_epochs, progress)
    spec = Spectrum(meta={"method": "gumbel", "schedule": sched, "epochs_initial": epochs_initial,
                          "epochs_search": epochs_search, "epochs_per_round": epochs_per_round,
                          "lam_relu": lam_relu, "lam_id": lam_id, "lam_reg": lam_reg, "lr": lr, "lr_gates": lr_gates,
                          "epochs_polish": epochs_polish, "reset_gates": reset_gates, "retries": retries,
                          "retry_ratio": retry_ratio, "retry_floor": retry_floor, "tau": tau,
                          "straight_through": straight_through, "batch_size": batch_size, "seed": seed,
                          "rounds": []})
    t0 = time.perf_counter()
    try:
        # 1. the full all-ReLU model
        for _, g in gates:
            g.fix(slice(None), RELU)
        if not pretrained:
            bar.set_description("full model")
            fit(net, train_data, epochs_initial, lam_reg=lam_reg, bar=bar, **kw)
        full = freeze_kinds(net)
        spec.add(full, total, evaluate(full, val_data, loss_fn))
        # 2. learn the logits with every unit free
        for _, g in gates:
            g.unfix()
        _init_logits(net, init_probs)
        bar.set_description("search")
        fit(net, train_data, epochs_search, lam_relu=lam_relu, lam_id=lam_id, lam_reg=lam_reg, bar=bar,
            lr_gates=lr_gates, **kw)
        # 3. the rounds
        prev_err = spec.val_errors[0]
        for k, eps in enumerate(sched):
            before = copy.deepcopy(net) if retries else None
            best, errors = None, []
            for attempt in range(retries + 1):
                if attempt:
                    # the cut lost the fit: go back, re-learn pi among the same free units, cut again
                    net = copy.deepcopy(before)
                    _init_logits(net, init_probs, free_only=True)
                    bar.set_description(f"round {k + 1}/{len(sched)}: eps={eps}, retry {attempt}")
                    fit(net, train_data, epochs_per_round, lam_relu=lam_relu, lam_id=lam_id, lam_reg=lam_reg,
                        lr_gates=lr_gates, bar=bar, **kw)
                net, model, info = _round(net, eps, k, len(sched), train_data, val_data, bar, kw, lam_relu=lam_relu,
                                          lam_id=lam_id, lam_reg=lam_reg, lr_gates=lr_gates,
                                          epochs_per_round=epochs_per_round, epochs_polish=epochs_polish,
                                          init_probs=init_probs if reset_gates else None, compact=compact,
                                          loss_fn=loss_fn)
                info["attempt"] = attempt
                errors.append(info["val_error"])
                if best is None or info["val_error"] < best[2]["val_error"]:
                    best = (net, model, info)
                if info["val_error"] <= max(retry_ratio * prev_err, retry_floor):
                    break
            net, model, info = best
            info["attempt_errors"] = errors
            spec.add(model, eps, info["val_error"])
            info["seconds"] = round(time.perf_counter() - t0, 2)
            spec.meta["rounds"].append(info)
            prev_err = info["val_error"]
            if on_round is not None:
                on_round(k, eps, model, info)
    finally:
        bar.close()
    spec.meta["seconds"] = round(time.perf_counter() - t0, 2)
    return spec


def _round(net, eps, k, n_rounds, train_data, val_data, bar, kw, *, lam_relu, lam_id, lam_reg, lr_gates,
           epochs_per_round, epochs_polish, init_probs, compact, loss_fn):
    """Rank and fix, fine-tune, freeze (and polish) one round: ``(net, saved model, info)``."""
    info = fix_round(net, eps)
    _init_logits(net, init_probs, free_only=True)
    if compact and hasattr(net, "compact"):
        net = net.compact()  # Zero units cost time and change nothing
    bar.set_description(f"round {k + 1}/{n_rounds}: eps={eps}")
    fit(net, train_data, epochs_per_round, lam_relu=lam_relu, lam_id=lam_id, lam_reg=lam_reg, bar=bar,
        lr_gates=lr_gates, **kw)
    model = freeze_kinds(net)
    if epochs_polish:
        fit(model, train_data, epochs_polish, lam_reg=lam_reg, bar=bar, **kw)
        model.eval()
    n = count_relus(model)
    assert n <= eps, f"round {k + 1}: the model for eps={eps} has {n} ReLUs in evaluation mode"
    info.update(eps=eps, relus=n, val_error=evaluate(model, val_data, loss_fn))
    return net, model, info


def _bar(total: int, progress: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="epoch", disable=not progress, dynamic_ncols=True, leave=False)
