"""``nn2mip demo``: the main job end to end, in minutes on a 2-core CPU.

The default task is object sorting (pymunk discs of two colours pushed into their colours'
goal discs), the task where this project's own closed-loop runs put the MIP planner ahead
of MPPI at equal time per step (README, "sorting": the 8-ReLU GNN, horizon 1). The demo:

1. collects random pushes with 2 objects;
2. trains a graph network (:class:`~nn2mip.models.gnn.InteractionGNN`, every unit a ReLU)
   on them, with resting far objects added so it generalises to more objects;
3. sparsifies it in rounds (each unit: ReLU, identity or zero) down to a few ReLUs;
4. compiles the sparse model for 4 objects into a MIP (sizes naive vs after the passes);
5. runs closed-loop MPC episodes, MIP (CBC) vs MPPI at the same seconds per step, from the
   same starts and goals, and reports which one ended closer to the goals.

``--quick`` (what CI runs) is a smaller version of the same pipeline on 2 objects. ``nn2mip
demo push`` runs the pushing pipeline instead (where the MIP and MPPI are about even) and
``nn2mip demo pwa`` the sparsifier's piecewise-affine recovery.

Every number the report prints is in ``summary.json``; the run refuses to write into a folder
that holds anything without ``force``.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from nn2mip.fileio import FileExistsNoForceError, atomic_path, to_jsonable

# the sorting experiment's closed loop, 8-ReLU GNN, horizon 1, 1.5 s per push, 100 episodes
# (README, "sorting, GNN at the issue's 100 epochs per round"): mean final distance MIP vs MPPI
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


class _Clock:
    """Wall and CPU seconds of consecutive stages (CPU: this process, all its threads, and its
    finished child processes). On a busy machine the wall time grows with the load; the CPU
    time is about what an idle one needs."""

    def __init__(self):
        self.wall, self.cpu = {}, {}
        self._start = self._mark = self._now()

    @staticmethod
    def _now() -> tuple[float, float]:
        t = os.times()
        return time.perf_counter(), t.user + t.system + t.children_user + t.children_system

    def lap(self, name: str) -> None:
        now = self._now()
        self.wall[name] = now[0] - self._mark[0]
        self.cpu[name] = now[1] - self._mark[1]
        self._mark = now

    def totals(self) -> tuple[dict, dict]:
        now = self._now()
        return ({**self.wall, "total": now[0] - self._start[0]}, {**self.cpu, "total": now[1] - self._start[1]})


def _say(msg: str) -> None:
    print(f"[nn2mip demo] {msg}", flush=True)


@contextlib.contextmanager
def small_model_threads(n: int = 1):
    """torch intra-op threads for the demo's small models (restored afterwards).

    Matrices of a few dozen units gain nothing from several threads, and on a machine whose
    cores are busy, torch's default (one thread per core) makes every thread wait for the
    slowest: ``demo --quick`` beside 4 busy processes spent 11.1 s in sparsify with the
    default threads and 1.3 s with one.
    """
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def prepare_out(out, force: bool, files=SORTING_FILES) -> Path:
    """The output folder, checked: an existing file is an error; a folder that holds anything
    is refused without ``force`` (with it only the demo's own ``files`` are replaced)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsNoForceError(f"--out {out} is a file, not a folder; give a folder (e.g. --out runs/demo)")
    if out.is_dir() and any(out.iterdir()) and not force:
        mine = sorted(p.name for p in out.iterdir() if p.name in files)
        what = "an earlier demo run" if "summary.json" in mine else "files"
        raise FileExistsNoForceError(f"--out {out} already holds {what}; pass --force to overwrite the demo's files "
                                     f"({', '.join(files)}) there, or choose an empty --out")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _write_json(path: Path, obj) -> None:
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(to_jsonable(obj), indent=1))


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(text)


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
    out = prepare_out(out_dir, force)
    torch.manual_seed(cfg.seed)
    clock = _Clock()
    load_start = os.getloadavg()[0]
    files = {}
    n = cfg.n_objects

    _say(f"1/5 collecting {cfg.transitions} random pushes with 2 objects (pymunk) ...")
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
    _say(f"2/5 training a graph network ({model.relu_count()} ReLUs) on the one-step error, {cfg.epochs} epochs ...")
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

    _say(f"3/5 sparsifying in rounds to {list(cfg.schedule)} ReLUs (Gumbel-softmax ReLU / identity / zero) ...")
    spec = sparsify(copy.deepcopy(model).train(), train, val, schedule=list(cfg.schedule), pretrained=True,
                    epochs_initial=0, epochs_search=cfg.epochs_search, epochs_per_round=cfg.epochs_per_round,
                    lam_relu=cfg.lam_relu, lam_id=cfg.lam_id, lam_reg=cfg.lam_reg, lr=cfg.lr, loss_fn=rollout_loss,
                    batch_size=cfg.batch_size, seed=cfg.seed, progress=progress)
    files["spectrum"] = spec.save(out / "spectrum", force=True, meta_fn=lambda m: meta)
    sparse = spec.models[-1].float().eval()
    pred = _prediction({"full": model, "sparse": sparse}, held_out, cfg.eval_horizon)
    clock.lap("sparsify")

    _say(f"4/5 compiling the {spec.relu_counts[-1]}-ReLU model for {n} objects into a horizon-{cfg.horizon} MIP ...")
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
    _say(f"5/5 closed loop: {cfg.episodes} episodes x {steps} pushes, MIP ({solver}) vs MPPI, "
         f"{cfg.time_limit:g} s per push for both, the same starts and goals ...")
    from tqdm.auto import tqdm

    logs = {"mip": [], "mppi": []}
    frames = []
    jobs = [(k, p) for k in range(cfg.episodes) for p in planners]  # interleaved: load hits both alike
    for k, p in tqdm(jobs, desc="episodes", disable=not progress, leave=False):
        ep = run_episode(env, planners[p], steps=steps, seed=seeds[k], frames=frames if (k, p) == (0, "mip") else None)
        logs[p].append(ep)
        # after every episode: a solver that fails later leaves the finished episodes' logs
        _write_json(out / "episodes.json", {"config": asdict(cfg), "seeds": seeds, "episodes": logs})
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
    _write_text(files["report"], report + "\n")
    _write_json(files["summary"], summary)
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

    _say(f"1/5 collecting {cfg.transitions} random pushes of the T (pymunk) ...")
    t0 = time.perf_counter()
    ds = collect("push_t", transitions=cfg.transitions, seed=cfg.seed, workers=cfg.workers, progress=progress)
    save_dataset(out / "push_t.npz", ds.obs, ds.actions, ds.meta, force=True)
    timings["collect"] = time.perf_counter() - t0

    _say(f"2/5 training a ReLU dynamics MLP {list(cfg.hidden)} on the {cfg.rollout}-step rollout error ...")
    t0 = time.perf_counter()
    full, report = train_dynamics(ds, hidden=cfg.hidden, history=cfg.history, rollout=cfg.rollout,
                                  epochs=cfg.epochs, lr=1e-3, batch_size=128, seed=cfg.seed, progress=progress)
    save_checkpoint(out / "full.pt", full, checkpoint_meta(full, ds, report), force=True)
    timings["train"] = time.perf_counter() - t0

    _say(f"3/5 sparsifying in rounds {list(cfg.schedule)} (Gumbel-softmax ReLU / identity / zero) ...")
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

    _say(f"4/5 compiling the {spectrum.relu_counts[-1]}-ReLU model into a horizon-{cfg.horizon} MIP ...")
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

    _say(f"5/5 closed-loop MPC: {cfg.episodes} episode(s) of {cfg.steps} pushes, MIP ({solver}) vs MPPI, "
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
    _write_json(out / "summary.json", summary)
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
