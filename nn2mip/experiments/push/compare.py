"""Stage 3 of a pushing run (Fig. 5): every planner in closed loop on the same goals, each model's
episode log resumed goal by goal when its protocol (its fingerprint) matches.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.data import region_from_data
from nn2mip.experiments.push.planners import build_planners, close_planners, load_models
from nn2mip.experiments.push.records import differences, digest, jsonable, machine, say, write_result


def episode_log_tag(cfg: Config, use_region: bool) -> str:
    """Suffix of RUN's episode logs of a protocol variant (no region, an ensemble): a variant
    never resumes another's log; two ensembles of the same size differ by the digest of their
    member spectra's paths)."""
    ens = f"_ens{1 + len(cfg.ensemble)}-{digest([str(d) for d in cfg.ensemble])[:6]}" if cfg.ensemble else ""
    return ("" if use_region else "_noregion") + ens


def fingerprint(cfg: Config, n: int, names, use_region: bool) -> dict:
    """What an episode log must match to be resumed (same planners, settings, goals, budget)."""
    return jsonable({"relu_count": n, "planners": list(names), "planner_options": cfg.planner_options,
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
            aside = log_path.with_name(f"{log_path.stem}.replaced-{digest(old.get('meta'))[:8]}.json")
            log_path.replace(aside)
            say(f"    {log_path} holds another protocol's episodes (differs in "
                f"{', '.join(differences(old.get('meta') or {}, fingerprint))}): moved to {aside}")
    for k in range(len(payload["planners"][names[0]]["episodes"]), cfg.episodes):
        for n in names:
            ep = run_episode(env, planners[n], steps=cfg.steps, seed=1000 + cfg.seed + k)
            slot = payload["planners"][n]
            slot["episodes"].append(ep)
            slot["summary"] = summarize(slot["episodes"])
        payload["comparison"] = compare(payload["planners"], names[0])
        write_result(log_path, payload)
        say(f"    goal {k + 1}/{cfg.episodes}: " + ", ".join(
            f"{n} {payload['planners'][n]['summary']['distance_mean']:.1f}" for n in names))
    for n in names:
        payload["planners"][n]["summary"] = summarize(payload["planners"][n]["episodes"])
    payload["comparison"] = compare(payload["planners"], names[0])
    return payload


STEP_KEYS = ("t", "seconds", "solve_seconds", "status", "gap", "objective", "best_bound", "model_objective",
             "warm_objective", "binaries", "relu_binaries", "warm_start", "plan_source", "fallback", "error", "distance")


def mip_step_stats(episodes) -> dict:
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

    tag, log_tag = ("" if use_region else "_noregion"), episode_log_tag(cfg, use_region)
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
    result = {"config": jsonable(asdict(cfg)), "region": region.describe() if region else None,
              "machine": machine(),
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
        planners = build_planners(cfg, names, model, planner_setup(meta, env), region)
        t0 = time.perf_counter()
        try:
            cmp = run_model(cfg, env, planners, run / f"episodes_relu{n}_h{cfg.horizon}{log_tag}.json",
                            fingerprint(cfg, n, names, use_region))
        finally:
            close_planners(planners)
        summ = {p: s["summary"] for p, s in cmp["planners"].items()}
        mip_eps = cmp["planners"].get("mip", {}).get("episodes", [])
        result["models"][str(n)] = {
            "planners": list(names), "summary": summ, "comparison": cmp["comparison"],
            "mip_steps": mip_step_stats(mip_eps),
            "ratio_mppi_over_mip": (summ["mppi"]["distance_mean"] / summ["mip"]["distance_mean"]
                                    if {"mip", "mppi"} <= set(summ) else None),
            "seconds": time.perf_counter() - t0,
            "final_distances": {p: [e["metrics"]["distance"] for e in s["episodes"]]
                                for p, s in cmp["planners"].items()}}
        result["rows"] += [{"relus": n, "planner": p, **s} for p, s in summ.items()]
        # per-step logs, compact (no actions/observations), for every planner
        write_result(out / f"steps_relu{n}{tag}.json",
               {"relu_count": n, "keys": list(STEP_KEYS), "planners": {
                   p: [[[r.get(k) for k in STEP_KEYS] for r in e["steps"]] for e in s["episodes"]]
                   for p, s in cmp["planners"].items()}})
        say(f"    {n} ReLUs: " + "; ".join(f"{p} mean {s.get('distance_mean', float('nan')):.1f} "
                                           f"median {s.get('distance_median', float('nan')):.1f}"
                                           for p, s in summ.items()))
        write_result(path, result)  # after every model, so a late crash keeps the finished ones
    return result
