"""``nn2mip demo`` (the default): object sorting end to end — data, a graph network, its spectrum,
a MIP, and MIP-MPC against MPPI at equal time per push (see :mod:`nn2mip.experiments.demo`)."""

from __future__ import annotations

import copy
import os
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from nn2mip.experiments.demo.common import (
    Clock,
    prepare_out,
    say,
    small_model_threads,
    write_json,
    write_text,
)

# the sorting experiment's closed loop, 8-ReLU GNN, horizon 1, 1.5 s per push, 100 episodes
# (README and docs/results.md, sorting with 100 epochs per round): mean final distance MIP vs MPPI
PROJECT_RESULT = {2: "84 vs 94 (MIP closer in 74 of 100)", 3: "123 vs 145 (MIP closer in 65 of 100)",
                  4: "195 vs 225 (MIP closer in 62 of 100)"}

# what a sorting demo writes into its folder (with force only these are replaced)
SORTING_FILES = ("data.npz", "full.pt", "spectrum", "episodes.json", "episodes.png", "mip_episode.gif",
                 "summary.json", "report.txt")


@dataclass
class SortingDemoConfig:
    """Sizes of the sorting demo (defaults: about 4 minutes on an idle 2-core CPU).

    The loss weights and learning rate are the sorting experiment's (the paper's); the
    sizes are cut down from its 60k transitions, width 64 and 10 epochs per round so that the
    whole demo fits a few minutes. The closed loop is the experiment's protocol: horizon 1,
    the same seconds per step for both planners, both restricted to pushes at an object.
    """

    transitions: int = 20_000
    width: int = 32  # hidden units per GNN layer: 8 * width ReLUs in the full model
    schedule: tuple = (8,)  # the 8-ReLU model: where the project's runs put the MIP ahead
    epochs: int = 20
    epochs_search: int = 5
    epochs_per_round: int = 15
    far_objects: int = 2
    lam_relu: float = 3e-4
    lam_id: float = 3e-5
    lam_reg: float = 1e-4
    lr: float = 1e-3
    batch_size: int = 256
    eval_episodes: int = 50
    eval_horizon: int = 5
    # 3 objects of 3 colours: the variation where the MIP's lead held in every run (README, sorting)
    n_colors: int = 3
    n_per_color: int = 1
    episodes: int = 5
    pushes_per_object: int = 2
    horizon: int = 1
    time_limit: float = 1.5
    mppi_samples: int = 256
    mppi_noise: float = 0.2
    mip_cuts: int = 0  # CBC without cuts found better incumbents in short limits (examples/sorting_control.py)
    seed: int = 0

    @classmethod
    def quick(cls) -> "SortingDemoConfig":
        # few transitions, small batches: enough optimiser steps for a tiny model in seconds
        return cls(transitions=2_000, width=16, schedule=(16,), epochs=20, epochs_search=3, epochs_per_round=12,
                   batch_size=64, eval_episodes=30, n_colors=2, n_per_color=1, episodes=2, time_limit=0.4)

    @property
    def n_objects(self) -> int:
        return self.n_colors * self.n_per_color




