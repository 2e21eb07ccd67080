"""``nn2mip sparsify DATA --hidden 256,256,256 --schedule 36,24,18,15 -o runs/push/``.

DATA is either a trajectory dataset (``nn2mip collect``; a gated ``DynamicsMLP`` is fit on
the multi-step rollout loss of ``nn2mip.train``) or a supervised ``.npz`` with arrays ``X``
and ``Y`` (a :class:`~nn2mip.sparsify.SparseMLP` is fit on the MSE; e.g. PWA data from
``nn2mip.envs.pwa.save_npz``). The output folder receives the spectrum (one checkpoint per
ReLU budget plus ``spectrum.json``), and with ``--baseline`` the L1-pruning spectrum in
``OUT/pruned/``.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

from nn2mip.commands.arguments import non_negative_count, non_negative_number, positive_count, positive_number
from nn2mip.errors import Nn2mipError

QUICK = {"epochs_initial": 5, "epochs_search": 2, "epochs_per_round": 2, "epochs_polish": 1}


class SparsifyArgumentError(Nn2mipError, ValueError):
    """A command-line value that cannot be used."""


def _int_list(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers like 36,24,18,15, got {text!r}") from None
    if not vals or any(v < 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected non-negative comma-separated integers, got {text!r}")
    return vals


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "sparsify", help="sparsify a dynamics model in rounds into a spectrum of models",
        description="Train a gated ReLU/ID/Zero MLP and sparsify it in rounds (Gumbel-softmax, paper §3.2-3.4) "
                    "into a spectrum of models with at most eps_k ReLUs each; print ReLU count vs validation "
                    "error.")
    p.add_argument("data", metavar="DATA", help="trajectory dataset .npz (nn2mip collect) or an .npz with X and Y")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the spectrum")
    p.add_argument("--hidden", type=_int_list, default=[256, 256, 256], help="hidden widths (default 256,256,256)")
    p.add_argument("--schedule", type=_int_list, default=[36, 24, 18, 15],
                   help="strictly decreasing ReLU budgets (default 36,24,18,15)")
    p.add_argument("--model", default=None, metavar="MODEL.pt",
                   help="start from a trained DynamicsMLP checkpoint (nn2mip train) instead of training the "
                        "full model; its hidden widths and history are used")
    p.add_argument("--epochs-initial", type=non_negative_count, default=200, help="epochs of the full ReLU model (default 200)")
    p.add_argument("--epochs-search", type=positive_count, default=None,
                   help="epochs learning the gates with all units free (default: --epochs-per-round)")
    p.add_argument("--epochs-per-round", type=positive_count, default=400, help="fine-tuning epochs per round (default 400)")
    p.add_argument("--epochs-polish", type=non_negative_count, default=0,
                   help="weights-only epochs on each saved model with its kinds frozen (default 0)")
    p.add_argument("--lam-relu", type=non_negative_number, default=2e-3, help="weight of sum pi^ReLU (default 2e-3, pushing)")
    p.add_argument("--lam-id", type=non_negative_number, default=1e-4, help="weight of sum pi^ID (default 1e-4)")
    p.add_argument("--lam-reg", type=non_negative_number, default=3e-4, help="weight of the L1+L2 weight penalty (default 3e-4)")
    p.add_argument("--lr", type=positive_number, default=5e-4, help="Adam learning rate of the weights (default 5e-4)")
    p.add_argument("--lr-gates", type=positive_number, default=1e-2, help="Adam learning rate of the gate logits (default 1e-2)")
    p.add_argument("--tau", type=positive_number, default=1.0, help="Gumbel-softmax temperature (default 1)")
    p.add_argument("--soft", action="store_true", help="soft Gumbel samples instead of straight-through one-hot")
    p.add_argument("--batch-size", type=positive_count, default=256, help="rows or windows per optimiser step")
    p.add_argument("--history", type=positive_count, default=1, help="trajectory data: past steps the model reads (default 1)")
    p.add_argument("--rollout", type=positive_count, default=1,
                   help="trajectory data: autoregressive steps in the loss (default 1: one-step prediction, "
                        "as the paper trains its sparsified models)")
    p.add_argument("--val-fraction", type=float, default=0.1, help="held-out fraction (episodes or rows)")
    p.add_argument("--retries", type=non_negative_count, default=0,
                   help="redo a round up to N times when its validation error jumps 10x (default 0)")
    p.add_argument("--baseline", action="store_true", help="also run L1 channel pruning at the same budgets")
    p.add_argument("--seed", type=int, default=0, help="seed of the weights, the Gumbel noise and the split")
    p.add_argument("--quick", action="store_true", help="a few epochs per phase, to check the pipeline")
    p.add_argument("--force", action="store_true", help="overwrite an existing spectrum in DIR")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=run)


SUPERVISED = "an .npz with arrays X (N, in) and Y (N, out)"


def _arrays(path) -> dict:
    """The data file's arrays (one clear line on a missing, damaged or foreign file)."""
    from nn2mip.data import load_npz

    return load_npz(path, "data file", f"a trajectory dataset (`nn2mip collect`) or {SUPERVISED}")


