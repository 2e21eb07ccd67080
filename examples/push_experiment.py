"""Pushing (Push-T): MIP-MPC vs MPPI, CEM and gradient descent on sparsified dynamics models,
with the push trust region (paper §4.2-4.3, Figs. 4b and 5).

Stages (each skipped when its output exists, so a run resumes where it stopped; stage 3
also resumes inside a model, goal by goal, from ``RUN/episodes_relu*.json``; a log of another
protocol there is moved aside to ``*.replaced-DIGEST.json``, never overwritten):

1. collect random pushes (``env.sample_action``: pushes aimed through the T) -> ``RUN/push_t.npz``
2. train a gated ReLU DynamicsMLP on the rollout error and sparsify it in rounds
   (the spectrum's first model is the full all-ReLU one) -> ``RUN/spectrum/``
3. closed loop (Fig. 5): every planner on ``full_models``, ``sweep_planners`` on the other
   ``models``, same goals, same per-step wall clock, every planner restricted to the same
   :class:`~nn2mip.control.region.PushRegion` (push start near the T, bounded length, as
   in the data) -> ``OUT/comparison.json``, ``OUT/comparison.png``, per-step logs
   ``OUT/steps_relu*.json`` (seconds, status, gap, binaries, plan source, distance)
4. open loop (Fig. 4b): the L1 cost under each model reached by each planner from the
   closed loop's first states toward its goals -> ``OUT/open_loop.json``, ``OUT/open_loop.png``

Planner settings (``Config.planner_options``) were tuned with the same effort for MPPI,
CEM and the MIP on 5-6 goals of the 24-ReLU model (noise, temperature, samples; init
std; warm-start planner and its share of the step): MPPI's defaults (noise 0.2 of the box)
looked worse than small noise (0.05) with a sharp temperature (0.01) there, but on the 20
goals of the full run the tuned MPPI (40.5 px at 24 ReLUs) is no better than the first
run's defaults (40.9): closed-loop means over 20 goals move by +-6 px from run to run, so read
ratios with their bootstrap intervals (``paired`` in the JSON). GD got 32 restarts. The MIP
spends ``warm_time`` of each step on that MPPI and the rest in CBC, and returns the better
of the two plans under the model.

    python examples/push_experiment.py --quick          # a few minutes, small everything
    python examples/push_experiment.py                  # 50k pushes, 3x128, 36/24/18/15 ReLUs
    python examples/push_experiment.py --until spectrum # stop after stage 2
    python examples/push_experiment.py --skip-compare   # stage 4 only

Levers (each its own ``--run`` / ``--out``; see results/push/random_data/, docs/results.md):
``--horizon 3 --time-limit 2`` (longer horizon / budget, the same for every planner;
``--warm-time`` the MIP's MPPI share), ``--planner-options '{"mppi": {...}}'`` (re-tune the
samplers at a new horizon; 8-goal pilots barely tell settings apart: the same planner's mean
moves by up to ~1.8x between runs),
a push-length cost for every planner (``--planner-options '{"mip": {"cost": {"norm": "l1",
"action_weight": 0.1, "action_diff": [[2, 0], [3, 1]]}}, "mppi": {"cost": {...the same}}}'``; the MIP's
warm-start MPPI takes mppi's options), ``--region-quantile`` / ``--max-push`` / ``--end-radius`` (a tighter push region), and a
better model: ``--transitions 100000 --extend-data runs/push_exp/push_t.npz`` (50k new pushes)
with ``--polish-from runs/push_exp/spectrum --polish-epochs 20`` (the sparse models trained on,
kinds frozen: ~1 min a model) or a new spectrum ``--hidden 256,256,256 --epochs-polish 10``
(measured here at 25-90 s an epoch on 2 shared cores, over an hour: not run to the end).
Model levers (results/push/region_data/): ``--region-data`` with ``--extend-data`` (the new pushes
drawn uniformly from the planners' push region fitted to the base data; 82 % of the random
pushes lie outside it), ``--frame object`` (the model reads keypoints and push relative to the
T's centre: a linear input map, exact in the MIP) and ``--adaptive-region`` (each planner's
region shrinks after a push that gains far less than its model predicted).
Closed-loop data: ``--aggregate-from RUN`` (DAgger-style data: RUN's data plus closed loops of
``--planners`` on its model, fresh goals, and noisy branches from every state they visit;
:mod:`nn2mip.control.aggregate`), trained on with ``--polish-from RUN/spectrum``.
Ensembles: ``--ensemble SPECTRUM,...`` (every planner plans on the mean of RUN's model and
those spectra's models of the same ReLU count, :class:`nn2mip.models.ensemble.MeanEnsemble`).
Independent members: ``--train-seed S --until spectrum`` trains an independent member on RUN's data (the
goals keep the run's seed).
The MIP plans in a worker process (``--solver-process``, the default), so a CBC abort costs a
step, not the run.
Two read-only modes on finished runs:

    python examples/push_experiment.py --diagnose --run RUN --out OUT --models 24 --horizon 3 --time-limit 2
        # replays the episode logs: model one-step error, stuck pushes, predicted vs real gain;
        # with --ensemble, the members' disagreement and how well it ranks the error; the log must
        # hold the protocol the options name (--episodes-log FILE: replay any log with this model)
    python examples/push_experiment.py --summarize results/push/random_data/*/comparison.json --out results/push/random_data/levers
        # MPPI/MIP ratio with its 95% interval per run -> levers.json, levers.png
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
    batch_size: int = 128
    epochs_polish: int = 0  # per round, the saved sparse model trained on with its kinds frozen
    # collect only ``transitions`` minus this dataset's pushes (seed + 1) and train on both
    extend_data: str | None = None
    # the collected pushes drawn uniformly from the push region fitted to extend_data (the
    # pushes planners can choose), not aimed through the T; the comparison then uses that region
    region_data: bool = False
    # small ReLU/ID penalties: with the demo's lam_relu 2e-3 the search turned all but 0-2 of
    # the budget's units into identities (a near-linear model, val loss 1.47 vs 0.70 full)
    lam_relu: float = 1e-5
    lam_id: float = 1e-5
    # DAgger-style: a finished run (its data and spectrum) whose planners' closed loops on fresh
    # goals, plus noisy branches from every state they visit, are added to its data (stage 1)
    aggregate_from: str | None = None
    aggregate_episodes: int = 80
    aggregate_branches: int = 4
    aggregate_noise: float = 10.0
    # "object": the model reads keypoints and push relative to the T's centre
    # (PushTEnv.object_frame_map, translation invariant); "world": raw coordinates
    frame: str = "world"
    models: tuple = (35, 24, 18, 15)  # relu counts compared in closed loop (Fig. 5) and open loop (Fig. 4b)
    full_models: tuple = (24,)  # models every planner runs on; the others run sweep_planners only
    planners: tuple = ("mip", "mppi", "cem", "gd")
    sweep_planners: tuple = ("mip", "mppi")
    episodes: int = 20
    steps: int = 10
    horizon: int = 2
    time_limit: float = 1.0
    region_quantile: float = 0.95
    # pushes must end within this of the T's centre (the data's 95% quantile is ~80): with 80,
    # ~60% of closed-loop pushes after the first missed the T (the model, smooth across the
    # contact boundary, predicts motion for them); with 25 every planner's push goes through
    # the T's middle and final errors halved for MIP and MPPI alike on 6 goals (None: fitted)
    region_end_radius: float | None = 25.0
    # replaces the fitted bound on the push vector |end - start| per coordinate (None: fitted)
    region_max_push: float | None = None
    # every planner's push region shrinks after a push that gained far less than the model
    # predicted and grows back after good ones (nn2mip.control.region.AdaptiveRegion)
    adaptive_region: bool = False
    # other spectra (directories) whose model of each ReLU count is averaged with RUN's:
    # planners plan on the MeanEnsemble (nn2mip.models.ensemble), the MIP with every member's binaries
    ensemble: tuple = ()
    # the MIP planner in a worker process (nn2mip.control.isolated): a CBC crash (SIGABRT in a
    # heuristic, seen here) costs one step, logged with the shifted plan, not the run. It solves
    # the same MIPs, so it is not part of the episode logs' fingerprint
    solver_process: bool = True
    openloop_goals: int = 20
    # open loop only: the MIP also with this longer limit on full_models, to show how far the
    # per-step incumbent is from what CBC proves given time (None: skip)
    openloop_long_limit: float | None = 10.0
    # tuned settings, the same effort for each (see the module doc); the MIP spends warm_time
    # of its step on a warm-start sampler and the rest in CBC
    planner_options: dict = field(default_factory=lambda: {
        "mppi": {"noise": 0.05, "temperature": 0.01, "samples": 1000},
        "cem": {},
        "gd": {"restarts": 32},
        "mip": {"warm_planner": "mppi", "warm_time": 0.2}})
    seed: int = 0
    # seed of stage 2 alone (weights, data split, gates); None: ``seed``. Another value trains an
    # independent model on the same data, e.g. an ensemble member, while the goals stay the same
    train_seed: int | None = None
    workers: int = 2
    extra: dict = field(default_factory=dict)

    @classmethod
    def quick(cls) -> "Config":
        return cls(openloop_long_limit=2.0, transitions=2000, hidden=(48, 48), rollout=3, schedule=(24, 12), epochs_initial=8,
                   epochs_per_round=3, models=(12,), full_models=(12,), planners=("mip", "mppi"), episodes=2,
                   steps=3, horizon=2, time_limit=0.5, openloop_goals=2)


def say(msg: str) -> None:
    print(f"[push_experiment {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def stage_data(cfg: Config, run: Path):
    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs.collect import collect

    path = run / "push_t.npz"
    if path.exists():
        say(f"1/4 data: reusing {path}")
        return load_dataset(path)
    if cfg.aggregate_from:
        return stage_aggregate(cfg, Path(cfg.aggregate_from), path)
    base = load_dataset(cfg.extend_data, task="push_t") if cfg.extend_data else None
    have = 0 if base is None else base.transitions
    if have >= cfg.transitions:
        raise SystemExit(f"--extend-data {cfg.extend_data} already holds {have} pushes >= --transitions "
                         f"{cfg.transitions}: raise --transitions or drop --extend-data")
    seed = cfg.seed + (1 if base is not None else 0)  # new pushes, not a copy of the base's
    env_kw, region = {}, None
    if cfg.region_data:
        if base is None:
            raise SystemExit("--region-data samples the new pushes from the push region fitted to --extend-data's "
                             "pushes: give --extend-data")
        from nn2mip.envs import make
        region = region_from_data(base, make("push_t"), cfg.region_quantile, cfg.region_end_radius,
                                  cfg.region_max_push).describe()
        env_kw = {"sample_region": {k: region[k] for k in ("radius", "max_push", "end_radius")}}
    say(f"1/4 collecting {cfg.transitions - have} pushes (seed {seed}, workers={cfg.workers})"
        + (f" to add to {cfg.extend_data}'s {have}" if base is not None else "")
        + (f", uniform in the push region {env_kw['sample_region']}" if region else "") + " ...")
    t0 = time.perf_counter()
    ds = collect("push_t", transitions=cfg.transitions - have, seed=seed, workers=cfg.workers, progress=True,
                 **env_kw)
    obs, actions, meta = ds.obs, ds.actions, {**ds.meta, "collect_seconds": time.perf_counter() - t0}
    if region is not None:  # the comparison uses this region, not one refitted to the mixed data
        meta.update(collection="PushTEnv.sample_region_push (uniform in the push region)", planning_region=region)
    if base is not None:
        if base.obs.shape[1:] != obs.shape[1:]:
            raise SystemExit(f"--extend-data {cfg.extend_data} has episodes of shape {base.obs.shape[1:]}, the new "
                             f"ones {obs.shape[1:]}: collect with the same episode length")
        obs, actions = np.concatenate([base.obs, obs]), np.concatenate([base.actions, actions])
        meta["extends"] = {"path": str(cfg.extend_data), "transitions": have, "seed": base.meta.get("seed")}
    save_dataset(path, obs, actions, meta)
    say(f"    {ds.obs.shape[0]} episodes in {time.perf_counter() - t0:.0f} s")
    return load_dataset(path)


def stage_aggregate(cfg: Config, source: Path, path: Path):
    """Stage 1, DAgger-style (``--aggregate-from SOURCE``): SOURCE's planners (``cfg.planners``
    with their options, on SOURCE's ``full_models[0]`` model and push region) run in closed loop
    on ``aggregate_episodes`` fresh goals (never the comparison's), in turn; from every state
    they visit, ``aggregate_branches`` episodes start with the planned push plus Gaussian noise
    (``aggregate_noise``) and go on with pushes from the push region
    (:func:`nn2mip.control.aggregate.closed_loop_data`). Saved with SOURCE's data as
    ``path``; the recorded push region is SOURCE's, so the comparison keeps it."""
    from nn2mip.control.aggregate import closed_loop_data
    from nn2mip.control.experiments import load_spectrum
    from nn2mip.control.factory import planner_setup
    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs import make

    base = load_dataset(source / "push_t.npz", task="push_t")
    if not (source / "spectrum" / "spectrum.json").exists():
        raise SystemExit(f"--aggregate-from {source}: no spectrum there ({source / 'spectrum'}); run its stage 2 first")
    if base.actions.shape[1] != cfg.steps:
        raise SystemExit(f"--aggregate-from {source}: its episodes have {base.actions.shape[1]} pushes, --steps is "
                         f"{cfg.steps}; give --steps {base.actions.shape[1]} so the new episodes fit the data")
    env = make("push_t")
    region = region_from_data(base, env, cfg.region_quantile, cfg.region_end_radius, cfg.region_max_push)
    entries = {n: (m, meta) for n, m, meta in load_spectrum(source / "spectrum")}
    n = cfg.full_models[0]
    if n not in entries:
        raise SystemExit(f"--aggregate-from {source}: no {n}-ReLU model (it has {sorted(entries)}); change --full-models")
    model, meta = entries[n]
    planners = _planners(cfg, cfg.planners, model, planner_setup(meta, env), region)
    bounds = {k: region.describe()[k] for k in ("radius", "max_push", "end_radius")}
    say(f"1/4 closed-loop data: {', '.join(planners)} on {source}'s {n}-ReLU model, {cfg.aggregate_episodes} "
        f"episodes x {cfg.steps} pushes, {cfg.aggregate_branches} branches a state (noise {cfg.aggregate_noise:g}) ...")
    done = base.meta.get("aggregation_rounds", 0)  # each round its own fresh goals
    try:
        obs, actions, agg = closed_loop_data(make("push_t", sample_region=bounds), planners, cfg.aggregate_episodes,
                                             cfg.steps, seed=cfg.seed + done * 100_000,
                                             branches=cfg.aggregate_branches, noise=cfg.aggregate_noise, say=say)
    finally:
        _close(planners)
    obs_all, act_all = np.concatenate([base.obs, obs]), np.concatenate([base.actions, actions])
    meta = {k: v for k, v in base.meta.items() if k not in ("version", "nn2mip_version")}
    meta.update(agg, aggregation_rounds=done + 1,
                aggregation_history=[*base.meta.get("aggregation_history", []), agg["aggregation"]],
                planning_region=base.meta.get("planning_region", region.describe()),
                episodes=int(obs_all.shape[0]), transitions=int(act_all.shape[0] * act_all.shape[1]),
                obs_low=obs_all.min(axis=(0, 1)).tolist(), obs_high=obs_all.max(axis=(0, 1)).tolist(),
                extends={"path": str(source / "push_t.npz"), "transitions": base.transitions,
                         "model": str(source / "spectrum"), "relus": n})
    save_dataset(path, obs_all, act_all, meta)
    say(f"    {obs.shape[0]} episodes ({obs.shape[0] * cfg.steps} pushes) in {agg['aggregation']['seconds']:.0f} s; "
        f"closed-loop final distance {agg['aggregation']['final_distance_mean']}")
    return load_dataset(path)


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
    spectrum.save(d, meta={"train_seconds": seconds, "config": _jsonable(asdict(cfg))},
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

    from nn2mip.control.experiments import load_spectrum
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
    spec.save(d, meta={"train_seconds": time.perf_counter() - t0, "config": _jsonable(asdict(cfg))},
              meta_fn=lambda m: checkpoint_meta(m, ds, None))
    return json.loads((d / "spectrum.json").read_text())


def region_from_data(ds, env, quantile: float, end_radius: float | None = None, max_push: float | None = None):
    """The push trust region fitted to the data (see nn2mip.control.region.PushRegion.fit);
    ``end_radius`` and ``max_push`` replace the fitted bounds on ``|end - centre|`` and
    ``|end - start|`` when given."""
    from nn2mip.control.region import PushRegion

    C, c0 = env.center_map()
    if "planning_region" in ds.meta:  # --region-data: the region the extension's pushes were drawn from
        rec = ds.meta["planning_region"]
        return PushRegion((C, c0), rec["radius"], rec["max_push"], action_low=0.0, action_high=env.workspace,
                          end_radius=rec["end_radius"])
    r = PushRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, ds.action_dim),
                       C, c0, quantile=quantile, workspace=env.workspace, end=True)
    if end_radius is not None or max_push is not None:
        r = PushRegion((C, c0), r.radius, r.max_push if max_push is None else max_push, action_low=r.action_low,
                       action_high=r.action_high, end_radius=r.end_radius if end_radius is None else end_radius)
    return r


