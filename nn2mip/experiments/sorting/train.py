"""Object sorting (reference §4, Appendix "Object Sorting"): a GNN trained on 2 objects,
sparsified, and evaluated on 2-8 objects.

Steps:

1. collect random pushes in the sorting environment with 2 objects (the paper: 150,000);
2. train a gated :class:`~nn2mip.models.gnn.InteractionGNN` (64 hidden units, 512 ReLUs)
   and sparsify it in rounds (``nn2mip.sparsify.sparsify``; the paper's lambda_ReLU 3e-4,
   lambda_ID 3e-5, lambda_reg 1e-4, lr 1e-3, 100 epochs per round);
3. for every model of the spectrum, the one-step and multi-step prediction error on the
   paper's six variations (2 colours x 1-4 objects, 3 colours x 1-2 objects: N = 2, 3, 4,
   6, 6, 8 objects), next to the no-motion baseline;
4. the MIP binaries of each model lowered for N = 2..8 objects with every position in the
   workspace (``nn2mip.frontends.gnn.binaries_table``).

Run ``python examples/sorting.py --quick`` (a couple of minutes on 2 cores) or without
``--quick`` for the paper's sizes (long). ``--out results.json`` writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import torch

from nn2mip.envs.sorting import FarObjectLoader, add_far_objects  # noqa: F401  (add_far_objects: re-exported)
from nn2mip.experiments.sorting.run import prediction_errors

VARIATIONS = [(2, 1), (3, 1), (2, 2), (3, 2), (2, 3), (2, 4)]  # (colours, objects per colour)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small data, few epochs (a smoke run)")
    p.add_argument("--transitions", type=int, help="training transitions with 2 objects (default 150,000; quick 3,000)")
    p.add_argument("--eval-transitions", type=int, help="transitions per evaluation variation (default 2,000; quick 300)")
    p.add_argument("--schedule", help="ReLU budgets of the rounds, comma separated (default 128,64,32,16; quick 64,16)")
    p.add_argument("--epochs-initial", type=int, help="epochs of the full model (default 100; quick 8)")
    p.add_argument("--epochs-per-round", type=int, help="epochs per sparsification round (default 100; quick 3)")
    p.add_argument("--horizon", type=int, default=5, help="steps of the multi-step prediction error (default 5)")
    p.add_argument("--far-objects", type=int, default=2,
                   help="add up to this many resting objects, clear of everything, to each training batch "
                        "(0: train on the 2-object data as is); see add_far_objects")
    p.add_argument("--workers", type=int, default=1, help="data collection processes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="write the results as JSON to this path")
    p.add_argument("--save", help="save the spectrum of models (nn2mip checkpoints + spectrum.json) to this directory")
    p.add_argument("--force", action="store_true", help="overwrite --out")
    return p.parse_args(argv)


def settings(args) -> dict:
    q = args.quick
    return {
        "transitions": args.transitions or (3_000 if q else 150_000),
        "eval_transitions": args.eval_transitions or (300 if q else 2_000),
        "schedule": [int(s) for s in (args.schedule or ("64,16" if q else "128,64,32,16")).split(",")],
        "epochs_initial": args.epochs_initial if args.epochs_initial is not None else (8 if q else 100),
        "epochs_per_round": args.epochs_per_round if args.epochs_per_round is not None else (3 if q else 100),
        "horizon": args.horizon, "seed": args.seed, "far_objects": args.far_objects,
        # the paper's sorting hyper-parameters
        "lam_relu": 3e-4, "lam_id": 3e-5, "lam_reg": 1e-4, "lr": 1e-3, "batch_size": 256,
    }


def collect(n_colors, n_per_color, transitions, seed, workers, progress=True):
    from nn2mip.envs.collect import collect as _collect

    return _collect("sorting", transitions=transitions, seed=seed, workers=workers, progress=progress,
                    n_colors=n_colors, n_per_color=n_per_color)


errors = prediction_errors  # per-object errors after 1 and H steps, and no motion's


def main(argv=None) -> dict:
    from nn2mip.frontends.gnn import binaries_table, format_binaries_table
    from nn2mip.models.gnn import InteractionGNN, rollout_loss
    from nn2mip.sparsify import sparsify
    from nn2mip.train import WindowLoader

    args = parse_args(argv)
    cfg = settings(args)
    torch.set_num_threads(1)  # the machine is shared
    torch.manual_seed(cfg["seed"])
    t0 = time.perf_counter()

    print(f"collecting {cfg['transitions']} transitions with 2 objects ...")
    train_all = collect(2, 1, cfg["transitions"], cfg["seed"], args.workers)
    train_ds, val_ds = train_all.split(0.1, seed=cfg["seed"])
    evals = {}
    for nc, npc in VARIATIONS:
        evals[(nc, npc)] = collect(nc, npc, cfg["eval_transitions"], cfg["seed"] + 1000 + 10 * nc + npc,
                                   args.workers, progress=False)
    print(f"data ready in {time.perf_counter() - t0:.0f} s")

    model = InteractionGNN(gated=True)  # the paper's size: 64 hidden units, 512 ReLUs
    obs = train_ds.obs.astype(np.float64)
    model.fit_normalization(obs[:, :-1].reshape(-1, obs.shape[-1]), obs[:, 1:].reshape(-1, obs.shape[-1]))
    # one-step windows: the paper trains the sorting GNN on one-step prediction
    train_loader = WindowLoader(train_ds, model.history, 1, cfg["batch_size"], shuffle=True, seed=cfg["seed"])
    val_loader = WindowLoader(val_ds, model.history, 1, 4096, shuffle=False)
    if args.far_objects:
        env_kw = train_all.meta["env_kwargs"]
        train_loader = FarObjectLoader(train_loader, args.far_objects, cfg["seed"], float(env_kw["workspace"]),
                                       float(env_kw["object_radius"]), float(env_kw["pusher_radius"]))
    spec = sparsify(model, train_loader, val_loader, schedule=cfg["schedule"], epochs_initial=cfg["epochs_initial"],
                    epochs_per_round=cfg["epochs_per_round"], lam_relu=cfg["lam_relu"], lam_id=cfg["lam_id"],
                    lam_reg=cfg["lam_reg"], lr=cfg["lr"], loss_fn=rollout_loss, seed=cfg["seed"], progress=True)

    if args.save:
        spec.save(args.save, force=args.force, meta={"task": "sorting", "trained_on_objects": 2})
        print(f"saved the spectrum to {args.save}")
    results = {"settings": cfg, "models": []}
    print(f"\nprediction error (per object, workspace units; trained on 2 objects, horizon {cfg['horizon']}):")
    print(f"{'relus':>6} {'colours x per':>13} {'N':>3} {'1-step':>8} {'H-step med':>10} {'[p25, p75]':>18} "
          f"{'no-motion 1/H':>15}")
    for m, relus, val in zip(spec.models, spec.relu_counts, spec.val_errors):
        m.eval()
        row = {"relus": int(relus), "val_loss": float(val), "variations": []}
        for (nc, npc), ds in evals.items():
            e = errors(m, ds, cfg["horizon"])
            e.update(n_colors=nc, n_per_color=npc)
            row["variations"].append(e)
            var = f"{nc} x {npc}"
            iqr = "[{:.1f}, {:.1f}]".format(e["stepH_p25"], e["stepH_p75"])
            still = "{:.1f} / {:.1f}".format(e["no_motion_step1_mean"], e["no_motion_stepH_median"])
            print(f"{relus:>6} {var:>13} {e['n_objects']:>3} {e['step1_mean']:>8.2f} "
                  f"{e['stepH_median']:>10.2f} {iqr:>18} {still:>15}")
        results["models"].append(row)

    ws = float(train_all.meta.get("workspace", 500.0))
    rows = binaries_table([m.double() for m in spec.models], ns=range(2, 9), pos_bounds=(0.0, ws))
    print(f"\nMIP binaries of one step, every position and push point in [0, {ws:g}]^2:")
    print(format_binaries_table(rows))
    results["binaries"] = rows
    results["seconds"] = round(time.perf_counter() - t0, 1)
    print(f"\ntotal {results['seconds']} s")
    if args.out:
        from nn2mip.fileio import atomic_path

        with atomic_path(args.out, force=args.force) as tmp:
            tmp.write_text(json.dumps(results, indent=1, default=lambda o: None if isinstance(o, float)
                                      and math.isnan(o) else str(o)))
        print(f"wrote {args.out}")
    return results