# ---------------------------------------------------------------------------- training
def _train_full(model, train, val, cfg: SortingDemoConfig, progress: bool) -> dict:
    """Adam on the one-step loss for ``cfg.epochs``; keeps the best validation epoch's weights.

    Returns the training record: per-epoch train and validation losses, best epoch, seconds.
    """
    from tqdm.auto import tqdm

    from nn2mip.models.gnn import rollout_loss
    from nn2mip.sparsify.training import evaluate, iterate

    gen = torch.Generator().manual_seed(cfg.seed)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    rec = {"epochs": cfg.epochs, "train_loss": [], "val_loss": []}
    best, best_state = float("inf"), None
    t0 = time.perf_counter()
    bar = tqdm(range(cfg.epochs), desc="train", unit="epoch", disable=not progress, leave=False)
    for _ in bar:
        model.train()
        total, batches = 0.0, 0
        for batch in iterate(train, cfg.batch_size, shuffle=True, generator=gen):
            opt.zero_grad(set_to_none=True)
            loss = rollout_loss(model, batch)
            loss.backward()
            opt.step()
            total += float(loss.detach())
            batches += 1
        v = evaluate(model, val, rollout_loss)
        rec["train_loss"].append(total / max(batches, 1))
        rec["val_loss"].append(v)
        if v < best:
            best, best_state = v, copy.deepcopy(model.state_dict())
        bar.set_postfix(val=f"{v:.3g}", refresh=False)
    model.load_state_dict(best_state)
    rec["best_epoch"] = int(np.argmin(rec["val_loss"])) + 1
    rec["best_val_loss"] = best
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _prediction(models: dict, ds, horizon: int) -> dict:
    """Per-object position errors of each model and of "no motion" on held-out episodes."""
    from nn2mip.experiments.sorting.run import prediction_errors

    out = {}
    for name, m in models.items():
        e = prediction_errors(m, ds, horizon)
        out[name] = {"step1_mean": e["step1_mean"], "stepH_mean": e["stepH_mean"]}
        out["no motion"] = {"step1_mean": e["no_motion_step1_mean"], "stepH_mean": e["no_motion_stepH_mean"]}
    out["horizon"] = e["horizon"]
    out["n_objects"] = e["n_objects"]
    return out