def _planners(cfg: Config, names, model, setup, region) -> dict:
    """The planners of ``names`` with their ``cfg.planner_options`` (tuned settings, the MIP's
    warm-start planner), all with the same per-step budget ``cfg.time_limit`` and region."""
    from nn2mip.control.factory import make_planner

    out = {}
    for p in names:
        opts = dict(cfg.planner_options.get(p, {}))
        own = region
        if cfg.adaptive_region and region is not None:  # each planner its own region, shrunk by its own misses
            import copy
            own = copy.deepcopy(region)
        if p == "mip":
            warm = opts.pop("warm_planner", None)
            if warm is not None:  # a sampler spends warm_time of the step; CBC gets the rest
                # a spec: make_planner builds it (in the worker process with --solver-process)
                opts["warm_planner"] = {"name": warm, "time_limit": opts.pop("warm_time"),
                                        **cfg.planner_options.get(warm, {})}
        kw = dict(horizon=cfg.horizon, time_limit=cfg.time_limit, seed=cfg.seed, action_region=own, **opts)
        if p == "mip" and cfg.solver_process and own is region:
            from nn2mip.control.isolated import IsolatedPlanner
            out[p] = IsolatedPlanner(make_planner, p, model, setup, timeout=max(60.0, 10 * cfg.time_limit), **kw)
        else:
            out[p] = make_planner(p, model, setup, **kw)
        if own is not region:
            from nn2mip.control.region import AdaptiveRegion
            out[p] = AdaptiveRegion(out[p], own, model)
    return out


