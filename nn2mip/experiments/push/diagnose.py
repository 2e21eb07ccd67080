"""Why a better plan under the model need not end closer: the episode logs replayed with each
model's one-step predictions (``--diagnose``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from nn2mip.experiments.push.compare import episode_log_tag, fingerprint
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.planners import load_models
from nn2mip.experiments.push.records import differences, jsonable, say, write_result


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
                             "disagreement": disagreement([other_preds[k] for k in members]),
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
                     "spearman_reference_gap_vs_error": spearman(col["reference_gap"], col["error"]),
                     "member_disagreement_mean": (float(col["disagreement"].mean())
                                                  if np.isfinite(col["disagreement"]).all() else None),
                     "spearman_disagreement_vs_error": spearman(col["disagreement"], col["error"]),
                     "other_one_step_error_means": {label: float(np.mean(v)) for label, v in other_errors.items()}}
    return out


def ranks_text(v: dict) -> str:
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


def disagreement(member_preds) -> float:
    """Mean keypoint distance of each ensemble member's one-step prediction from their mean
    (NaN without members)."""
    if not member_preds:
        return float("nan")
    preds = np.stack(member_preds)
    return float(np.linalg.norm((preds - preds.mean(0)).reshape(len(preds), -1, 2), axis=-1).mean())


def spearman(x, y) -> float | None:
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
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import load_spectrum

    env, tag, log_tag = make("push_t"), ("" if use_region else "_noregion"), episode_log_tag(cfg, use_region)
    loaded = list(load_spectrum(run / "spectrum"))
    entries = {n: m for n, (m, _) in load_models(cfg, run).items()}
    full_n, full = loaded[0][0], loaded[0][1]  # the spectrum's first model: the all-ReLU one
    if episodes_log is not None and len(cfg.models) != 1:
        raise SystemExit(f"--episodes-log replays one log: give one --models count, not {list(cfg.models)}")
    res = {"config": jsonable(asdict(cfg)), "stuck_px": 1.0, "reference_relus": full_n, "models": {}, "logs": {}}
    for n in cfg.models:
        log = Path(episodes_log) if episodes_log else run / f"episodes_relu{n}_h{cfg.horizon}{log_tag}.json"
        if not log.exists():
            raise SystemExit(f"{log}: no episode log to diagnose; run the comparison (stage 3) first")
        logged = json.loads(log.read_text())
        # the planners replayed are the log's own, so only the rest of the protocol must match
        expected = {**fingerprint(cfg, n, (), use_region), "planners": (logged.get("meta") or {}).get("planners")}
        differ = differences(logged.get("meta") or {}, expected)
        if episodes_log is None and differ:
            raise SystemExit(f"{log} holds another protocol's episodes (differs in {', '.join(differ)}): give the "
                             "options that ran it, or --episodes-log to replay it with this model anyway")
        res["logs"][str(n)] = {"path": str(log), "meta": logged.get("meta")}
        res["models"][str(n)] = diagnose(env, entries[n], logged["planners"], reference=full,
                                          others={f"relu{k}": m for k, m, _ in loaded[1:] if k != n})
        say(f"    {n} ReLUs: " + "; ".join(f"{p} error {v['one_step_error_mean']:.1f} px (full model "
                                           f"{v['reference_one_step_error_mean']:.1f}), stuck {v['stuck_fraction']:.0%}, "
                                           f"gain predicted {v['predicted_gain_mean']:.1f} / real {v['gain_mean']:.1f}"
                                           + ranks_text(v) for p, v in res["models"][str(n)].items()))
    write_result(out / f"model_error{tag}.json", res)
    return res