# ---------------------------------------------------------------------------- planning
def _planners(model, cfg: SortingDemoConfig, ws: float, pos_bounds, region, solver: str) -> dict:
    """MIP and MPPI with the sorting experiment's settings (L1 cost, the same action region)."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner
    from nn2mip.control.sorting_region import sorting_mip_planner

    n = cfg.n_objects
    lo, hi = pos_bounds
    setup = {"state_dim": 2 * n, "action_dim": 4, "history": 1, "action_low": np.zeros(4),
             "action_high": np.full(4, ws), "action_values": None,
             "state_bounds": (np.tile(lo, n), np.tile(hi, n)), "model_options": {"n_objects": n}}
    kw = dict(horizon=cfg.horizon, time_limit=cfg.time_limit, cost=Cost("l1"), action_region=region)
    dims = {k: setup[k] for k in ("state_dim", "action_dim", "history", "action_low", "action_high",
                                  "action_values")}
    mip = sorting_mip_planner(model, state_bounds=setup["state_bounds"], solver=solver, warm_start="mppi",
                              compile_model=model, compile_options=setup["model_options"],
                              solver_options={"cuts": cfg.mip_cuts} if solver == "cbc" else {}, **dims, **kw)
    mppi = make_planner("mppi", model, setup, seed=cfg.seed, samples=cfg.mppi_samples, noise=cfg.mppi_noise, **kw)
    return {"mip": mip, "mppi": mppi}, setup


def _mip_sizes(model, setup: dict, obs0) -> dict:
    """The MIP of one plan (horizon 1 here) without passes and with the default ones."""
    import nn2mip

    kw = dict(horizon=1, state_dim=setup["state_dim"], action_dim=4, history=1,
              state_bounds=setup["state_bounds"], action_bounds=(setup["action_low"], setup["action_high"]),
              **setup["model_options"])
    naive = nn2mip.compile(model, passes=None, **kw).stats()
    default = nn2mip.compile(model, initial=np.asarray(obs0, float), **kw).stats()
    return {"naive": dict(naive._asdict()) if hasattr(naive, "_asdict") else dict(naive),
            "default": dict(default._asdict()) if hasattr(default, "_asdict") else dict(default)}


def _episode_summary(eps: list[dict]) -> dict:
    fin = [e["metrics"]["distance"] for e in eps]
    start = [e["initial_metrics"]["distance"] for e in eps]
    secs = [r["seconds"] for e in eps for r in e["steps"] if r.get("seconds") is not None]
    status = [r.get("status") for e in eps for r in e["steps"] if r.get("status")]
    src = [r.get("plan_source") for e in eps for r in e["steps"] if r.get("plan_source")]
    bins = [r["binaries"] for e in eps for r in e["steps"] if r.get("binaries") is not None]
    # the MIP's plan against its MPPI warm start, both scored by the torch model (lower is better)
    beat = [(r["model_objective"], r["warm_objective"]) for e in eps for r in e["steps"]
            if r.get("model_objective") is not None and r.get("warm_objective") is not None]
    out = {"episodes": len(eps), "initial_distance_mean": float(np.mean(start)),
           "final_distance_mean": float(np.mean(fin)), "final_distances": fin, "initial_distances": start,
           "success_rate": float(np.mean([bool(e["metrics"]["success"]) for e in eps])),
           "step_seconds_median": float(np.median(secs)) if secs else None,
           "fallbacks": int(sum(e["fallbacks"] for e in eps)), "errors": int(sum(e["errors"] for e in eps))}
    if status:
        out["optimal_fraction"] = float(np.mean([s == "optimal" for s in status]))
    if src:
        out["solver_plan_fraction"] = float(np.mean([s == "solver" for s in src]))
    if bins:
        out["binaries_median"] = float(np.median(bins))
    if beat:
        m, w = np.asarray(beat, float).T
        out["model_cost_vs_warm_start"] = {"steps": len(m), "better": int(np.sum(m < w - 1e-6)),
                                           "worse": int(np.sum(m > w + 1e-6))}
    return out


def _verdict(mip: dict, mppi: dict) -> dict:
    a, b = np.asarray(mip["final_distances"]), np.asarray(mppi["final_distances"])
    closer, farther = int(np.sum(a < b)), int(np.sum(a > b))
    lead = mppi["final_distance_mean"] - mip["final_distance_mean"]
    winner = "mip" if lead > 0 else "mppi" if lead < 0 else "tie"
    return {"winner": winner, "mip_closer_episodes": closer, "mppi_closer_episodes": farther, "of": len(a),
            "mppi_minus_mip_mean": float(lead)}


def run_sorting_demo(out_dir, quick: bool = False, force: bool = False, solver: str = "cbc",
                     progress: bool = True, config: SortingDemoConfig | None = None) -> dict:
    """Run the sorting pipeline; write its artefacts, ``summary.json`` and ``report.txt`` under ``out_dir``."""
    with small_model_threads(1):
        return _run_sorting(out_dir, quick, force, solver, progress, config)


def _run_sorting(out_dir, quick, force, solver, progress, config) -> dict:
    from nn2mip.control.mpc import run_episode
    from nn2mip.control.plot import plot_planner_episodes, save_episode_gif
    from nn2mip.control.sorting_region import SortingRegion
    from nn2mip.data import save_dataset
    from nn2mip.envs.collect import collect
    from nn2mip.envs.sorting import FarObjectLoader, SortingEnv
    from nn2mip.ir import RELU
    from nn2mip.models.gnn import InteractionGNN, rollout_loss
    from nn2mip.sparsify import sparsify
    from nn2mip.train import WindowLoader

    cfg = config or (SortingDemoConfig.quick() if quick else SortingDemoConfig())
    out = prepare_out(out_dir, force, SORTING_FILES)
    torch.manual_seed(cfg.seed)
    clock = Clock()
    load_start = os.getloadavg()[0]
    files = {}
    n = cfg.n_objects

    say(f"1/5 collecting {cfg.transitions} random pushes with 2 objects (pymunk) ...")
    ds = collect("sorting", transitions=cfg.transitions, seed=cfg.seed, workers=1, progress=progress,
                 n_colors=2, n_per_color=1)
    files["data"] = save_dataset(out / "data.npz", ds.obs, ds.actions, ds.meta, force=True)
    held_out = collect("sorting", transitions=cfg.eval_episodes * cfg.eval_horizon, seed=cfg.seed + 100_003,
                       workers=1, progress=False, episode_length=cfg.eval_horizon, n_colors=cfg.n_colors,
                       n_per_color=cfg.n_per_color)
    clock.lap("collect")
    kw = ds.meta["env_kwargs"]
    ws = float(kw["workspace"])

    w = cfg.width
    model = InteractionGNN(gated=True, edge_hidden=(w, w, w), pusher_hidden=(w, w), node_hidden=(w, w, w),
                           effect_dim=w)
    obs = ds.obs.astype(np.float64)
    model.fit_normalization(obs[:, :-1].reshape(-1, obs.shape[-1]), obs[:, 1:].reshape(-1, obs.shape[-1]))
    for g in model.gates():
        g.fix(slice(None), RELU)
    train_ds, val_ds = ds.split(0.1, seed=cfg.seed)
    train = FarObjectLoader(WindowLoader(train_ds, 1, 1, cfg.batch_size, shuffle=True, seed=cfg.seed),
                            cfg.far_objects, cfg.seed, ws, float(kw["object_radius"]), float(kw["pusher_radius"]))
    val = WindowLoader(val_ds, 1, 1, 4096, shuffle=False)
    say(f"2/5 training a graph network ({model.relu_count()} ReLUs) on the one-step error, {cfg.epochs} epochs ...")
    training = _train_full(model, train, val, cfg, progress)
    model.eval()
    pts = ds.obs.reshape(-1, 2)
    meta = {"task": "sorting", "trained_on_objects": 2, "history": 1, "action_dim": 4,
            "position_min": pts.min(0).tolist(), "position_max": pts.max(0).tolist(), "workspace": ws,
            "demo_config": asdict(cfg)}
    from nn2mip.checkpoint import save_checkpoint
    files["full model"] = save_checkpoint(out / "full.pt", model, {**meta, "val_loss": training["best_val_loss"]},
                                          force=True)
    clock.lap("train")

    say(f"3/5 sparsifying in rounds to {list(cfg.schedule)} ReLUs (Gumbel-softmax ReLU / identity / zero) ...")
    spec = sparsify(copy.deepcopy(model).train(), train, val, schedule=list(cfg.schedule), pretrained=True,
                    epochs_initial=0, epochs_search=cfg.epochs_search, epochs_per_round=cfg.epochs_per_round,
                    lam_relu=cfg.lam_relu, lam_id=cfg.lam_id, lam_reg=cfg.lam_reg, lr=cfg.lr, loss_fn=rollout_loss,
                    batch_size=cfg.batch_size, seed=cfg.seed, progress=progress)
    files["spectrum"] = spec.save(out / "spectrum", force=True, meta_fn=lambda m: meta)
    sparse = spec.models[-1].float().eval()
    pred = _prediction({"full": model, "sparse": sparse}, held_out, cfg.eval_horizon)
    clock.lap("sparsify")

    say(f"4/5 compiling the {spec.relu_counts[-1]}-ReLU model for {n} objects into a horizon-{cfg.horizon} MIP ...")
    lo, hi = pts.min(0), pts.max(0)
    span = hi - lo
    pos_bounds = (np.maximum(lo - 0.1 * span, 0.0), np.minimum(hi + 0.1 * span, ws))
    # both planners push only at an object, as the data did (the sorting experiment's trust region)
    region = SortingRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, 4), n_objects=2,
                               quantile=0.95, workspace=ws).for_objects(n)
    planners, setup = _planners(sparse, cfg, ws, pos_bounds, region, solver)
    env = SortingEnv(n_colors=cfg.n_colors, n_per_color=cfg.n_per_color)
    seeds = [cfg.seed + 1000 * n + k for k in range(cfg.episodes)]
    obs0, _ = env.reset(seed=seeds[0])
    sizes = _mip_sizes(sparse, setup, obs0)
    clock.lap("compile")

    steps = cfg.pushes_per_object * n
    say(f"5/5 closed loop: {cfg.episodes} episodes x {steps} pushes, MIP ({solver}) vs MPPI, "
         f"{cfg.time_limit:g} s per push for both, the same starts and goals ...")
    from tqdm.auto import tqdm

    logs = {"mip": [], "mppi": []}
    frames = []
    jobs = [(k, p) for k in range(cfg.episodes) for p in planners]  # interleaved: load hits both alike
    for k, p in tqdm(jobs, desc="episodes", disable=not progress, leave=False):
        ep = run_episode(env, planners[p], steps=steps, seed=seeds[k], frames=frames if (k, p) == (0, "mip") else None)
        logs[p].append(ep)
        # after every episode: a solver that fails later leaves the finished episodes' logs
        write_json(out / "episodes.json", {"config": asdict(cfg), "seeds": seeds, "episodes": logs})
    files["episodes"] = out / "episodes.json"
    clock.lap("control")
    control = {p: _episode_summary(v) for p, v in logs.items()}
    verdict = _verdict(control["mip"], control["mppi"])

    files["plot"] = plot_planner_episodes(logs, out / "episodes.png", force=True,
                                          title=f"sorting, {n} objects, {spec.relu_counts[-1]}-ReLU GNN, "
                                                f"horizon {cfg.horizon}, {cfg.time_limit:g} s per push")
    files["gif"] = save_episode_gif(frames, [r.get("distance") for r in logs["mip"][0]["steps"]],
                                    out / "mip_episode.gif", force=True, label="MIP")
    clock.lap("pictures")
    sec, cpu = clock.totals()

    files["summary"] = out / "summary.json"
    files["report"] = out / "report.txt"
    summary = {"task": "sorting", "quick": quick, "solver": solver, "config": asdict(cfg),
               "data": {"transitions": int(ds.actions.shape[0] * ds.actions.shape[1]), "episodes": int(ds.episodes),
                        "objects": 2, "held_out_windows_objects": n},
               "training": training, "prediction": pred,
               "spectrum": {"relu_counts": spec.relu_counts, "budgets": list(spec.budgets),
                            "val_losses": spec.val_errors},
               "mip": {"model_relus": spec.relu_counts[-1], "objects": n, "horizon": cfg.horizon, **sizes},
               "control": control, "verdict": verdict, "seconds": sec, "cpu_seconds": cpu,
               "torch_threads": torch.get_num_threads(),
               "machine": {"cpus": os.cpu_count(), "load_1min_start": load_start, "load_1min_end": os.getloadavg()[0]},
               "files": {k: str(v) for k, v in files.items()}}
    report = format_sorting_report(summary)
    write_text(files["report"], report + "\n")
    write_json(files["summary"], summary)
    print(report, flush=True)
    return summary


def _learned(pred: dict) -> str:
    f, s, z = pred["full"]["step1_mean"], pred["sparse"]["step1_mean"], pred["no motion"]["step1_mean"]
    return (f"one-step error per object on held-out pushes with {pred['n_objects']} objects: full {f:.1f}, "
            f"sparse {s:.1f}, no motion {z:.1f} (workspace 500) — the full model is {z / max(f, 1e-9):.1f}x "
            f"better than no motion" if f < z else
            f"one-step error per object: full {f:.1f} is NOT better than no motion {z:.1f}: the model learned nothing")


def format_sorting_report(s: dict) -> str:
    """The demo's closing report (every number from ``summary.json``)."""
    cfg, tr, sp, mip, c, v, sec = (s["config"], s["training"], s["spectrum"], s["mip"], s["control"], s["verdict"],
                                   s["seconds"])
    n = mip["objects"]
    nv, df = mip["naive"], mip["default"]
    L = ["", f"nn2mip demo{' --quick' if s['quick'] else ''} — object sorting: push {n} discs of "
             f"{cfg['n_colors']} colours into their colours' goals", ""]
    L.append(f"  data      {s['data']['transitions']} random pushes with 2 objects ({sec['collect']:.0f} s)")
    L.append(f"  model     graph network, {sp['relu_counts'][0]} ReLUs, {tr['epochs']} epochs, best epoch "
             f"{tr['best_epoch']} (validation loss {tr['best_val_loss']:.4g}; {tr['seconds']:.0f} s)")
    L.append(f"            {_learned(s['prediction'])}")
    L.append("  spectrum  ReLUs " + " -> ".join(str(r) for r in sp["relu_counts"]) + ", validation loss "
             + " / ".join(f"{e:.3g}" for e in sp["val_losses"]) + f" ({sec['sparsify']:.0f} s)")
    L.append(f"  MIP       the {mip['model_relus']}-ReLU model, {n} objects, horizon {mip['horizon']}: "
             f"{nv['binaries']} binaries / {nv['rows']} rows naive -> {df['binaries']} binaries / {df['rows']} rows "
             "after the passes (bounds, stable ReLUs)")
    mc = c["mip"]
    opt = mc.get("optimal_fraction")
    cmp_ = mc.get("model_cost_vs_warm_start")
    L.append(f"  solves    CBC proved its plan optimal on {100 * (opt or 0):.0f} % of pushes, median "
             f"{mc['step_seconds_median']:.2f} s of the {cfg['time_limit']:g} s"
             + (f"; under the model its plan beat its MPPI warm start on {cmp_['better']} of {cmp_['steps']} "
                f"pushes (worse on {cmp_['worse']})" if cmp_ else ""))
    if max(c[p]["step_seconds_median"] for p in c) > 1.5 * cfg["time_limit"]:
        L.append("            (pushes overran their time limit: the machine is busy; see the load below)")
    L += ["", f"  closed loop: {cfg['episodes']} episodes x {cfg['pushes_per_object'] * n} pushes, the same starts "
              f"and goals, {cfg['time_limit']:g} s per push for both; sum over objects of the distance to the goal "
              "(lower is better)",
          f"    {'planner':<8}{'start':>8}{'final':>8}{'success':>9}{'closer':>8}{'s/push':>8}"]
    for p, closer in (("mip", v["mip_closer_episodes"]), ("mppi", v["mppi_closer_episodes"])):
        r = c[p]
        L.append(f"    {p.upper():<8}{r['initial_distance_mean']:8.1f}{r['final_distance_mean']:8.1f}"
                 f"{100 * r['success_rate']:8.0f}%{closer:>5}/{v['of']:<2}{r['step_seconds_median']:8.2f}")
    moved = all(c[p]["final_distance_mean"] < c[p]["initial_distance_mean"] for p in c)
    L += ["", "  verdict   " + _verdict_text(v, moved, s["quick"], n)]
    L += ["", "  files"] + [f"    {k:<11} {p}" for k, p in s["files"].items()]
    m = s["machine"]
    L += ["", "  seconds   " + ", ".join(f"{k} {x:.1f}" for k, x in sec.items()),
          "  CPU s     " + ", ".join(f"{k} {x:.1f}" for k, x in s["cpu_seconds"].items())
          + f" (torch {s['torch_threads']} thread{'s' if s['torch_threads'] > 1 else ''}; {m['cpus']} CPUs, "
          f"load {m['load_1min_start']:.1f} at the start, {m['load_1min_end']:.1f} at the end)"]
    return "\n".join(L)


def _verdict_text(v: dict, moved: bool, quick: bool, n_objects: int) -> str:
    lead = abs(v["mppi_minus_mip_mean"])
    head = {"mip": f"the MIP ends {lead:.1f} closer to the goals on average (closer in {v['mip_closer_episodes']} "
                   f"of {v['of']} episodes)",
            "mppi": f"MPPI wins this run: it ends {lead:.1f} closer on average (closer in "
                    f"{v['mppi_closer_episodes']} of {v['of']} episodes)",
            "tie": "a tie"}[v["winner"]]
    note = ("" if moved else " NOTE: a planner did not move the objects toward their goals on average.")
    if quick:
        return (head + ". A smoke run on 2 objects (a tiny model, 0.4 s per push): it checks the pipeline, "
                "not which planner is better." + note)
    ref = PROJECT_RESULT.get(n_objects)
    return (head + f". {v['of']} episodes cannot settle it: the project's 100-episode runs with an 8-ReLU GNN "
            "(README, sorting) put the MIP ahead of MPPI on every variation"
            + (f", with {n_objects} objects {ref}" if ref else "")
            + "; with denser models MPPI catches up, and on pushing the two are about even." + note)


# ---------------------------------------------------------------------------- pushing