def load_models(cfg: Config, run: Path) -> dict:
    """``{relus: (model, meta)}`` of RUN's spectrum; with ``cfg.ensemble`` each model is the
    :class:`~nn2mip.models.ensemble.MeanEnsemble` of RUN's and every listed spectrum's model of
    that ReLU count (meta: RUN's, whose data the bounds and the region come from)."""
    from nn2mip.control.experiments import load_spectrum
    from nn2mip.models.ensemble import MeanEnsemble

    entries = {n: (m, meta) for n, m, meta in load_spectrum(run / "spectrum")}
    if not cfg.ensemble:
        return entries
    others = [{n: m for n, m, _ in load_spectrum(Path(d))} for d in cfg.ensemble]
    out = {}
    for n, (model, meta) in entries.items():
        if all(n in o for o in others):
            out[n] = (MeanEnsemble([model, *(o[n] for o in others)]).eval(), meta)
    if not out:
        raise SystemExit(f"--ensemble: no ReLU count is in every spectrum ({run / 'spectrum'}: {sorted(entries)}; "
                         + "; ".join(f"{d}: {sorted(o)}" for d, o in zip(cfg.ensemble, others)) + ")")
    return out


def _close(planners: dict) -> None:
    """Stop the planners' worker processes (``--solver-process``)."""
    for p in planners.values():
        if hasattr(p, "close"):
            p.close()


def _log_tag(cfg: Config, use_region: bool) -> str:
    """Suffix of RUN's episode logs of a protocol variant (no region, an ensemble): a variant
    never resumes another's log; two ensembles of the same size differ by the digest of their
    member spectra's paths)."""
    ens = f"_ens{1 + len(cfg.ensemble)}-{_digest([str(d) for d in cfg.ensemble])[:6]}" if cfg.ensemble else ""
    return ("" if use_region else "_noregion") + ens


def _digest(x) -> str:
    """A stable hex digest of a JSON-able value."""
    import hashlib

    return hashlib.sha1(json.dumps(_jsonable(x), sort_keys=True).encode()).hexdigest()


def _differences(a: dict, b: dict) -> list[str]:
    """The keys whose values differ between two fingerprints."""
    return sorted(k for k in {*a, *b} if a.get(k) != b.get(k))


def _fingerprint(cfg: Config, n: int, names, use_region: bool) -> dict:
    """What an episode log must match to be resumed (same planners, settings, goals, budget)."""
    return _jsonable({"relu_count": n, "planners": list(names), "planner_options": cfg.planner_options,
                      "steps": cfg.steps, "horizon": cfg.horizon, "time_limit": cfg.time_limit,
                      "seed": cfg.seed, "region": use_region, "region_quantile": cfg.region_quantile,
                      "region_end_radius": cfg.region_end_radius,
                      # only when set, so logs written before the option existed still resume
                      **({"region_max_push": cfg.region_max_push} if cfg.region_max_push is not None else {}),
                      **({"adaptive_region": True} if cfg.adaptive_region else {}),
                      **({"ensemble": [str(d) for d in cfg.ensemble]} if cfg.ensemble else {})})