def _is_supervised(path) -> bool:
    """Whether the file holds X and Y arrays (read from the archive's names; a damaged file is
    explained by the loader that reads it next)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return {"X.npy", "Y.npy"} <= set(z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


def _supervised(args):
    """(net, train, val, loss_fn, finish(model) -> model in raw units, meta)."""
    import numpy as np
    import torch

    from nn2mip.sparsify import SparseMLP
    from nn2mip.sparsify.modules import fold_normalization

    arrays = _arrays(args.data)
    try:
        X, Y = np.asarray(arrays["X"], np.float32), np.asarray(arrays["Y"], np.float32)
    except (TypeError, ValueError):
        raise SparsifyArgumentError(f"{args.data}: X and Y must be numeric arrays; expected {SUPERVISED}") from None
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise SparsifyArgumentError(f"{args.data}: X or Y contains NaN or infinite values")
    if len(X) < 2:
        raise SparsifyArgumentError(f"{args.data}: {len(X)} rows; training and validation need at least 2")
    if X.ndim != 2 or Y.ndim not in (1, 2) or X.shape[0] != Y.shape[0]:
        raise SparsifyArgumentError(f"{args.data}: X must be (N, in) and Y (N, out) with the same N; got {X.shape}, "
                                    f"{Y.shape}")
    Y = Y.reshape(len(Y), -1)
    rng = np.random.default_rng(args.seed)
    idx = rng.permutation(len(X))
    n_val = max(1, int(round(args.val_fraction * len(X))))
    va, tr = idx[:n_val], idx[n_val:]
    xm, xs = X[tr].mean(0), X[tr].std(0) + 1e-8
    ym, ys = Y[tr].mean(0), Y[tr].std(0) + 1e-8

    def t(a):
        return torch.as_tensor(a, dtype=torch.float32)
    train = (t((X[tr] - xm) / xs), t((Y[tr] - ym) / ys))
    val = (t((X[va] - xm) / xs), t((Y[va] - ym) / ys))
    net = SparseMLP(X.shape[1], Y.shape[1], args.hidden)

    def finish(model):
        return fold_normalization(copy.deepcopy(model), xm, xs, ym, ys).eval()
    meta = {"task": "supervised", "in_dim": int(X.shape[1]), "out_dim": int(Y.shape[1]),
            "input_low": X.min(0).tolist(), "input_high": X.max(0).tolist(), "dataset": str(Path(args.data).resolve()),
            "val_error_units": "MSE of standardised outputs"}
    return net, train, val, None, finish, lambda m: meta, False


def _trajectories(args):
    from nn2mip.checkpoint import load_model
    from nn2mip.data import load_dataset
    from nn2mip.models.mlp import DynamicsMLP
    from nn2mip.train import checkpoint_meta, fit_normalization, rollout_loss, split_windows

    ds = load_dataset(args.data)
    pretrained = args.model is not None
    if pretrained:
        base, _ = load_model(args.model)
        if not isinstance(base, DynamicsMLP):
            raise SparsifyArgumentError(f"--model {args.model} holds a {type(base).__name__}; sparsify starts from "
                                        "a DynamicsMLP checkpoint (nn2mip train)")
        net = DynamicsMLP(**dict(base.config(), gated=True))
        missing, unexpected = net.load_state_dict(base.state_dict(), strict=False)
        if unexpected or any(not k.endswith((".logits", ".fixed")) for k in missing):
            raise SparsifyArgumentError(f"--model {args.model}: its weights do not fit a gated DynamicsMLP "
                                        f"(missing {missing[:4]}, unexpected {unexpected[:4]})")
        if (net.obs_dim, net.action_dim) != (ds.obs_dim, ds.action_dim):
            raise SparsifyArgumentError(f"--model maps {net.obs_dim} states / {net.action_dim} actions, the dataset "
                                        f"has {ds.obs_dim} / {ds.action_dim}")
    else:
        net = DynamicsMLP(ds.obs_dim, ds.action_dim, hidden=args.hidden, history=args.history, gated=True)
        train_ds, _ = ds.split(args.val_fraction, seed=args.seed)
        fit_normalization(net, train_ds)
    train, val = split_windows(ds, net.history, args.rollout, val_fraction=args.val_fraction, seed=args.seed)
    if train[0].shape[0] == 0 or val[0].shape[0] == 0:
        raise SparsifyArgumentError(f"{args.data}: no windows of {net.history + args.rollout} states in the training or "
                                    "validation episodes; lower --history/--rollout or collect longer episodes")

    def meta_of(model):
        return {**checkpoint_meta(model, ds, dataset_path=args.data),
                "val_error_units": f"{args.rollout}-step rollout loss (normalised)"}
    return net, train, val, rollout_loss, (lambda m: m), meta_of, pretrained


def run(args) -> int:
    import torch

    from nn2mip.fileio import check_writable
    from nn2mip.sparsify import prune_l1, sparsify

    out = Path(args.output)
    check_writable(out / "spectrum.json", args.force)  # refuse before training, not after
    if args.baseline:
        check_writable(out / "pruned" / "spectrum.json", args.force)
    for name in ("batch_size", "history", "rollout"):
        if getattr(args, name) < 1:
            raise SparsifyArgumentError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if not 0 < args.val_fraction < 1:
        raise SparsifyArgumentError(f"--val-fraction must lie in (0, 1), got {args.val_fraction}")
    epochs = {"epochs_initial": args.epochs_initial, "epochs_search": args.epochs_search,
              "epochs_per_round": args.epochs_per_round, "epochs_polish": args.epochs_polish}
    if args.quick:
        epochs = dict(QUICK)
    torch.set_num_threads(min(torch.get_num_threads(), 2))
    torch.manual_seed(args.seed)
    if _is_supervised(args.data):
        net, train, val, loss_fn, finish, meta_of, pretrained = _supervised(args)
        kind = "supervised (X, Y): SparseMLP on the MSE"
    else:
        net, train, val, loss_fn, finish, meta_of, pretrained = _trajectories(args)
        kind = f"trajectories: gated DynamicsMLP on the {args.rollout}-step rollout loss"
    print(f"{args.data}: {kind}; {train[0].shape[0]} training / {val[0].shape[0]} validation rows; "
          f"schedule {args.schedule}")
    spec = sparsify(net, train, val, schedule=args.schedule, lam_relu=args.lam_relu, lam_id=args.lam_id,
                    lam_reg=args.lam_reg, lr=args.lr, lr_gates=args.lr_gates, tau=args.tau,
                    straight_through=not args.soft, retries=args.retries, batch_size=args.batch_size, loss_fn=loss_fn,
                    progress=args.progress, seed=args.seed, pretrained=pretrained, **epochs)
    full_normalised = spec.models[0]
    spec.models = [finish(m) for m in spec.models]
    _save(spec, out, meta_of, args.force)
    print("\nGumbel sparsification (ReLU count vs validation error):")
    print(spec.table())
    if args.baseline:
        if loss_fn is not None:
            raise SparsifyArgumentError("--baseline (L1 pruning) supports supervised X/Y data only in this version "
                                        "(the pruned models are plain MLPs, without the dynamics model's history "
                                        "and normalisation); the Gumbel spectrum above was saved")
        base = prune_l1(full_normalised, train, val, schedule=args.schedule, epochs_initial=0, pretrained=True,
                        epochs_per_round=epochs["epochs_per_round"] + epochs["epochs_polish"], lr=args.lr,
                        lam_reg=args.lam_reg, batch_size=args.batch_size, progress=args.progress, seed=args.seed)
        base.models = [finish(m) for m in base.models]
        _save(base, out / "pruned", meta_of, args.force)
        print("\nL1 channel pruning baseline:")
        print(base.table())
    print(f"\nwrote {out}/spectrum.json and {len(spec)} checkpoints")
    return 0


def _save(spec, out: Path, meta_of, force: bool) -> None:
    from nn2mip.fileio import ensure_parent

    ensure_parent(out / "spectrum.json")  # announces a new folder
    spec.save(out, force=force, meta_fn=meta_of)
