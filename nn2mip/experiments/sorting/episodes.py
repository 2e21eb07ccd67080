"""Sorting episodes: compact logs and per-variation summaries."""

from __future__ import annotations

import numpy as np


def round_floats(x, digits: int = 3):
    """Floats rounded (workspace units and seconds need no more): keeps the results file small."""
    if isinstance(x, float):
        return round(x, digits)
    if isinstance(x, dict):
        return {k: round_floats(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [round_floats(v, digits) for v in x]
    return x


def compact_episode(ep: dict) -> dict:
    """What the results keep of an episode log (the full logs would be megabytes)."""
    keep = ("t", "seconds", "status", "gap", "plan_source", "warm_start", "warm_objective", "binaries",
            "model_objective", "action", "l1_before", "l1_model", "l1_real",
            "distance", "fallback", "error")
    return round_floats({"seed": ep["seed"], "initial": ep["initial_metrics"], "final": ep["metrics"],
                   "fallbacks": ep["fallbacks"], "errors": ep["errors"], "seconds": ep["seconds"],
                   "steps": [{k: r.get(k) for k in keep if r.get(k) is not None} for r in ep["steps"]]})


def summarize(eps: list[dict]) -> dict:
    secs = [s["seconds"] for e in eps for s in e["steps"] if "seconds" in s]
    src = [s.get("plan_source") for e in eps for s in e["steps"] if s.get("plan_source")]
    status = [s.get("status") for e in eps for s in e["steps"] if s.get("status")]
    bins = [s["binaries"] for e in eps for s in e["steps"] if s.get("binaries") is not None]
    chk = np.array([[s["l1_before"], s["l1_model"], s["l1_real"]] for e in eps for s in e["steps"]
                    if s.get("l1_real") is not None]).reshape(-1, 3)
    return {"episodes": len(eps), "success_rate": float(np.mean([bool(e["final"]["success"]) for e in eps])),
            "final_distance_mean": float(np.mean([e["final"]["distance"] for e in eps])),
            "final_distance_median": float(np.median([e["final"]["distance"] for e in eps])),
            "final_distance_sem": float(np.std([e["final"]["distance"] for e in eps], ddof=1) / np.sqrt(len(eps)))
            if len(eps) > 1 else None,
            "initial_distance_mean": float(np.mean([e["initial"]["distance"] for e in eps])),
            "objects_inside_mean": float(np.mean([e["final"]["n_inside"] for e in eps])),
            "step_seconds_median": float(np.median(secs)) if secs else None,
            "step_seconds_p90": float(np.percentile(secs, 90)) if secs else None,
            "solver_plan_fraction": float(np.mean([s == "solver" for s in src])) if src else None,
            "optimal_fraction": float(np.mean([s == "optimal" for s in status])) if status else None,
            "binaries_median": float(np.median(bins)) if bins else None,
            "fallbacks": int(sum(e["fallbacks"] for e in eps)), "errors": int(sum(e["errors"] for e in eps)),
            # planner workers that died (a CBC crash, a hang killed), --solver-process episodes only
            **({"worker_deaths": int(sum(e["solver_process"]["worker_deaths"] for e in eps if "solver_process" in e))}
               if any("solver_process" in e for e in eps) else {}),
            # per push (episodes run with the model check): L1 gain the model predicted, the gain
            # in the simulator, and the model's optimism (real - predicted cost after the push)
            **({"checked_steps": len(chk), "model_gain_mean": float(np.mean(chk[:, 0] - chk[:, 1])),
                "real_gain_mean": float(np.mean(chk[:, 0] - chk[:, 2])),
                "optimism_mean": float(np.mean(chk[:, 2] - chk[:, 1])),
                "optimism_median": float(np.median(chk[:, 2] - chk[:, 1]))} if len(chk) else {})}