def run_model(cfg: Config, env, planners: dict, log_path: Path, fingerprint: dict) -> dict:
    """Episodes of every planner on the same goals, interleaved (goal k of each planner before
    goal k+1, so machine load hits them alike), the log written atomically after each episode;
    an existing log with the same ``fingerprint`` is resumed from its last finished goal."""
    from nn2mip.control.mpc import compare, run_episode, summarize

    names = list(planners)
    payload = {"meta": fingerprint, "planners": {n: {"episodes": [], "summary": {}} for n in names},
               "comparison": {}}
    if log_path.exists():
        old = json.loads(log_path.read_text())
        if old.get("meta") == fingerprint:
            done = min(len(old["planners"][n]["episodes"]) for n in names)
            for n in names:
                payload["planners"][n]["episodes"] = old["planners"][n]["episodes"][:done]
            say(f"    resuming {log_path} after {done} goals")
        else:  # another protocol's episodes: kept under a name of their own, never overwritten
            aside = log_path.with_name(f"{log_path.stem}.replaced-{_digest(old.get('meta'))[:8]}.json")
            log_path.replace(aside)
            say(f"    {log_path} holds another protocol's episodes (differs in "
                f"{', '.join(_differences(old.get('meta') or {}, fingerprint))}): moved to {aside}")
    for k in range(len(payload["planners"][names[0]]["episodes"]), cfg.episodes):
        for n in names:
            ep = run_episode(env, planners[n], steps=cfg.steps, seed=1000 + cfg.seed + k)
            slot = payload["planners"][n]
            slot["episodes"].append(ep)
            slot["summary"] = summarize(slot["episodes"])
        payload["comparison"] = compare(payload["planners"], names[0])
        _write(log_path, payload)
        say(f"    goal {k + 1}/{cfg.episodes}: " + ", ".join(
            f"{n} {payload['planners'][n]['summary']['distance_mean']:.1f}" for n in names))
    for n in names:
        payload["planners"][n]["summary"] = summarize(payload["planners"][n]["episodes"])
    payload["comparison"] = compare(payload["planners"], names[0])
    return payload


STEP_KEYS = ("t", "seconds", "solve_seconds", "status", "gap", "objective", "best_bound", "model_objective",
             "warm_objective", "binaries", "relu_binaries", "warm_start", "plan_source", "fallback", "error", "distance")


def _mip_step_stats(episodes) -> dict:
    """Median step seconds, fraction optimal, median gap, binaries, plan sources of MIP steps."""
    rows = [r for e in episodes for r in e["steps"] if r.get("replanned") or r.get("error")]
    if not rows:
        return {}
    sec = [r["seconds"] for r in rows if r.get("seconds") is not None]
    gaps = [r["gap"] for r in rows if r.get("gap") is not None]
    bins = [r["binaries"] for r in rows if r.get("binaries") is not None]
    src = [r.get("plan_source") for r in rows]
    return {"steps": len(rows), "step_seconds_median": float(np.median(sec)) if sec else None,
            "optimal_fraction": float(np.mean([r.get("status") == "optimal" for r in rows])),
            "no_incumbent_fraction": float(np.mean([r.get("status") not in ("optimal", "feasible") for r in rows])),
            "warm_start_plan_fraction": float(np.mean([x == "warm_start" for x in src])),
            "error_fraction": float(np.mean([r.get("error") is not None for r in rows])),
            "gap_median": float(np.median(gaps)) if gaps else None,
            "binaries_median": float(np.median(bins)) if bins else None,
            "relu_binaries_median": float(np.median([r["relu_binaries"] for r in rows
                                                      if r.get("relu_binaries") is not None] or [np.nan]))}


def stage_compare(cfg: Config, run: Path, out: Path, ds, index: dict, force: bool, use_region: bool = True):
    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make

    tag, log_tag = ("" if use_region else "_noregion"), _log_tag(cfg, use_region)
    path = out / f"comparison{tag}.json"
    if path.exists() and not force:
        say(f"3/4 comparison: {path} exists (pass --force to redo it)")
        return json.loads(path.read_text())
    env = make("push_t")
    region = (region_from_data(ds, env, cfg.region_quantile, cfg.region_end_radius, cfg.region_max_push)
              if use_region else None)
    say(f"3/4 closed loop: {', '.join(cfg.planners)} on {list(cfg.full_models)} ReLUs, "
        f"{', '.join(cfg.sweep_planners)} on the rest of {list(cfg.models)}; {cfg.episodes} goals x "
        f"{cfg.steps} pushes, horizon {cfg.horizon}, {cfg.time_limit:g} s a step; region "
        f"{region.describe() if region else None}")
    entries = load_models(cfg, run)
    result = {"config": _jsonable(asdict(cfg)), "region": region.describe() if region else None,
              "machine": _machine(),
              "data": {"transitions": int(ds.actions.shape[0] * ds.actions.shape[1]),
                       "collect_seconds": ds.meta.get("collect_seconds"),
                       "region_data": "planning_region" in ds.meta,
                       "aggregation_rounds": ds.meta.get("aggregation_rounds", 0)},
              "spectrum": {"relu_counts": index["relu_counts"], "val_errors": index["val_errors"],
                           "train_seconds": index.get("meta", {}).get("train_seconds"),
                           "polished_from": index.get("meta", {}).get("polished_from"),
                           "ensemble": [str(d) for d in cfg.ensemble]},
              "models": {}, "rows": []}
    for n in cfg.models:
        if n not in entries:
            raise SystemExit(f"no {n}-ReLU model in the spectrum (it has {sorted(entries)}); change --models")
        model, meta = entries[n]
        names = cfg.planners if n in cfg.full_models else cfg.sweep_planners
        planners = _planners(cfg, names, model, planner_setup(meta, env), region)
        t0 = time.perf_counter()
        try:
            cmp = run_model(cfg, env, planners, run / f"episodes_relu{n}_h{cfg.horizon}{log_tag}.json",
                            _fingerprint(cfg, n, names, use_region))
        finally:
            _close(planners)
        summ = {p: s["summary"] for p, s in cmp["planners"].items()}
        mip_eps = cmp["planners"].get("mip", {}).get("episodes", [])
        result["models"][str(n)] = {
            "planners": list(names), "summary": summ, "comparison": cmp["comparison"],
            "mip_steps": _mip_step_stats(mip_eps),
            "ratio_mppi_over_mip": (summ["mppi"]["distance_mean"] / summ["mip"]["distance_mean"]
                                    if {"mip", "mppi"} <= set(summ) else None),
            "seconds": time.perf_counter() - t0,
            "final_distances": {p: [e["metrics"]["distance"] for e in s["episodes"]]
                                for p, s in cmp["planners"].items()}}
        result["rows"] += [{"relus": n, "planner": p, **s} for p, s in summ.items()]
        # per-step logs, compact (no actions/observations), for every planner
        _write(out / f"steps_relu{n}{tag}.json",
               {"relu_count": n, "keys": list(STEP_KEYS), "planners": {
                   p: [[[r.get(k) for k in STEP_KEYS] for r in e["steps"]] for e in s["episodes"]]
                   for p, s in cmp["planners"].items()}})
        say(f"    {n} ReLUs: " + "; ".join(f"{p} mean {s.get('distance_mean', float('nan')):.1f} "
                                           f"median {s.get('distance_median', float('nan')):.1f}"
                                           for p, s in summ.items()))
        _write(path, result)  # after every model, so a late crash keeps the finished ones
    return result


