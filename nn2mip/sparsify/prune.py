"""Baseline: L1-norm channel pruning (Li et al. 2016, "Pruning Filters for Efficient ConvNets").

A unit's score is the L1 norm of its incoming weights (its "filter"). At each budget
``eps_k`` the network keeps the ``eps_k`` best-scoring hidden units, the rest are removed
from the architecture (the paper's Appendix C removes masked neurons with NNI's speed-up),
and the smaller ReLU MLP is fine-tuned for ``epochs_per_round`` epochs.

Every layer is pruned by the same ratio (the budget is split in proportion to the widths).
Each layer keeps at least one unit while the budget allows (``eps_k >= number of layers``);
below that some hidden layer has no unit left and the pruned network is constant: pruning
can only zero units, never turn them into identities, which is the point of the comparison.
"""

from __future__ import annotations

import copy
import time
import warnings
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from nn2mip.sparsify.modules import PrunedMLP
from nn2mip.sparsify.rounds import _bar
from nn2mip.sparsify.spectrum import Spectrum, count_relus
from nn2mip.sparsify.training import SparsifyError, check_data, evaluate, fit, mse_loss


def _linears(model: nn.Module) -> list[nn.Linear]:
    lins = [m for m in model.modules() if isinstance(m, nn.Linear)]
    if len(lins) < 2:
        raise SparsifyError(f"prune_l1 needs an MLP (nn.Sequential of Linear layers and activations), got "
                            f"{type(model).__name__} with {len(lins)} Linear layers")
    return lins


