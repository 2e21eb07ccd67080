"""``nn2mip train DATA -o MODEL.pt``: train a dynamics model on a dataset's trajectories."""

from __future__ import annotations

import argparse
import json

from nn2mip.commands.arguments import positive_count, positive_number
from nn2mip.errors import Nn2mipError

MODELS = ("mlp",)
QUICK = {"epochs": 10, "patience": 5}


class TrainArgumentError(Nn2mipError, ValueError):
    """A command-line value that cannot be used."""


def _int_list(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()] if text.strip() else []
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated widths like 256,256,256, got {text!r}") from None
    if any(v < 1 for v in vals):
        raise argparse.ArgumentTypeError(f"layer widths must be positive, got {text!r}")
    return vals


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("train", help="train a dynamics model on a dataset",
                              description="Train an autoregressive dynamics model on the multi-step simulation "
                                          "error (history window, rollout loss, early stopping on validation "
                                          "episodes) and save an nn2mip checkpoint with its metadata.")
    p.add_argument("data", metavar="DATA", help="dataset .npz written by 'nn2mip collect'")
    p.add_argument("--model", choices=MODELS, default="mlp", help="model class (default: mlp)")
    p.add_argument("--hidden", type=_int_list, default=[256, 256, 256],
                   help="hidden widths, comma-separated (default: 256,256,256; '' for an affine model)")
    p.add_argument("--history", type=positive_count, default=1, help="past (state, action) pairs the model reads (default 1)")
    p.add_argument("--rollout", type=positive_count, default=5, help="autoregressive steps in the loss (default 5)")
    p.add_argument("--epochs", type=positive_count, default=None, help="maximum epochs (default 200; 10 with --quick)")
    p.add_argument("--lr", type=positive_number, default=5e-4, help="Adam learning rate (default 5e-4, the paper's)")
    p.add_argument("--batch-size", type=positive_count, default=256, help="training windows per optimiser step")
    p.add_argument("--patience", type=positive_count, default=None,
                   help="stop after this many epochs without a better validation loss (default 20; 5 with --quick)")
    p.add_argument("--val-fraction", type=float, default=0.1, help="fraction of episodes held out (default 0.1)")
    p.add_argument("--frame", choices=("world", "object"), default="world",
                   help="model inputs as recorded (default) or relative to the object's centre: translation "
                        "invariant, a linear input map that the MIP keeps exact (pushing tasks: push_t, rope)")
    p.add_argument("--no-residual", dest="residual", action="store_false", help="predict y_{t+1}, not y_{t+1} - y_t")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial weights and the validation split")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--quick", action="store_true", help="a short run (10 epochs) to check the pipeline")
    p.add_argument("--horizon", type=positive_count, default=10, help="horizon of the reported prediction error (default 10)")
    p.add_argument("--report", default=None, metavar="JSON", help="also write the training report as JSON")
    p.add_argument("-o", "--output", required=True, metavar="MODEL.pt", help="checkpoint to write")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=run)


def _object_frame(dataset, history: int):
    """The dataset's task's ``object_frame_map``, or an error that names the tasks that have one."""
    from nn2mip.envs import make

    task = dataset.meta.get("task")
    if task is None:
        raise TrainArgumentError("--frame object needs the dataset's task (meta 'task'), and this dataset has "
                                 "none: collect it with `nn2mip collect`, or use --frame world")
    from nn2mip.errors import RegistryError

    try:
        env = make(task, **dataset.meta.get("env_kwargs", {}))
    except RegistryError as exc:
        raise TrainArgumentError(f"--frame object: {exc}; use --frame world") from None
    try:
        return env.object_frame_map(history)
    except (AttributeError, NotImplementedError):
        raise TrainArgumentError(f"--frame object: task {task!r} has no object frame (pushing tasks with keypoint "
                                 "observations do: push_t, rope); use --frame world") from None


def run(args) -> int:
    from nn2mip.checkpoint import save_checkpoint
    from nn2mip.data import load_dataset
    from nn2mip.fileio import atomic_path, check_writable
    from nn2mip.train import checkpoint_meta, train_dynamics

    for name in ("history", "rollout", "batch_size", "horizon"):
        if getattr(args, name) < 1:
            raise TrainArgumentError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if not 0 < args.val_fraction < 1:
        raise TrainArgumentError(f"--val-fraction must lie in (0, 1), got {args.val_fraction}")
    # refuse before training, not after minutes of work
    check_writable(args.output, args.force)
    if args.report:
        check_writable(args.report, args.force)
    epochs = args.epochs if args.epochs is not None else (QUICK["epochs"] if args.quick else 200)
    patience = args.patience if args.patience is not None else (QUICK["patience"] if args.quick else 20)

    dataset = load_dataset(args.data)
    print(f"dataset {args.data}: task {dataset.meta.get('task')!r}, {dataset.episodes} episodes, "
          f"{dataset.transitions} transitions, obs {dataset.obs_dim}, action {dataset.action_dim}")
    input_map = _object_frame(dataset, args.history) if args.frame == "object" else None
    model, report = train_dynamics(dataset, input_map=input_map, hidden=args.hidden, history=args.history, rollout=args.rollout,
                                   epochs=epochs, lr=args.lr, batch_size=args.batch_size,
                                   val_fraction=args.val_fraction, patience=patience, residual=args.residual,
                                   seed=args.seed, progress=args.progress, device=args.device,
                                   eval_horizon=args.horizon)
    meta = checkpoint_meta(model, dataset, report, dataset_path=args.data)
    save_checkpoint(args.output, model.cpu(), meta, force=args.force)
    if args.report:
        with atomic_path(args.report, force=args.force) as tmp:
            tmp.write_text(json.dumps(report, indent=2))
    m = report["val_metrics"]
    print(f"trained {report['epochs_run']} epochs in {report['seconds']:.1f} s (best epoch {report['best_epoch']}, "
          f"validation rollout loss {report['best_val_loss']:.4g}; {report['train_windows']} training windows)")
    print(f"validation {m['metric']} (median over {m['windows']} windows): "
          f"1-step {m['one_step']:.4g} ({m['one_step_pct']:.2f}% of range), "
          f"{m['horizon']}-step {m['horizon_step']:.4g} ({m['horizon_step_pct']:.2f}% of range)")
    print(f"wrote {args.output}")
    return 0