def stage_openloop(cfg: Config, run: Path, out: Path, ds, force: bool) -> dict:
    """Fig. 4b: the trajectory-optimisation cost under each model reached by each planner from
    the same states toward the same goals (the closed loop's first step), at the same
    horizon, budget and region; the MIP's own gap and status alongside."""
    from nn2mip.control.factory import planner_setup
    from nn2mip.envs import make

    path = out / "open_loop.json"
    if path.exists() and not force:
        say(f"4/4 open loop: {path} exists (pass --force to redo it)")
        return json.loads(path.read_text())
    env = make("push_t")
    region = region_from_data(ds, env, cfg.region_quantile, cfg.region_end_radius, cfg.region_max_push)
    entries = load_models(cfg, run)
    say(f"4/4 open loop: {', '.join(cfg.planners)} on {list(cfg.models)} ReLUs, {cfg.openloop_goals} problems, "
        f"horizon {cfg.horizon}, {cfg.time_limit:g} s a plan")
    res = {"config": _jsonable(asdict(cfg)), "machine": _machine(), "horizon": cfg.horizon,
           "time_limit": cfg.time_limit, "goals": cfg.openloop_goals, "norm": "l1", "rows": []}
    for n in cfg.models:
        model, meta = entries[n]
        setup = planner_setup(meta, env)
        planners = _planners(cfg, cfg.planners, model, setup, region)
        if cfg.openloop_long_limit and n in cfg.full_models and "mip" in cfg.planners:
            long_cfg = Config(**{**asdict(cfg), "time_limit": cfg.openloop_long_limit})
            planners[f"mip_{cfg.openloop_long_limit:g}s"] = _planners(long_cfg, ("mip",), model, setup, region)["mip"]
        try:
            _openloop_rows(cfg, env, model, setup, planners, n, res["rows"])
        finally:
            _close(planners)
        say(f"    {n} ReLUs: " + ", ".join(
            f"{p} {np.mean([r['objective'] for r in res['rows'] if r['relus'] == n and r['planner'] == p and r['objective'] is not None]):.1f}"
            for p in planners))
        _write(path, res)
    return res


def _openloop_rows(cfg: Config, env, model, setup, planners: dict, n: int, rows: list) -> None:
    """Every planner once on each open-loop problem (the closed loop's first states and goals)."""
    from nn2mip.control.experiments import problems
    from nn2mip.control.rollout import evaluate

    for k, (hist, goal) in enumerate(problems(env, cfg.openloop_goals, setup["history"], 1000 + cfg.seed)):
        for name, p in planners.items():
            p.reset()
            t0 = time.perf_counter()
            try:
                plan = p.plan(hist, goal)
                obj, err = float(evaluate(model, *hist, plan[None], p.cost, goal)[0]), None
            except Exception as exc:  # recorded; one failed solve does not end the sweep
                obj, err = None, f"{type(exc).__name__}: {exc}"
            st = p.last_stats or {}
            rows.append({"relus": n, "planner": name, "problem": k, "objective": obj,
                         "seconds": time.perf_counter() - t0, "status": st.get("status"),
                         "gap": st.get("gap"), "best_bound": st.get("best_bound"),
                         "binaries": st.get("binaries"), "plan_source": st.get("plan_source"), "error": err})


def diagnose(env, model, planners: dict, stuck_px: float = 1.0, reference=None, others: dict | None = None) -> dict:
    """Why a better plan under the model need not end closer: each planner's executed pushes
    replayed in the simulator (same seed, goal and actions, so the same states) with the
    model's one-step prediction of each. Per planner: the model's one-step error (mean
    keypoint px), the fraction of pushes that moved the T less than ``stuck_px`` and what
    the model predicted for those, and the predicted vs realised one-step decrease of the
    goal distance (an optimiser that exploits model error shows predicted >> realised).
    ``replay_mismatch``: largest difference between the replayed and logged final states.
    ``reference`` (e.g. the spectrum's full model): its one-step error on the same pushes, and
    how well its distance from the model's prediction ranks the model's error (Spearman).
    A model with ``members`` (a :class:`~nn2mip.models.ensemble.MeanEnsemble`): the members'
    disagreement (mean keypoint distance of each member's prediction from their mean) and its
    Spearman rank correlation with the error — an ensemble-disagreement penalty can only steer a
    planner away from mispredicted pushes if that correlation is well above 0.
    ``others`` (``{label: model}``, e.g. the spectrum's other models) and the ensemble's members
    (``member0``, ...): each one's mean one-step error on the same pushes
    (``other_one_step_error_means``): is the error the planned-on model's alone, where the
    planner exploited it, or shared by models the planner never saw?"""
    from nn2mip.control.rollout import predict

    def kp(a, b):
        return float(np.linalg.norm((np.asarray(a) - np.asarray(b)).reshape(-1, 2), axis=1).mean())

    member_models = list(getattr(model, "members", None) or [])
    members = [f"member{k}" for k in range(len(member_models))]
    others = {**(others or {}), **dict(zip(members, member_models))}
    out = {}
    for name, slot in planners.items():
        rows, other_errors, mismatch = [], {label: [] for label in others}, 0.0
        for ep in slot["episodes"]:
            obs, _ = env.reset(seed=ep["seed"])
            goal = np.asarray(ep["goal"], float)
            env.set_goal(goal)
            obs = np.asarray(obs, float)
            for rec in ep["steps"]:
                a = np.asarray(rec["action"], float)

                def one_step(m):
                    return predict(m, obs[None], np.zeros((0, a.size)), a[None])[1]

                pred = one_step(model)
                nxt = np.asarray(env.step(a)[0], float)
                d0 = env.metrics(obs, goal)["distance"]
                ref_pred = one_step(reference) if reference is not None else np.full_like(pred, np.nan)
                other_preds = {label: one_step(m) for label, m in others.items()}  # each member once
                rows.append({"error": kp(pred, nxt), "reference_error": kp(ref_pred, nxt),
                             "reference_gap": kp(ref_pred, pred),
                             "disagreement": _disagreement([other_preds[k] for k in members]),
                             "moved": kp(nxt, obs), "predicted_move": kp(pred, obs),
                             "predicted_gain": d0 - env.metrics(pred, goal)["distance"],
                             "gain": d0 - env.metrics(nxt, goal)["distance"]})
                for label, p in other_preds.items():
                    other_errors[label].append(kp(p, nxt))
                obs = nxt
            mismatch = max(mismatch, float(np.abs(obs - np.asarray(ep["final_obs"], float)).max()))
        if not rows:
            continue
        col = {k: np.array([r[k] for r in rows]) for k in rows[0]}
        stuck = col["moved"] < stuck_px
        out[name] = {"pushes": len(rows), "one_step_error_mean": float(col["error"].mean()),
                     "one_step_error_median": float(np.median(col["error"])),
                     "reference_one_step_error_mean": float(col["reference_error"].mean()) if reference is not None else None,
                     "stuck_fraction": float(stuck.mean()),
                     "predicted_move_when_stuck_mean": float(col["predicted_move"][stuck].mean()) if stuck.any() else None,
                     "predicted_gain_mean": float(col["predicted_gain"].mean()), "gain_mean": float(col["gain"].mean()),
                     "replay_mismatch": mismatch,
                     "spearman_reference_gap_vs_error": _spearman(col["reference_gap"], col["error"]),
                     "member_disagreement_mean": (float(col["disagreement"].mean())
                                                  if np.isfinite(col["disagreement"]).all() else None),
                     "spearman_disagreement_vs_error": _spearman(col["disagreement"], col["error"]),
                     "other_one_step_error_means": {label: float(np.mean(v)) for label, v in other_errors.items()}}
    return out


def _ranks_text(v: dict) -> str:
    """The rank correlations of :func:`diagnose`'s entry ``v`` for the console."""
    def r(x):
        return "n/a" if x is None else f"{x:+.2f}"
    text = f", rank corr. of |full - model| with error {r(v['spearman_reference_gap_vs_error'])}"
    if v["other_one_step_error_means"]:
        text += ", others' error " + " ".join(f"{k} {e:.1f}" for k, e in v["other_one_step_error_means"].items())
    if v["member_disagreement_mean"] is not None:
        text += (f", members' disagreement {v['member_disagreement_mean']:.1f} px (rank corr. with error "
                 f"{r(v['spearman_disagreement_vs_error'])})")
    return text


