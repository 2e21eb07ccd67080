"""``nn2mip demo push``: the pushing pipeline end to end (a T pushed by a pusher; MIP and MPPI are
about even there — see docs/results.md)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch

from nn2mip.experiments.demo.common import prepare_out, say, small_model_threads, write_json


@dataclass
class DemoConfig:
    """Sizes of the pushing demo (``nn2mip demo push``)."""

    transitions: int = 20000
    hidden: tuple = (128, 128)
    history: int = 1
    rollout: int = 3
    epochs: int = 40
    schedule: tuple = (24, 12)
    epochs_per_round: int = 30
    horizon: int = 2
    episodes: int = 3
    steps: int = 6
    time_limit: float = 1.0
    # small ReLU/ID penalties: 2e-3 turned all but 0-2 units into identities (examples/push_experiment.py)
    lam_relu: float = 1e-5
    lam_id: float = 1e-5
    seed: int = 0
    workers: int = 2

    @classmethod
    def quick(cls) -> "DemoConfig":
        return cls(transitions=1000, hidden=(48, 48), rollout=2, epochs=8, schedule=(12, 6),
                   epochs_per_round=3, horizon=2, episodes=1, steps=2, time_limit=1.0)


PUSH_FILES = ("push_t.npz", "full.pt", "episodes.json", "summary.json")


def run_push_demo(out_dir, quick: bool = False, force: bool = False, solver: str = "cbc",
                  progress: bool = True) -> dict:
    """Run the pushing pipeline; write artefacts and ``summary.json`` under ``out_dir``."""
    with small_model_threads(1):
        return _run_push(out_dir, quick, force, solver, progress)


def _run_push(out_dir, quick, force, solver, progress) -> dict:
    import nn2mip
    from nn2mip.checkpoint import save_checkpoint
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.control.mpc import run_comparison
    from nn2mip.control.region import PushRegion
    from nn2mip.data import save_dataset
    from nn2mip.envs import make
    from nn2mip.envs.collect import collect
    from nn2mip.models.mlp import DynamicsMLP
    from nn2mip.sparsify import sparsify
    from nn2mip.train import checkpoint_meta, rollout_loss, split_windows, train_dynamics

    cfg = DemoConfig.quick() if quick else DemoConfig()
    out = prepare_out(out_dir, force, PUSH_FILES)
    torch.manual_seed(cfg.seed)
    t_start = time.perf_counter()
    timings = {}

    say(f"1/5 collecting {cfg.transitions} random pushes of the T (pymunk) ...")
    t0 = time.perf_counter()
    ds = collect("push_t", transitions=cfg.transitions, seed=cfg.seed, workers=cfg.workers, progress=progress)
    save_dataset(out / "push_t.npz", ds.obs, ds.actions, ds.meta, force=True)
    timings["collect"] = time.perf_counter() - t0

    say(f"2/5 training a ReLU dynamics MLP {list(cfg.hidden)} on the {cfg.rollout}-step rollout error ...")
    t0 = time.perf_counter()
    full, report = train_dynamics(ds, hidden=cfg.hidden, history=cfg.history, rollout=cfg.rollout,
                                  epochs=cfg.epochs, lr=1e-3, batch_size=128, seed=cfg.seed, progress=progress)
    save_checkpoint(out / "full.pt", full, checkpoint_meta(full, ds, report), force=True)
    timings["train"] = time.perf_counter() - t0

    say(f"3/5 sparsifying in rounds {list(cfg.schedule)} (Gumbel-softmax ReLU / identity / zero) ...")
    t0 = time.perf_counter()
    # the paper's order: the full ReLU model first, then rounds that start from its weights
    gated = DynamicsMLP(ds.obs_dim, ds.action_dim, hidden=cfg.hidden, history=cfg.history, gated=True)
    missing = gated.load_state_dict(full.state_dict(), strict=False).missing_keys
    assert all(k.endswith((".logits", ".fixed")) for k in missing), missing
    train_w, val_w = split_windows(ds, cfg.history, cfg.rollout, seed=cfg.seed)
    spectrum = sparsify(gated, train_w, val_w, schedule=list(cfg.schedule), pretrained=True,
                        epochs_per_round=cfg.epochs_per_round, lam_relu=cfg.lam_relu, lam_id=cfg.lam_id, lam_reg=3e-4,
                        lr=1e-3, loss_fn=rollout_loss, batch_size=128, progress=progress, seed=cfg.seed)
    sparse = spectrum.models[-1]
    meta = checkpoint_meta(sparse, ds, None)
    save_checkpoint(out / f"sparse_{spectrum.relu_counts[-1]}.pt", sparse, meta, force=True)
    timings["sparsify"] = time.perf_counter() - t0

    say(f"4/5 compiling the {spectrum.relu_counts[-1]}-ReLU model into a horizon-{cfg.horizon} MIP ...")
    t0 = time.perf_counter()
    setup = planner_setup(meta)
    env = make("push_t")
    obs0, _ = env.reset(seed=cfg.seed)
    compile_kw = dict(horizon=cfg.horizon, state_dim=ds.obs_dim, action_dim=ds.action_dim, history=cfg.history,
                      state_bounds=setup["state_bounds"], action_bounds=(setup["action_low"], setup["action_high"]))
    naive = nn2mip.compile(sparse, passes=None, **compile_kw)
    prog = nn2mip.compile(sparse, initial=obs0, **compile_kw)
    compiled = {"naive": naive.stats(), "default": prog.stats()}
    timings["compile"] = time.perf_counter() - t0

    say(f"5/5 closed-loop MPC: {cfg.episodes} episode(s) of {cfg.steps} pushes, MIP ({solver}) vs MPPI, "
         f"{cfg.time_limit:g} s per step ...")
    t0 = time.perf_counter()
    # every planner pushes inside the data's support: start near the T, bounded length (paper §3.5)
    C, c0 = env.center_map()
    region = PushRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, ds.action_dim),
                            C, c0, quantile=0.95, workspace=env.workspace, end=True)
    planners = {name: make_planner(name, sparse, setup, horizon=cfg.horizon, time_limit=cfg.time_limit,
                                   solver=solver, seed=cfg.seed, action_region=region) for name in ("mip", "mppi")}
    cmp = run_comparison(env, planners, episodes=cfg.episodes, steps=cfg.steps, seed=cfg.seed,
                         out=out / "episodes.json", force=True, progress=progress)
    results = {name: slot["summary"] for name, slot in cmp["planners"].items()}
    timings["control"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start

    summary = {"config": asdict(cfg), "quick": quick, "solver": solver,
               "spectrum": {"relu_counts": spectrum.relu_counts, "val_errors": spectrum.val_errors},
               "training": {k: report[k] for k in ("epochs_run", "best_epoch", "best_val_loss", "stopped_early",
                                                   "train_loss", "val_loss", "seconds", "val_metrics",
                                                   "val_metrics_no_motion") if k in report},
               "compiled": compiled, "control": results, "seconds": timings,
               "files": {"folder": str(out)}}
    write_json(out / "summary.json", summary)
    print(format_demo(summary))
    return summary


def format_demo(summary: dict) -> str:
    """The pushing demo's closing report."""
    sp = summary["spectrum"]
    lines = ["", "nn2mip demo push — pushing (Push-T, pymunk)", "", "  spectrum (ReLUs : validation rollout loss)"]
    lines += [f"    {n:>5} : {e:.4g}" for n, e in zip(sp["relu_counts"], sp["val_errors"])]
    c = summary["compiled"]
    lines += ["", f"  compiled sparse model, horizon {summary['config']['horizon']}: "
              f"binaries naive {c['naive'].get('binaries')} -> default passes {c['default'].get('binaries')}"]
    lines += ["", "  closed loop (final mean keypoint distance to the goal, lower is better)"]
    for name, s in summary["control"].items():
        d = s.get("distance_mean", float("nan"))
        d0 = s.get("initial_distance_mean", float("nan"))
        st = s.get("step_seconds_median", float("nan"))
        lines.append(f"    {name:<5} start {d0:8.2f} -> final {d:8.2f}   median step {st:.2f} s")
    lines += ["", "  on pushing the MIP and MPPI are about even in this project's 20-80-goal runs (README): "
                  "a few episodes can go either way; `nn2mip demo` (sorting) shows where the MIP leads",
              f"  files in {summary['files']['folder']}/: push_t.npz, full.pt, sparse_*.pt, episodes.json, summary.json",
              "", "  seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in summary["seconds"].items())]
    return "\n".join(lines)
