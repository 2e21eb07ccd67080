"""Stage 1 of a pushing run: the push data (random, extended, drawn from the push region, or
aggregated from closed loops) and the push trust region fitted to it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.planners import build_planners, close_planners
from nn2mip.experiments.push.records import say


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
    from nn2mip.control.factory import planner_setup
    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import load_spectrum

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
    planners = build_planners(cfg, cfg.planners, model, planner_setup(meta, env), region)
    bounds = {k: region.describe()[k] for k in ("radius", "max_push", "end_radius")}
    say(f"1/4 closed-loop data: {', '.join(planners)} on {source}'s {n}-ReLU model, {cfg.aggregate_episodes} "
        f"episodes x {cfg.steps} pushes, {cfg.aggregate_branches} branches a state (noise {cfg.aggregate_noise:g}) ...")
    done = base.meta.get("aggregation_rounds", 0)  # each round its own fresh goals
    try:
        obs, actions, agg = closed_loop_data(make("push_t", sample_region=bounds), planners, cfg.aggregate_episodes,
                                             cfg.steps, seed=cfg.seed + done * 100_000,
                                             branches=cfg.aggregate_branches, noise=cfg.aggregate_noise, say=say)
    finally:
        close_planners(planners)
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