def _disagreement(member_preds) -> float:
    """Mean keypoint distance of each ensemble member's one-step prediction from their mean
    (NaN without members)."""
    if not member_preds:
        return float("nan")
    preds = np.stack(member_preds)
    return float(np.linalg.norm((preds - preds.mean(0)).reshape(len(preds), -1, 2), axis=-1).mean())


def _spearman(x, y) -> float | None:
    """Spearman rank correlation of ``x`` and ``y`` (ties broken by order); None when either is
    constant or not finite (nothing to rank)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if not (np.isfinite(x).all() and np.isfinite(y).all()) or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    rx, ry = (np.argsort(np.argsort(v)).astype(float) for v in (x, y))
    return float(np.corrcoef(rx, ry)[0, 1])


def stage_diagnose(cfg: Config, run: Path, out: Path, use_region: bool = True, episodes_log=None) -> dict:
    """:func:`diagnose` on the episode logs of ``cfg.models`` in ``run`` -> ``OUT/model_error.json``.
    The log must hold this command's protocol (its fingerprint); ``episodes_log`` replays that
    file instead, whatever protocol wrote it (e.g. pushes planned on one model, scored with
    another), for the one model of ``cfg.models``."""
    from nn2mip.control.experiments import load_spectrum
    from nn2mip.envs import make

    env, tag, log_tag = make("push_t"), ("" if use_region else "_noregion"), _log_tag(cfg, use_region)
    loaded = list(load_spectrum(run / "spectrum"))
    entries = {n: m for n, (m, _) in load_models(cfg, run).items()}
    full_n, full = loaded[0][0], loaded[0][1]  # the spectrum's first model: the all-ReLU one
    if episodes_log is not None and len(cfg.models) != 1:
        raise SystemExit(f"--episodes-log replays one log: give one --models count, not {list(cfg.models)}")
    res = {"config": _jsonable(asdict(cfg)), "stuck_px": 1.0, "reference_relus": full_n, "models": {}, "logs": {}}
    for n in cfg.models:
        log = Path(episodes_log) if episodes_log else run / f"episodes_relu{n}_h{cfg.horizon}{log_tag}.json"
        if not log.exists():
            raise SystemExit(f"{log}: no episode log to diagnose; run the comparison (stage 3) first")
        logged = json.loads(log.read_text())
        # the planners replayed are the log's own, so only the rest of the protocol must match
        expected = {**_fingerprint(cfg, n, (), use_region), "planners": (logged.get("meta") or {}).get("planners")}
        differ = _differences(logged.get("meta") or {}, expected)
        if episodes_log is None and differ:
            raise SystemExit(f"{log} holds another protocol's episodes (differs in {', '.join(differ)}): give the "
                             "options that ran it, or --episodes-log to replay it with this model anyway")
        res["logs"][str(n)] = {"path": str(log), "meta": logged.get("meta")}
        res["models"][str(n)] = diagnose(env, entries[n], logged["planners"], reference=full,
                                          others={f"relu{k}": m for k, m, _ in loaded[1:] if k != n})
        say(f"    {n} ReLUs: " + "; ".join(f"{p} error {v['one_step_error_mean']:.1f} px (full model "
                                           f"{v['reference_one_step_error_mean']:.1f}), stuck {v['stuck_fraction']:.0%}, "
                                           f"gain predicted {v['predicted_gain_mean']:.1f} / real {v['gain_mean']:.1f}"
                                           + _ranks_text(v) for p, v in res["models"][str(n)].items()))
    _write(out / f"model_error{tag}.json", res)
    return res


def summarize_levers(paths, out: Path) -> dict:
    """One row per comparison JSON of ``paths`` (runs of this script with different levers):
    its protocol (horizon, budget, region, MPPI settings, model) and, per model, MIP and MPPI
    mean final error with the paired MPPI/MIP ratio and its 95% interval -> ``OUT/levers.json``
    and ``OUT/levers.png`` (the ratios with their intervals; the target ratio is 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.fileio import atomic_path

    rows = []
    for p in map(Path, paths):
        r = json.loads(p.read_text())
        c = r["config"]
        for m, v in r["models"].items():
            fd = v["final_distances"]
            if not {"mip", "mppi"} <= set(fd):
                continue
            pr = paired(fd, "mip", "mppi")
            rows.append({"run": p.parent.name, "relus": int(m), "hidden": c.get("hidden"),
                         "transitions": r.get("data", {}).get("transitions", c.get("transitions")), "horizon": c["horizon"], "time_limit": c["time_limit"],
                         "region_quantile": c.get("region_quantile"), "region_end_radius": c.get("region_end_radius"),
                         "region_max_push": c.get("region_max_push"), "mppi_options": c["planner_options"].get("mppi"),
                         "mip_options": c["planner_options"].get("mip"), "goals": pr["goals"],
                         "mip_mean": float(np.mean(fd["mip"][:pr["goals"]])),
                         "mppi_mean": float(np.mean(fd["mppi"][:pr["goals"]])),
                         "ratio_mppi_over_mip": pr["ratio_mppi_over_mip"], "ratio_ci95": pr["ratio_ci95"],
                         "mip_closer_fraction": pr["mip_closer_fraction"],
                         "frame": c.get("frame", "world"), "adaptive_region": c.get("adaptive_region", False),
                         "region_data": r.get("data", {}).get("region_data", False),
                         "aggregation_rounds": r.get("data", {}).get("aggregation_rounds", 0),
                         "polished": bool(r.get("spectrum", {}).get("polished_from")),
                         "ensemble": 1 + len(r.get("spectrum", {}).get("ensemble") or []),
                         "mip_optimal_fraction": (v.get("mip_steps") or {}).get("optimal_fraction")})
    res = {"machine": _machine(), "target_ratio": 2.0, "rows": rows}
    _write(out / "levers.json", res)
    if rows:
        fig, ax = plt.subplots(figsize=(9, 0.45 * len(rows) + 1.2))
        y = np.arange(len(rows))
        ratio = np.array([r["ratio_mppi_over_mip"] for r in rows])
        ci = np.array([r["ratio_ci95"] for r in rows])
        ax.errorbar(ratio, y, xerr=[ratio - ci[:, 0], ci[:, 1] - ratio], fmt="o", capsize=3)
        ax.axvline(1.0, color="grey", lw=0.8)
        ax.axvline(2.0, color="red", lw=0.8, ls="--", label="target 2x")
        ax.set_yticks(y, [f"{r['run']}: {r['relus']} ReLUs, H={r['horizon']}, "
                          f"{r['time_limit']:g} s, {r['goals']} goals, {r['transitions'] // 1000}k"
                          + (" region data" if r["region_data"] else "") + (f", {r['frame']} frame" if r["frame"] != "world" else "")
                          + (", adaptive" if r["adaptive_region"] else "")
                          + (f", closed-loop data x{r['aggregation_rounds']}" if r["aggregation_rounds"] else "")
                          + (", polished" if r["polished"] else "")
                          + (f", mean of {r['ensemble']} models" if r["ensemble"] > 1 else "") for r in rows], fontsize=7)
        ax.invert_yaxis()  # the first run on top
        ax.set_xlabel("MPPI / MIP final keypoint error (paired, 95% bootstrap interval)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        with atomic_path(out / "levers.png", force=True, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=90, bbox_inches="tight")  # long run labels
        plt.close(fig)
    return res


def _machine() -> dict:
    import os
    import platform

    return {"cpus": os.cpu_count(), "load_average_at_start": list(os.getloadavg()), "python": platform.python_version(),
            "note": "2 CPU cores shared with other jobs (load 2-7); every planner of a model ran interleaved, "
                    "goal by goal, so load hits them alike"}


def paired(final_distances: dict, ref: str = "mip", other: str = "mppi", boot: int = 2000, seed: int = 0) -> dict:
    """Paired (same goals) comparison of final distances: ``other``'s mean over ``ref``'s with
    a 95% bootstrap interval over goals, and the fraction of goals where ``ref`` ends closer."""
    a, b = np.asarray(final_distances[ref], float), np.asarray(final_distances[other], float)
    k = min(len(a), len(b))
    a, b = a[:k], b[:k]
    idx = np.random.default_rng(seed).integers(0, k, (boot, k))
    ratios = b[idx].mean(1) / a[idx].mean(1)
    return {"goals": k, f"ratio_{other}_over_{ref}": float(b.mean() / a.mean()),
            "ratio_ci95": [float(np.quantile(ratios, 0.025)), float(np.quantile(ratios, 0.975))],
            f"{ref}_closer_fraction": float(np.mean(a < b - 1e-6)), "tie_fraction": float(np.mean(np.abs(a - b) <= 1e-6))}


def add_paired(result: dict) -> dict:
    """``result["paired"][relus][planner]``: :func:`paired` of each planner against the MIP."""
    result["paired"] = {m: {p: paired(v["final_distances"], "mip", p) for p in v["final_distances"] if p != "mip"}
                        for m, v in result["models"].items() if "mip" in v["final_distances"]}
    # the pushing targets, measured here: at the best model (lowest MIP final error), MPPI's
    # final error over MIP's >= 2; the MIP's median step seconds and optimal fraction at <= 24 ReLUs
    with_both = {m: v for m, v in result["models"].items() if {"mip", "mppi"} <= set(v["summary"])}
    if with_both:
        best = min(with_both, key=lambda m: with_both[m]["summary"]["mip"]["distance_mean"])
        small = [v["mip_steps"] for m, v in with_both.items() if int(m) <= 24 and v.get("mip_steps")]
        ratio = with_both[best]["ratio_mppi_over_mip"]
        result["targets"] = {
            "best_model_relus": int(best), "ratio_mppi_over_mip_at_best": ratio,
            "ratio_ci95_at_best": result["paired"][best]["mppi"]["ratio_ci95"],
            "two_x_met": bool(ratio >= 2.0),
            "ratio_mppi_over_mip_by_model": {m: v["ratio_mppi_over_mip"] for m, v in with_both.items()},
            "mip_step_seconds_median_le24": {m: v["mip_steps"]["step_seconds_median"] for m, v in with_both.items()
                                             if int(m) <= 24},
            "mip_optimal_fraction_le24": (float(np.average([x["optimal_fraction"] for x in small],
                                                           weights=[x["steps"] for x in small])) if small else None),
            "horizon": result["config"]["horizon"], "time_limit": result["config"]["time_limit"]}
    return result


def _write(path: Path, result: dict) -> None:
    from nn2mip.fileio import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(_jsonable(result), indent=1))


def plot(result: dict, out: Path, name: str = "comparison.png") -> None:
    """Final error per model and planner (bars: means; dots: goals) and, with more than one
    model, final error against the number of ReLUs (Fig. 5) next to it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.fileio import atomic_path

    models = sorted(result["models"], key=int)
    planners = list(result["config"]["planners"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    ax = axes[0]
    width = 0.8 / len(planners)
    for j, p in enumerate(planners):
        pos = np.arange(len(models)) + (j - (len(planners) - 1) / 2) * width
        got = [(x, result["models"][m]["final_distances"][p]) for x, m in zip(pos, models)
               if p in result["models"][m]["final_distances"]]
        if not got:
            continue
        xs, vals = zip(*got)
        ax.bar(xs, [np.mean(v) for v in vals], width, label=p, alpha=0.7)
        ax.scatter(np.repeat(xs, [len(v) for v in vals]), np.concatenate(vals), s=5, color="k", zorder=3)
    ax.set_xticks(np.arange(len(models)), [f"{m} ReLUs" for m in models])
    ax.set_ylabel("final mean keypoint distance (px)")
    c = result["config"]
    region = "push region" if result.get("region") else "no action region"
    ax.set_title(f"Push-T closed loop, H={c['horizon']}, {c['time_limit']:g} s/step, {c['episodes']} goals x "
                 f"{c['steps']} pushes, {region}", fontsize=8)
    ax.legend(fontsize=7)
    ax = axes[1]
    for p in planners:
        xs = [int(m) for m in models if p in result["models"][m]["final_distances"]]
        if xs:
            ys = [np.mean(result["models"][str(x)]["final_distances"][p]) for x in xs]
            se = [np.std(result["models"][str(x)]["final_distances"][p]) /
                  np.sqrt(len(result["models"][str(x)]["final_distances"][p])) for x in xs]
            ax.errorbar(xs, ys, yerr=se, marker="o", capsize=3, label=p)
    ax.set_xlabel("ReLUs in the model")
    ax.set_ylabel("final distance (mean +- s.e.)")
    ax.set_title("final error vs ReLUs (Fig. 5, pushing)", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out / name, force=True, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def plot_openloop(res: dict, out: Path) -> None:
    """Mean cost under the model vs ReLUs per planner (Fig. 4b), and MIP gaps."""
    from nn2mip.control.experiments import plot_vs_relus

    plot_vs_relus(res["rows"], "objective", out / "open_loop.png", "L1 cost under the model (mean)",
                  f"Push-T open loop, H={res['horizon']}, {res['time_limit']:g} s, {res['goals']} problems",
                  force=True)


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


def config_from_args(args) -> Config:
    """The :class:`Config` of parsed command-line ``args`` (defaults, or --quick's, overridden)."""
    cfg = Config.quick() if args.quick else Config()
    if args.models:
        cfg.models = tuple(int(v) for v in args.models.split(","))
    if args.planners:
        cfg.planners = tuple(args.planners.split(","))
    if args.full_models:
        cfg.full_models = tuple(int(v) for v in args.full_models.split(","))
    if args.sweep_planners:
        cfg.sweep_planners = tuple(args.sweep_planners.split(","))
    if args.end_radius is not None:
        cfg.region_end_radius = args.end_radius or None
    for k in ("episodes", "steps", "horizon", "time_limit", "openloop_goals", "transitions", "extend_data",
              "aggregate_from", "aggregate_episodes", "aggregate_branches", "aggregate_noise",
              "epochs_initial", "epochs_per_round", "epochs_polish", "batch_size", "region_quantile", "train_seed"):
        if getattr(args, k) is not None:
            setattr(cfg, k, getattr(args, k))
    if args.frame is not None:
        cfg.frame = args.frame
    if args.ensemble:
        cfg.ensemble = tuple(args.ensemble.split(","))
    if args.solver_process is not None:
        cfg.solver_process = args.solver_process
    cfg.region_data = cfg.region_data or args.region_data
    cfg.adaptive_region = cfg.adaptive_region or args.adaptive_region
    for k in ("hidden", "schedule"):
        if getattr(args, k):
            setattr(cfg, k, tuple(int(v) for v in getattr(args, k).split(",")))
    if args.max_push is not None:
        cfg.region_max_push = args.max_push
    if args.planner_options:
        extra = json.loads(args.planner_options)
        cfg.planner_options = {k: {**cfg.planner_options.get(k, {}), **extra.get(k, {})}
                               for k in {*cfg.planner_options, *extra}}
    if args.warm_time is not None:
        mip_opts = {**cfg.planner_options["mip"], "warm_time": args.warm_time}
        cfg.planner_options = {**cfg.planner_options, "mip": mip_opts}
    return cfg


def parser() -> argparse.ArgumentParser:
    """The command line (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small data, model and episodes (a few minutes)")
    ap.add_argument("--run", default=None, help="working directory (default runs/push_exp[_quick])")
    ap.add_argument("--out", default=None, help="results directory (default results/push[/quick])")
    ap.add_argument("--until", choices=("data", "spectrum", "compare", "openloop"), default="openloop")
    ap.add_argument("--skip-compare", action="store_true", help="go straight to the open loop (stage 4)")
    ap.add_argument("--summarize", nargs="+", default=None, metavar="JSON",
                    help="only tabulate and plot comparison JSONs of earlier runs -> OUT/levers.json, levers.png")
    ap.add_argument("--diagnose", action="store_true", help="only replay the episode logs of RUN with the model's "
                    "one-step predictions (model error, stuck pushes) -> OUT/model_error.json")
    ap.add_argument("--episodes-log", default=None, metavar="JSON", help="with --diagnose: replay this episode "
                    "log (any protocol's) instead of RUN's log of this command's protocol")
    ap.add_argument("--models", default=None, help="comma-separated ReLU counts to compare, e.g. 24,18")
    ap.add_argument("--planners", default=None, help="comma-separated planners, e.g. mip,mppi,cem")
    ap.add_argument("--full-models", default=None, help="ReLU counts on which every planner runs (the others: "
                    "--sweep-planners)")
    ap.add_argument("--sweep-planners", default=None, help="planners on the other models, e.g. mip,mppi")
    ap.add_argument("--openloop-goals", type=int, default=None)
    ap.add_argument("--end-radius", type=float, default=None,
                    help="pushes end within this of the T's centre (default 25; 0: the data's quantile)")
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--time-limit", type=float, default=None)
    ap.add_argument("--force", action="store_true", help="redo the comparison even if its JSON exists")
    # the model (stages 1-2; only used when RUN has no data / spectrum yet)
    ap.add_argument("--transitions", type=int, default=None, help="pushes to train on (default 50000)")
    ap.add_argument("--extend-data", default=None, help="an existing push_t dataset: collect only the missing "
                    "pushes (seed + 1) and train on both")
    ap.add_argument("--region-data", action="store_true",
                    help="with --extend-data: draw the new pushes uniformly from the push region fitted to the "
                    "base data (where the planners act) instead of aiming them through the T")
    ap.add_argument("--aggregate-from", default=None, metavar="SOURCE_RUN",
                    help="DAgger-style data: SOURCE_RUN's data plus closed loops of --planners on its --full-models "
                    "model (fresh goals) and noisy branches from every state they visit; train on it with "
                    "--polish-from SOURCE_RUN/spectrum or a new spectrum")
    ap.add_argument("--aggregate-episodes", type=int, default=None, help="closed-loop episodes (default 80)")
    ap.add_argument("--aggregate-branches", type=int, default=None,
                    help="noisy branch episodes from every visited state (default 4)")
    ap.add_argument("--aggregate-noise", type=float, default=None,
                    help="std of the noise on the planned push's coordinates in a branch (default 10)")
    ap.add_argument("--hidden", default=None, help="hidden widths, e.g. 256,256,256 (default 128,128,128)")
    ap.add_argument("--frame", choices=("world", "object"), default=None,
                    help="model inputs in world coordinates (default) or relative to the T's centre "
                    "(translation invariant; a linear input map, exact in the MIP)")
    ap.add_argument("--schedule", default=None, help="ReLU budgets of the sparsification rounds, e.g. 36,24,18")
    ap.add_argument("--epochs-initial", type=int, default=None)
    ap.add_argument("--epochs-per-round", type=int, default=None)
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--train-seed", type=int, default=None, help="seed of the training stage alone (default: the "
                    "run's seed, 0): another value trains an independent model on RUN's data, e.g. an --ensemble "
                    "member; the goals do not change")
    ap.add_argument("--polish-from", default=None, help="instead of stage 2: train this spectrum's sparse models "
                    "on RUN's data for --polish-epochs more epochs, kinds frozen")
    ap.add_argument("--polish-epochs", type=int, default=20)
    ap.add_argument("--epochs-polish", type=int, default=None,
                    help="epochs each sparse model is trained on with its unit kinds frozen (default 0)")
    # planners and region (stage 3)
    ap.add_argument("--warm-time", type=float, default=None,
                    help="seconds of the MIP's step spent on its MPPI warm start (default 0.2)")
    ap.add_argument("--planner-options", default=None,
                    help='JSON merged into each planner\'s tuned options, e.g. \'{"mppi": {"noise": 0.1}}\'')
    ap.add_argument("--region-quantile", type=float, default=None,
                    help="data quantile the push region is fitted to (default 0.95; smaller: tighter)")
    ap.add_argument("--max-push", type=float, default=None,
                    help="max |end - start| per coordinate of a push (default: the data's quantile)")
    ap.add_argument("--adaptive-region", action="store_true",
                    help="every planner's push region shrinks after a push that gains far less than its model "
                    "predicted (trust-region ratio test) and grows back after good ones")
    ap.add_argument("--ensemble", default=None, metavar="SPECTRUM[,SPECTRUM...]",
                    help="plan on the mean of RUN's model and these spectra's models of the same ReLU count "
                    "(nn2mip.models.ensemble.MeanEnsemble: every planner alike; the MIP gets every member's binaries)")
    ap.add_argument("--solver-process", action=argparse.BooleanOptionalAction, default=None,
                    help="run the MIP planner in a worker process (default on): a CBC crash costs one step (logged, "
                    "the shifted plan applied, a fresh worker) instead of the run; the same MIPs either way, so a run "
                    "resumes with either (not with --adaptive-region, whose region lives in this process)")
    ap.add_argument("--no-region", action="store_true",
                    help="ablation: planners free to push anywhere (writes comparison_noregion.json)")
    return ap


def main(argv=None) -> dict:
    args = parser().parse_args(argv)
    torch.set_num_threads(1)
    cfg = config_from_args(args)
    run = Path(args.run or ("runs/push_exp_quick" if args.quick else "runs/push_exp"))
    out = Path(args.out or ("results/push/quick" if args.quick else "results/push"))
    if args.summarize:
        return summarize_levers(args.summarize, out)
    if args.diagnose:  # reads RUN's spectrum and episode logs only: no data collection here
        return stage_diagnose(cfg, run, out, use_region=not args.no_region, episodes_log=args.episodes_log)
    run.mkdir(parents=True, exist_ok=True)
    ds = stage_data(cfg, run)
    if args.until == "data":
        return {}
    index = (stage_polish(cfg, run, ds, Path(args.polish_from), args.polish_epochs) if args.polish_from
             else stage_spectrum(cfg, run, ds))
    if args.until == "spectrum":
        return index
    result = {}
    if not args.skip_compare:
        result = stage_compare(cfg, run, out, ds, index, args.force, use_region=not args.no_region)
        tag = "_noregion" if args.no_region else ""
        _write(out / f"comparison{tag}.json", add_paired(result))
        plot(result, out, f"comparison{tag}.png")
        say(f"wrote {out / f'comparison{tag}.json'} and {out / f'comparison{tag}.png'}")
    if args.until == "openloop" and not args.no_region:
        res = stage_openloop(cfg, run, out, ds, args.force)
        plot_openloop(res, out)
        say(f"wrote {out / 'open_loop.json'} and {out / 'open_loop.png'}")
        result = {**result, "open_loop": res}
    return result


if __name__ == "__main__":
    main()
