"""L1 channel pruning (Li et al. 2016) of a :class:`~nn2mip.models.mlp.DynamicsMLP`, keeping its
history, normalisation and residual (``nn2mip.sparsify.prune_l1`` works on plain MLPs only):
the baseline the sparsifier is compared with.
"""

from __future__ import annotations

import copy
import time

import torch

from nn2mip.experiments.common import ExperimentError


def gated_copy(model):
    """A gated :class:`DynamicsMLP` with ``model``'s weights and every unit fixed to ReLU.

    The sparsifier needs gated units; fixed to ReLU they compute exactly what ``model`` does.
    """
    from nn2mip.ir import RELU
    from nn2mip.models.mlp import DynamicsMLP

    net = DynamicsMLP(**dict(model.config(), gated=True))
    missing, unexpected = net.load_state_dict(model.state_dict(), strict=False)
    if unexpected or any(not k.endswith((".logits", ".fixed")) for k in missing):
        raise ExperimentError(f"the weights of a {type(model).__name__} do not fit a gated DynamicsMLP "
                              f"(missing {missing[:4]}, unexpected {unexpected[:4]})")
    for g in net.gates():
        g.fix(slice(None), RELU)
    return net.eval()


def _with_linears(template, linears):
    """A gated DynamicsMLP like ``template`` (normalisation, history) with new Linear layers, all ReLU."""
    from torch import nn

    from nn2mip.ir import RELU
    from nn2mip.models.mlp import DynamicsMLP

    out = DynamicsMLP(**dict(template.config(), gated=True, hidden=[m.out_features for m in linears[:-1]]))
    with torch.no_grad():
        for dst, src in zip([m for m in out.net if isinstance(m, nn.Linear)], linears):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        for name in ("in_mean", "in_std", "out_mean", "out_std", "normalization_fitted"):
            getattr(out, name).copy_(getattr(template, name))
    for g in out.gates():
        g.fix(slice(None), RELU)
    return out


def prune_l1_dynamics(full, train_data, val_data, schedule, *, epochs_per_round: int, lr: float,
                      lam_reg: float = 0.0, batch_size: int = 256, seed: int = 0, progress: bool = True):
    """L1 channel pruning of a trained :class:`DynamicsMLP` at the budgets of ``schedule``.

    Round by round (as :func:`nn2mip.sparsify.prune_l1`, the same allocation
    ``nn2mip.sparsify.prune.prune_to``): keep the ``eps`` hidden units with the largest L1
    norms of their incoming weights, every layer pruned by the same ratio, then fine-tune
    ``epochs_per_round`` epochs on the rollout loss of ``train_data``. The pruned models are
    gated DynamicsMLPs with every unit fixed to ReLU (so they lower, compile and count like the
    sparsifier's). Returns a :class:`~nn2mip.sparsify.Spectrum`, full model first.
    """
    from torch import nn

    from nn2mip.sparsify import Spectrum, count_relus
    from nn2mip.sparsify.prune import prune_to, to_pruned_mlp
    from nn2mip.sparsify.rounds import check_schedule
    from nn2mip.sparsify.training import evaluate, fit
    from nn2mip.train import rollout_loss

    model = gated_copy(full)
    total = count_relus(model)
    sched = check_schedule(schedule, total)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    spec = Spectrum(meta={"method": "l1_prune", "schedule": sched, "epochs_per_round": epochs_per_round, "lr": lr,
                          "lam_reg": lam_reg, "batch_size": batch_size, "seed": seed, "rounds": []})
    spec.add(copy.deepcopy(model).eval(), total, evaluate(model, val_data, rollout_loss))
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    bar = tqdm(total=epochs_per_round * len(sched), unit="epoch", disable=not progress, leave=False)
    try:
        for k, eps in enumerate(sched):
            pruned = prune_to(to_pruned_mlp(model.net), eps)
            model = _with_linears(model, [m for m in pruned if isinstance(m, nn.Linear)])
            bar.set_description(f"L1 prune {k + 1}/{len(sched)}: eps={eps}")
            fit(model, train_data, epochs_per_round, lr=lr, loss_fn=rollout_loss, lam_reg=lam_reg,
                batch_size=batch_size, generator=gen, bar=bar)
            model.eval()
            err = evaluate(model, val_data, rollout_loss)
            spec.add(copy.deepcopy(model), eps, err)
            spec.meta["rounds"].append({"eps": eps, "relus": count_relus(model), "widths": list(model.hidden),
                                        "val_error": err, "seconds": round(time.perf_counter() - t0, 2)})
    finally:
        bar.close()
    spec.meta["seconds"] = round(time.perf_counter() - t0, 2)
    return spec
