"""Pushing (Push-T): MIP-MPC vs MPPI (and CEM) on sparsified dynamics models, with the
push trust region (issue 5's pushing target; paper §4.3, Fig. 5).

Stages (each skipped when its output exists, so a run resumes where it stopped):

1. collect random pushes (``env.sample_action``: pushes aimed through the T) -> ``RUN/push_t.npz``
2. train a gated ReLU DynamicsMLP on the rollout error and sparsify it in rounds
   (the spectrum's first model is the full all-ReLU one) -> ``RUN/spectrum/``
3. closed-loop MPC for the chosen spectrum models: MIP vs MPPI (vs CEM) at the same
   per-step wall clock, on the same goals, every planner restricted to the same
   :class:`~nn2mip.control.region.PushRegion` (push start near the T, bounded length, as
   in the data) -> ``OUT/comparison.json`` (+ ``OUT/comparison.png``)

    python examples/push_experiment.py --quick          # a few minutes, small everything
    python examples/push_experiment.py                  # 50k pushes, 3x128, 36/24/18/15 ReLUs
    python examples/push_experiment.py --until spectrum # stop after stage 2
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch


@dataclass
class Config:
    transitions: int = 50_000
    hidden: tuple = (128, 128, 128)
    rollout: int = 5
    schedule: tuple = (36, 24, 18, 15)
    epochs_initial: int = 30
    epochs_per_round: int = 10
    # small ReLU/ID penalties: with the demo's lam_relu 2e-3 the search turned all but 0-2 of
    # the budget's units into identities (a near-linear model, val loss 1.47 vs 0.70 full)
    lam_relu: float = 1e-5
    lam_id: float = 1e-5
    models: tuple = (24, 18)  # relu counts compared in closed loop
    planners: tuple = ("mip", "mppi", "cem")
    episodes: int = 20
    steps: int = 10
    horizon: int = 2
    time_limit: float = 1.0
    region_quantile: float = 0.95
    seed: int = 0
    workers: int = 2
    extra: dict = field(default_factory=dict)

    @classmethod
    def quick(cls) -> "Config":
        return cls(transitions=2000, hidden=(48, 48), rollout=3, schedule=(24, 12), epochs_initial=8,
                   epochs_per_round=3, models=(12,), planners=("mip", "mppi"), episodes=2, steps=3,
                   horizon=2, time_limit=0.5)


def say(msg: str) -> None:
    print(f"[push_experiment {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def stage_data(cfg: Config, run: Path):
    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs.collect import collect

    path = run / "push_t.npz"
    if path.exists():
        say(f"1/3 data: reusing {path}")
        return load_dataset(path)
    say(f"1/3 collecting {cfg.transitions} pushes (workers={cfg.workers}) ...")
    t0 = time.perf_counter()
    ds = collect("push_t", transitions=cfg.transitions, seed=cfg.seed, workers=cfg.workers, progress=True)
    save_dataset(path, ds.obs, ds.actions, {**ds.meta, "collect_seconds": time.perf_counter() - t0})
    say(f"    {ds.obs.shape[0]} episodes in {time.perf_counter() - t0:.0f} s")
    return load_dataset(path)


def stage_spectrum(cfg: Config, run: Path, ds):
    from nn2mip.models.mlp import DynamicsMLP
    from nn2mip.sparsify import sparsify
    from nn2mip.train import checkpoint_meta, fit_normalization, rollout_loss, split_windows

    d = run / "spectrum"
    if (d / "spectrum.json").exists():
        say(f"2/3 spectrum: reusing {d}")
        return json.loads((d / "spectrum.json").read_text())
    say(f"2/3 training a gated DynamicsMLP {list(cfg.hidden)} (rollout {cfg.rollout}, {cfg.epochs_initial} "
        f"epochs) and sparsifying to {list(cfg.schedule)} ReLUs ({cfg.epochs_per_round} epochs a round) ...")
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    gated = DynamicsMLP(ds.obs_dim, ds.action_dim, hidden=cfg.hidden, history=1, gated=True)
    fit_normalization(gated, ds.split(0.1, seed=cfg.seed)[0])
    train_w, val_w = split_windows(ds, 1, cfg.rollout, seed=cfg.seed)

    def on_round(*args, **kw):  # progress with the time, so a long run can be followed in its log
        say(f"    round done ({time.perf_counter() - t0:.0f} s)")

    spectrum = sparsify(gated, train_w, val_w, schedule=list(cfg.schedule), epochs_initial=cfg.epochs_initial,
                        epochs_per_round=cfg.epochs_per_round, lam_relu=cfg.lam_relu, lam_id=cfg.lam_id, lam_reg=3e-4,
                        lr=1e-3, loss_fn=rollout_loss, batch_size=128, progress=True, seed=cfg.seed,
                        on_round=on_round)
    seconds = time.perf_counter() - t0
    spectrum.save(d, meta={"train_seconds": seconds, "config": _jsonable(asdict(cfg))},
                  meta_fn=lambda m: checkpoint_meta(m, ds, None))
    say(f"    spectrum {spectrum.relu_counts} val {['%.4g' % e for e in spectrum.val_errors]} in {seconds:.0f} s")
    return json.loads((d / "spectrum.json").read_text())


def region_from_data(ds, env, quantile: float):
    """The push trust region fitted to the data (see nn2mip.control.region.PushRegion.fit)."""
    from nn2mip.control.region import PushRegion

    C, c0 = env.center_map()
    return PushRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, ds.action_dim),
                          C, c0, quantile=quantile, workspace=env.workspace, end=True)


def stage_compare(cfg: Config, run: Path, out: Path, ds, index: dict, force: bool, use_region: bool = True):
    from nn2mip.control.experiments import load_spectrum
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.control.mpc import run_comparison
    from nn2mip.envs import make

    tag = "" if use_region else "_noregion"
    path = out / f"comparison{tag}.json"
    if path.exists() and not force:
        say(f"3/3 comparison: {path} exists (pass --force to redo it)")
        return json.loads(path.read_text())
    env = make("push_t")
    region = region_from_data(ds, env, cfg.region_quantile) if use_region else None
    say(f"3/3 closed loop: {', '.join(cfg.planners)} on models {list(cfg.models)} ReLUs, {cfg.episodes} goals x "
        f"{cfg.steps} pushes, horizon {cfg.horizon}, {cfg.time_limit:g} s a step; region "
        f"{region.describe() if region else None}")
    entries = {n: (m, meta) for n, m, meta in load_spectrum(run / "spectrum")}
    result = {"config": _jsonable(asdict(cfg)), "region": region.describe() if region else None,
              "data": {"transitions": int(ds.actions.shape[0] * ds.actions.shape[1]),
                       "collect_seconds": ds.meta.get("collect_seconds")},
              "spectrum": {"relu_counts": index["relu_counts"], "val_errors": index["val_errors"],
                           "train_seconds": index.get("meta", {}).get("train_seconds")},
              "models": {}}
    for n in cfg.models:
        if n not in entries:
            raise SystemExit(f"no {n}-ReLU model in the spectrum (it has {sorted(entries)}); change --models")
        model, meta = entries[n]
        setup = planner_setup(meta, env)
        planners = {p: make_planner(p, model, setup, horizon=cfg.horizon, time_limit=cfg.time_limit,
                                    seed=cfg.seed, action_region=region) for p in cfg.planners}
        t0 = time.perf_counter()
        cmp = run_comparison(env, planners, episodes=cfg.episodes, steps=cfg.steps, seed=1000 + cfg.seed,
                             out=run / f"episodes_relu{n}{tag}.json", force=True, progress=True,
                             meta={"relu_count": n})
        mip_steps = [r for e in cmp["planners"].get("mip", {}).get("episodes", []) for r in e["steps"]
                     if r.get("replanned")]
        result["models"][str(n)] = {"summary": {p: s["summary"] for p, s in cmp["planners"].items()},
                                    "comparison": cmp["comparison"],
                                    "mip_binaries_median": (float(np.median([r["binaries"] for r in mip_steps
                                                                             if r.get("binaries") is not None]))
                                                            if mip_steps else None),
                                    "seconds": time.perf_counter() - t0,
                                    "final_distances": {p: [e["metrics"]["distance"] for e in s["episodes"]]
                                                        for p, s in cmp["planners"].items()}}
        say(f"    {n} ReLUs: " + "; ".join(f"{p} mean {s['summary'].get('distance_mean', float('nan')):.1f} "
                                           f"median {s['summary'].get('distance_median', float('nan')):.1f}"
                                           for p, s in cmp["planners"].items()))
        _write(path, result)  # after every model, so a late crash keeps the finished ones
    return result


def _write(path: Path, result: dict) -> None:
    from nn2mip.fileio import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(_jsonable(result), indent=1))


def plot(result: dict, out: Path, name: str = "comparison.png") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = sorted(result["models"], key=int)
    planners = list(result["config"]["planners"])
    fig, ax = plt.subplots(1, 1, figsize=(5, 3.5))
    width = 0.8 / len(planners)
    for j, p in enumerate(planners):
        vals = [result["models"][m]["final_distances"][p] for m in models]
        pos = np.arange(len(models)) + (j - (len(planners) - 1) / 2) * width
        ax.bar(pos, [np.mean(v) for v in vals], width, label=f"{p} (mean)", alpha=0.7)
        ax.scatter(np.repeat(pos, [len(v) for v in vals]), np.concatenate(vals), s=6, color="k", zorder=3)
    ax.set_xticks(np.arange(len(models)), [f"{m} ReLUs" for m in models])
    ax.set_ylabel("final mean keypoint distance")
    c = result["config"]
    region = "push region" if result.get("region") else "no action region"
    ax.set_title(f"Push-T, H={c['horizon']}, {c['time_limit']:g} s/step, {c['episodes']} goals, {region}",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / name, dpi=90)
    plt.close(fig)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small data, model and episodes (a few minutes)")
    ap.add_argument("--run", default=None, help="working directory (default runs/push_exp[_quick])")
    ap.add_argument("--out", default=None, help="results directory (default results/push[/quick])")
    ap.add_argument("--until", choices=("data", "spectrum", "compare"), default="compare")
    ap.add_argument("--models", default=None, help="comma-separated ReLU counts to compare, e.g. 24,18")
    ap.add_argument("--planners", default=None, help="comma-separated planners, e.g. mip,mppi,cem")
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--time-limit", type=float, default=None)
    ap.add_argument("--force", action="store_true", help="redo the comparison even if its JSON exists")
    ap.add_argument("--no-region", action="store_true",
                    help="ablation: planners free to push anywhere (writes comparison_noregion.json)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = Config.quick() if args.quick else Config()
    if args.models:
        cfg.models = tuple(int(v) for v in args.models.split(","))
    if args.planners:
        cfg.planners = tuple(args.planners.split(","))
    for k in ("episodes", "steps", "horizon", "time_limit"):
        if getattr(args, k) is not None:
            setattr(cfg, k, getattr(args, k))
    run = Path(args.run or ("runs/push_exp_quick" if args.quick else "runs/push_exp"))
    out = Path(args.out or ("results/push/quick" if args.quick else "results/push"))
    run.mkdir(parents=True, exist_ok=True)
    ds = stage_data(cfg, run)
    if args.until == "data":
        return {}
    index = stage_spectrum(cfg, run, ds)
    if args.until == "spectrum":
        return index
    result = stage_compare(cfg, run, out, ds, index, args.force, use_region=not args.no_region)
    tag = "_noregion" if args.no_region else ""
    plot(result, out, f"comparison{tag}.png")
    say(f"wrote {out / f'comparison{tag}.json'} and {out / f'comparison{tag}.png'}")
    return result


if __name__ == "__main__":
    main()