def to_pruned_mlp(model: nn.Module) -> PrunedMLP:
    """A :class:`PrunedMLP` (plain ReLU MLP) with the weights of an MLP's Linear layers."""
    lins = _linears(model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zero-width layers warn on init
        out = PrunedMLP(lins[0].in_features, lins[-1].out_features, [m.out_features for m in lins[:-1]])
    with torch.no_grad():
        for dst, src in zip(_linears(out), lins):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
    return out


def allocate(scores: list[np.ndarray], budget: int) -> list[np.ndarray]:
    """Indices of the units each layer keeps: the same pruning ratio in every layer (Li et al.
    prune each layer by a ratio), as ``budget`` split over the layers in proportion to their
    widths (largest remainders), at least one unit per layer while ``budget >= len(scores)``;
    within a layer the units with the largest L1 norms stay."""
    widths = np.array([s.size for s in scores], float)
    budget = int(min(budget, widths.sum()))
    share = budget * widths / widths.sum()
    counts = np.floor(share).astype(int)
    if budget >= len(scores):
        counts = np.maximum(counts, 1)
    while counts.sum() > budget:  # the minimum of one per layer overshot: take from the widest share
        i = int(np.argmax(np.where(counts > 1, counts - share, -np.inf)))
        counts[i] -= 1
    for i in np.argsort(-(share - np.floor(share)), kind="stable"):  # largest remainders first
        if counts.sum() >= budget:
            break
        if counts[i] < widths[i]:
            counts[i] += 1
    return [np.sort(np.argsort(-s, kind="stable")[:c]) for s, c in zip(scores, counts)]


def prune_to(model: PrunedMLP, budget: int) -> PrunedMLP:
    """Remove all but ``budget`` hidden units of ``model`` by the L1 norm of their incoming weights."""
    lins = _linears(model)
    scores = [m.weight.detach().abs().sum(1).numpy() for m in lins[:-1]]
    kept = allocate(scores, budget)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        out = PrunedMLP(lins[0].in_features, lins[-1].out_features, [len(k) for k in kept])
    new = _linears(out)
    with torch.no_grad():
        prev = torch.arange(lins[0].in_features)
        for i, (dst, src) in enumerate(zip(new, lins)):
            rows = torch.as_tensor(kept[i]) if i < len(kept) else torch.arange(src.out_features)
            rows = rows.long()
            dst.weight.copy_(src.weight[rows][:, prev])
            dst.bias.copy_(src.bias[rows])
            prev = rows
    return out


def prune_l1(net: nn.Module, train_data, val_data, schedule: Sequence[int] = (25, 20, 15, 10, 6, 4, 2), *,
             epochs_initial: int = 200, epochs_per_round: int = 100, lam_reg: float = 0.0, lr: float = 1e-3,
             progress: bool = True, loss_fn: Callable | None = None, batch_size: int | None = 256,
             seed: int | None = 0, pretrained: bool = False) -> Spectrum:
    """L1 channel pruning at the budgets of ``schedule``: a :class:`Spectrum` of :class:`PrunedMLP` s.

    ``net`` is an MLP (a :class:`SparseMLP`, whose gates are ignored: every unit is a ReLU, or a
    plain ReLU ``nn.Sequential``); it is copied, trained ``epochs_initial`` epochs as a full ReLU
    model unless ``pretrained``, then pruned and fine-tuned round by round with the same
    epochs, data, loss and learning rate as :func:`~nn2mip.sparsify.sparsify`.
    """
    check_data(train_data, "train_data")
    check_data(val_data, "val_data")
    loss_fn = loss_fn or mse_loss
    model = to_pruned_mlp(copy.deepcopy(net))
    total = model.relu_count()
    sched = [int(e) for e in schedule]
    if any(a <= b for a, b in zip(sched, sched[1:])) or not sched or sched[0] >= total or min(sched) < 0:
        raise SparsifyError(f"the schedule must be strictly decreasing budgets below {total}, got {sched}")
    if seed is not None:
        torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed if seed is not None else 0)
    kw = dict(lr=lr, loss_fn=loss_fn, batch_size=batch_size, generator=gen, lam_reg=lam_reg)
    bar = _bar((0 if pretrained else epochs_initial) + epochs_per_round * len(sched), progress)
    spec = Spectrum(meta={"method": "l1_prune", "schedule": sched, "epochs_initial": epochs_initial,
                          "epochs_per_round": epochs_per_round, "lam_reg": lam_reg, "lr": lr,
                          "batch_size": batch_size, "seed": seed, "rounds": []})
    t0 = time.perf_counter()
    try:
        if not pretrained:
            bar.set_description("full model (pruning)")
            fit(model, train_data, epochs_initial, bar=bar, **kw)
        spec.add(copy.deepcopy(model).eval(), total, evaluate(model, val_data, loss_fn))
        for k, eps in enumerate(sched):
            model = prune_to(model, eps)
            bar.set_description(f"prune {k + 1}/{len(sched)}: eps={eps}")
            fit(model, train_data, epochs_per_round, bar=bar, **kw)
            n = count_relus(model)
            assert n <= eps, f"pruned model for eps={eps} has {n} ReLUs"
            err = evaluate(model, val_data, loss_fn)
            spec.add(copy.deepcopy(model).eval(), eps, err)
            spec.meta["rounds"].append({"eps": eps, "relus": n, "widths": model.config()["hidden"],
                                        "val_error": err, "seconds": round(time.perf_counter() - t0, 2)})
    finally:
        bar.close()
    spec.meta["seconds"] = round(time.perf_counter() - t0, 2)
    return spec


# ---------------------------------------------------------------------------- GNNs
def _gnn_layers(model) -> list[tuple[str, list[nn.Linear]]]:
    """``[(mlp name, its Linear layers)]`` of an :class:`~nn2mip.models.gnn.InteractionGNN`."""
    return [(name, [m for m in mlp if isinstance(m, nn.Linear)]) for name, mlp in model.mlps().items()]


