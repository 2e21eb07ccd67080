"""Stage 2 of a pushing run: the spectrum of sparsified models, trained or polished from another.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import torch

from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.records import jsonable, say


def stage_spectrum(cfg: Config, run: Path, ds):
    from nn2mip.models.mlp import DynamicsMLP
    from nn2mip.sparsify import sparsify
    from nn2mip.train import checkpoint_meta, fit_normalization, rollout_loss, split_windows

    d = run / "spectrum"
    if (d / "spectrum.json").exists():
        say(f"2/4 spectrum: reusing {d}")
        return json.loads((d / "spectrum.json").read_text())
    say(f"2/4 training a gated DynamicsMLP {list(cfg.hidden)} (rollout {cfg.rollout}, {cfg.epochs_initial} "
        f"epochs) and sparsifying to {list(cfg.schedule)} ReLUs ({cfg.epochs_per_round} epochs a round) ...")
    t0 = time.perf_counter()
    seed = cfg.seed if cfg.train_seed is None else cfg.train_seed
    torch.manual_seed(seed)
    input_map = None
    if cfg.frame == "object":
        from nn2mip.envs import make
        input_map = make("push_t", **ds.meta.get("env_kwargs", {})).object_frame_map(history=1)
    gated = DynamicsMLP(ds.obs_dim, ds.action_dim, hidden=cfg.hidden, history=1, gated=True, input_map=input_map)
    fit_normalization(gated, ds.split(0.1, seed=seed)[0])
    train_w, val_w = split_windows(ds, 1, cfg.rollout, seed=seed)

    def on_round(*args, **kw):  # progress with the time, so a long run can be followed in its log
        say(f"    round done ({time.perf_counter() - t0:.0f} s)")

    spectrum = sparsify(gated, train_w, val_w, schedule=list(cfg.schedule), epochs_initial=cfg.epochs_initial,
                        epochs_per_round=cfg.epochs_per_round, lam_relu=cfg.lam_relu, lam_id=cfg.lam_id, lam_reg=3e-4,
                        lr=1e-3, loss_fn=rollout_loss, batch_size=cfg.batch_size, epochs_polish=cfg.epochs_polish, progress=True, seed=seed,
                        on_round=on_round)
    seconds = time.perf_counter() - t0
    spectrum.save(d, meta={"train_seconds": seconds, "config": jsonable(asdict(cfg))},
                  meta_fn=lambda m: checkpoint_meta(m, ds, None))
    say(f"    spectrum {spectrum.relu_counts} val {['%.4g' % e for e in spectrum.val_errors]} in {seconds:.0f} s")
    return json.loads((d / "spectrum.json").read_text())


def stage_polish(cfg: Config, run: Path, ds, source: Path, epochs: int, lr: float = 5e-4) -> dict:
    """Lever a, the cheap way: the sparse models of the spectrum in ``source`` trained on for
    ``epochs`` more epochs on RUN's (larger) data, their unit kinds frozen (same ReLUs, so
    the MIP is the same size), rollout loss as in stage 2 -> ``RUN/spectrum/``. The full
    model is copied unchanged. Validation errors before and after are in ``spectrum.json``
    (the validation split mixes episodes the source models may have trained on, which favours
    "before"). Skipped when ``RUN/spectrum`` exists."""
    import copy

    from nn2mip.experiments.spectra import load_spectrum
    from nn2mip.sparsify import Spectrum
    from nn2mip.sparsify.training import evaluate, fit
    from nn2mip.train import checkpoint_meta, rollout_loss, split_windows

    d = run / "spectrum"
    if (d / "spectrum.json").exists():
        say(f"2/4 spectrum: reusing {d}")
        return json.loads((d / "spectrum.json").read_text())
    src = json.loads((Path(source) / "spectrum.json").read_text())
    entries = load_spectrum(source)
    train_w, val_w = split_windows(ds, 1, cfg.rollout, seed=cfg.seed)
    spec, t0, rounds = Spectrum(meta={"polished_from": str(source), "polish_epochs": epochs, "polish_lr": lr}), \
        time.perf_counter(), []
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    for k, (n, model, _meta) in enumerate(entries):
        model = copy.deepcopy(model)
        before = evaluate(model, val_w, rollout_loss)
        if k > 0:  # the sparse ones; kinds are frozen in a saved spectrum, only weights move
            fit(model, train_w, epochs, lr=lr, loss_fn=rollout_loss, lam_reg=3e-4, batch_size=cfg.batch_size,
                generator=gen)
            model.eval()
        after = evaluate(model, val_w, rollout_loss)
        rounds.append({"relus": n, "val_error_before": before, "val_error_after": after})
        say(f"    {n} ReLUs: val {before:.4g} -> {after:.4g} ({time.perf_counter() - t0:.0f} s)")
        spec.add(model, src["budgets"][k], after)
    spec.meta["rounds"] = rounds
    spec.save(d, meta={"train_seconds": time.perf_counter() - t0, "config": jsonable(asdict(cfg))},
              meta_fn=lambda m: checkpoint_meta(m, ds, None))
    return json.loads((d / "spectrum.json").read_text())