def prune_gnn_to(model, budget: int):
    """L1 channel pruning of an :class:`~nn2mip.models.gnn.InteractionGNN` to ``budget`` hidden units.

    The hidden layers of the edge, pusher and node MLPs are pruned together, by the same ratio
    (:func:`allocate` over all eight layers, at least one unit each while the budget allows),
    keeping in each layer the units with the largest L1 norms of their incoming weights. The
    result is a new gated InteractionGNN of the smaller widths with every unit fixed to ReLU (so
    it lowers, compiles and counts like the sparsifier's models), normalisation copied.
    """
    from nn2mip.ir import RELU
    from nn2mip.models.gnn import InteractionGNN

    if not isinstance(model, InteractionGNN):
        raise SparsifyError(f"prune_gnn_to prunes an InteractionGNN, got {type(model).__name__}; use prune_to "
                            "for MLPs")
    layers = _gnn_layers(model)
    hidden = [lin for _, lins in layers for lin in lins[:-1]]
    kept = allocate([m.weight.detach().abs().sum(1).numpy() for m in hidden], budget)
    widths, k = {}, 0
    for name, lins in layers:
        widths[name] = [len(kept[k + i]) for i in range(len(lins) - 1)]
        k += len(lins) - 1
    cfg = dict(model.config(), gated=True, edge_hidden=widths["edge"], pusher_hidden=widths["pusher"],
               node_hidden=widths["node"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        out = InteractionGNN(**cfg)
    k = 0
    with torch.no_grad():
        for (_, src), (_, dst) in zip(layers, _gnn_layers(out)):
            prev = torch.arange(src[0].in_features)
            for i, (s, d) in enumerate(zip(src, dst)):
                rows = torch.as_tensor(kept[k + i]).long() if i < len(src) - 1 else torch.arange(s.out_features)
                d.weight.copy_(s.weight[rows][:, prev])
                d.bias.copy_(s.bias[rows])
                prev = rows
            k += len(src) - 1
        for name in ("pos_mean", "pos_std", "delta_mean", "delta_std", "normalization_fitted"):
            getattr(out, name).copy_(getattr(model, name))
    for g in out.gates():
        g.fix(slice(None), RELU)
    out.set_features(model.features)
    return out


def prune_gnn_l1(full, train_data, val_data, schedule: Sequence[int], *, epochs_per_round: int, lr: float,
                 loss_fn: Callable, lam_reg: float = 0.0, batch_size: int | None = 256, seed: int | None = 0,
                 progress: bool = True) -> Spectrum:
    """L1 channel pruning of a trained InteractionGNN at the budgets of ``schedule``, round by round.

    As :func:`prune_l1` for MLPs: prune (:func:`prune_gnn_to`) then fine-tune ``epochs_per_round``
    epochs with ``loss_fn`` (e.g. ``nn2mip.models.gnn.rollout_loss``). ``full`` is used as the
    first model, its units all ReLUs (a gated model's gates are fixed to ReLU on a copy).
    Returns a :class:`Spectrum`, full model first.
    """
    from nn2mip.ir import RELU
    from nn2mip.sparsify.rounds import check_schedule

    check_data(train_data, "train_data")
    check_data(val_data, "val_data")
    model = copy.deepcopy(full)
    for g in model.gates():
        g.fix(slice(None), RELU)
    total = int(model.relu_count())
    sched = check_schedule(list(schedule), total)
    if seed is not None:
        torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed if seed is not None else 0)
    spec = Spectrum(meta={"method": "l1_prune", "schedule": sched, "epochs_per_round": epochs_per_round, "lr": lr,
                          "lam_reg": lam_reg, "batch_size": batch_size, "seed": seed, "rounds": []})
    spec.add(copy.deepcopy(model).eval(), total, evaluate(model, val_data, loss_fn))
    bar = _bar(epochs_per_round * len(sched), progress)
    t0 = time.perf_counter()
    try:
        for k, eps in enumerate(sched):
            model = prune_gnn_to(model, eps)
            bar.set_description(f"L1 prune GNN {k + 1}/{len(sched)}: eps={eps}")
            fit(model.train(), train_data, epochs_per_round, lr=lr, loss_fn=loss_fn, lam_reg=lam_reg,
                batch_size=batch_size, generator=gen, bar=bar)
            model.eval()
            n = int(model.relu_count())
            assert n <= eps, f"pruned GNN for eps={eps} has {n} ReLUs"
            err = evaluate(model, val_data, loss_fn)
            spec.add(copy.deepcopy(model), eps, err)
            spec.meta["rounds"].append({"eps": eps, "relus": n, "widths": {k: v for k, v in model.config().items()
                                                                           if k.endswith("_hidden")},
                                        "val_error": err, "seconds": round(time.perf_counter() - t0, 2)})
    finally:
        bar.close()
    spec.meta["seconds"] = round(time.perf_counter() - t0, 2)
    return spec
