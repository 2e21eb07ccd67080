"""Closed loop on pushing with obstacles (``push_t_obstacles``): exact constraints vs penalties.

Every planner plans on the same sparse push-T model (trained on free random pushes of push-T:
obstacles change the scene, not the physics of free pushes, and a plan must avoid contact, so
contact with obstacles is never modelled) with the same cost, push region, per-step time and
goals. The obstacles enter as one :class:`~nn2mip.control.obstacles.ObstacleConstraint` (the
T's body points, :meth:`~nn2mip.envs.push_t_obstacles.PushTObstaclesEnv.body_point_maps`, kept
``margin`` outside every box): exact rows in the MIP, a depth penalty (``penalty_weight``,
tuned on ``tune_goals`` separate scenes) for MPPI, CEM and GD. The simulator judges all alike:

* ``success``: final mean keypoint distance under the task's threshold **and** no contact
  with an obstacle during the episode (``reached`` drops the second condition);
* ``contacts`` / ``contact_steps``: the pymunk collision handler's counts;
* ``plans_entering``: plans whose own predicted states (under the model) break the constraint:
  a body or push point inside a grown obstacle, or a move beyond ``max_step`` (the MIP's must be
  none);
* paired bootstrap intervals over goals of each planner's success minus MPPI's
  (:func:`nn2mip.experiments.stats.paired_difference`) and of the final-distance ratio.

A planner is named in ``ObstaclesConfig.planners``; a name the planner registry knows
(``nn2mip.registry.planners``, e.g. a plugin) runs with ``make_planner``'s defaults and
``planner_options[name]``, so adding a planner is one entry there.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nn2mip.errors import Nn2mipError

#: a plan "enters" an obstacle when a point goes deeper than this (workspace units, where the T is
#: 120 wide): above the solver's tolerances (integrality 1e-6 times a big-M of a few hundred)
ENTER_TOL = 1e-3


def say(msg: str) -> None:
    print(f"[obstacles] {msg}", flush=True)


@dataclass
class ObstaclesConfig:
    """Settings of the obstacle experiment (see the module doc)."""

    # the model: push-T random pushes, a gated MLP sparsified in rounds (the demo's recipe)
    transitions: int = 20_000
    hidden: tuple = (128, 128)
    rollout: int = 3
    epochs_initial: int = 30
    schedule: tuple = (24, 12)
    epochs_per_round: int = 15
    relus: int = 12  # the spectrum model every planner plans on
    # the task and the loop
    n_obstacles: int = 2
    scene: str = "gate"  # the scene preset of push_t_obstacles (SCENES: gate, narrow_gate, offset_gate, wall)
    gap: tuple | None = None  # the range of the gate's opening (None: the preset's)
    shift: tuple | None = None  # the range of its shift off the start-goal line (None: the preset's)
    distance: tuple | None = None  # the range of the start-goal distance (None: the preset's)
    # how far start and goal poses keep from the boxes (None: the env's 15); above ``margin`` the goal
    # is reachable without a body point entering the grown boxes
    clearance: float | None = None
    first_goal: int = 0  # goals are scenes seed + first_goal + k (a run split over processes, see merge)
    terminal_weight: float = 0.0  # extra weight of the last predicted step in every planner's cost
    goals: int = 40
    steps: int = 15
    max_minutes: float | None = None  # stop after the goal that passes this much wall clock (None: all goals)
    horizon: int = 2
    time_limit: float = 0.5
    # body points this far outside the boxes: the T's 15 half-thickness plus room for the model's
    # error (sparse push-T models err by about 30 a push, README); the gap (190-230) still lets the
    # T through with its bar across (120 + 2 margins) but not turned diagonally
    margin: float = 30.0
    body_points: tuple = (5, 3)  # points along the bar, along the stem (PushTObstaclesEnv.body_point_maps)
    pusher_points: int = 3  # points along each push (start, middle, end) kept pusher_margin outside
    pusher_margin: float = 20.0  # the pusher's radius 10 plus 10
    # per planner, the penalty weight replacing the tuned one: the MIP's rows are hard, its weight only
    # steers its warm-start sampler and the choice between the solver's plan and the warm start
    planner_weights: dict = field(default_factory=lambda: {"mip": 1000.0})
    # the predicted T moves at most the data's quantile of a push's keypoint motion per step (every
    # planner: rows in the MIP, tightening its big-M; a penalty for the others); None: no bound
    max_step_quantile: float | None = 0.99
    penalty_weight: float | None = None  # None: tuned among penalty_weights on tune_goals scenes
    penalty_weights: tuple = (10.0, 100.0, 1000.0)
    tune_goals: int = 2
    tune_planner: str = "mppi"
    region_quantile: float = 0.95
    region_end_radius: float = 25.0  # pushes end near the T's centre (nn2mip.experiments.push.config)
    planners: tuple = ("mip", "mppi", "cem", "gd")
    reference: str = "mppi"  # the sampler the others are compared to
    planner_options: dict = field(default_factory=lambda: {
        "mppi": {"noise": 0.05, "temperature": 0.01, "samples": 1000},
        "cem": {},
        "gd": {"restarts": 32},
        "mip": {"warm_planner": {"name": "mppi", "time_limit": 0.1, "noise": 0.05, "temperature": 0.01,
                                 "samples": 1000}},
        # branch and bound's MPPI warm start takes the tuned MPPI's settings too
        "bab": {"warm_options": {"noise": 0.05, "temperature": 0.01, "samples": 1000}}})
    solver: str = "cbc"
    seed: int = 0
    workers: int = 2
    boot: int = 2000

    @classmethod
    def quick(cls) -> "ObstaclesConfig":
        """A tiny model and a few short episodes (tests, a first look)."""
        return cls(transitions=600, hidden=(16, 16), rollout=2, epochs_initial=3, schedule=(6,), epochs_per_round=2,
                   relus=6, goals=2, steps=2, time_limit=0.3, penalty_weight=10.0, tune_goals=0,
                   planners=("mip", "mppi"), workers=1, boot=200)


# ---- the model --------------------------------------------------------------------------
def train_model(cfg: ObstaclesConfig, folder, progress: bool = False) -> Path:
    """Collect push-T random pushes and train + sparsify a model into ``folder/spectrum``
    (reused when it is there); returns that folder."""
    from nn2mip.data import save_dataset
    from nn2mip.envs.collect import collect
    from nn2mip.models.mlp import DynamicsMLP
    from nn2mip.sparsify import sparsify
    from nn2mip.train import checkpoint_meta, fit_normalization, rollout_loss, split_windows

    folder = Path(folder)
    d = folder / "spectrum"
    if (d / "spectrum.json").exists():
        say(f"model: reusing {d}")
        return d
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    say(f"collecting {cfg.transitions} random push-T pushes ...")
    ds = collect("push_t", transitions=cfg.transitions, seed=cfg.seed, workers=cfg.workers, progress=progress)
    save_dataset(folder / "push_t.npz", ds.obs, ds.actions, ds.meta, force=True)
    say(f"training a gated MLP {list(cfg.hidden)} and sparsifying to {list(cfg.schedule)} ReLUs ...")
    torch.manual_seed(cfg.seed)
    gated = DynamicsMLP(ds.obs_dim, ds.action_dim, hidden=cfg.hidden, history=1, gated=True)
    fit_normalization(gated, ds.split(0.1, seed=cfg.seed)[0])
    train_w, val_w = split_windows(ds, 1, cfg.rollout, seed=cfg.seed)
    spectrum = sparsify(gated, train_w, val_w, schedule=list(cfg.schedule), epochs_initial=cfg.epochs_initial,
                        epochs_per_round=cfg.epochs_per_round, lam_relu=1e-5, lam_id=1e-5, lam_reg=3e-4, lr=1e-3,
                        loss_fn=rollout_loss, batch_size=128, progress=progress, seed=cfg.seed)
    spectrum.save(d, meta={"train_seconds": time.perf_counter() - t0, "transitions": cfg.transitions},
                  meta_fn=lambda m: checkpoint_meta(m, ds, None))
    say(f"spectrum {spectrum.relu_counts}, validation {['%.4g' % e for e in spectrum.val_errors]} "
        f"in {time.perf_counter() - t0:.0f} s")
    return d


def load_model(spectrum_dir, relus: int):
    """``(model, meta, relus)`` of the spectrum's model with ``relus`` ReLUs (else the nearest count)."""
    from nn2mip.experiments.spectra import load_spectrum

    entries = load_spectrum(spectrum_dir)
    n, model, meta = min(entries, key=lambda e: (abs(e[0] - relus), e[0]))
    return model.eval(), meta, n


# ---- planners -----------------------------------------------------------------------------
class ScenePlanner:
    """``inner`` whose :class:`ObstacleConstraint` follows ``env``'s obstacles and whose plans are
    audited under ``model``. :func:`~nn2mip.control.mpc.run_episode` resets the planner right after
    the env, so :meth:`reset` reads the new scene's obstacles; :meth:`plan` records, per plan, the
    deepest body point its own predicted states put inside a grown obstacle, beyond its depth at
    the plan's start (``audit``: 0 when the plan keeps clear under the model, the constraint's
    :meth:`~nn2mip.control.obstacles.ObstacleConstraint.violation`) and the MIP's status and
    obstacle binaries.

    A plan call that fails (e.g. CBC found no plan and no warm start met the constraints) makes
    :func:`~nn2mip.control.mpc.run_episode` carry on with the previous plan shifted by one step
    (this experiment re-plans every step); that plan is executed too, so it is audited as well,
    marked ``fallback`` (depth None when there was no previous plan: the loop then takes a
    random action, which has no prediction to audit)."""

    def __init__(self, inner, env, constraint, model):
        self.__dict__.update(inner=inner, env=env, constraint=constraint, raw_model=model, audit=[],
                             last_plan=None)

    def __getattr__(self, name):
        return getattr(self.__dict__["inner"], name)

    def __setattr__(self, name, value):
        setattr(self.inner, name, value)

    def reset(self) -> None:
        self.constraint.set_polygons(self.env.obstacles)
        self.__dict__["audit"] = []
        self.__dict__["last_plan"] = None
        self.inner.reset()

    def _depth(self, states, actions, plan) -> float:
        from nn2mip.control.rollout import predict

        pred = predict(self.raw_model, states, actions, plan)
        return float(np.max(self.constraint.violation(pred, plan)))

    def plan(self, history, goal):
        from nn2mip.control.base import check_history, shift_plan

        inner = self.inner
        states, actions = check_history(history, inner.state_dim, inner.action_dim, inner.history)
        try:
            plan = inner.plan(history, goal)
        except Exception:
            last = self.__dict__["last_plan"]
            fallback = None if last is None else shift_plan(last, 1)  # what run_episode executes next
            self.__dict__["last_plan"] = fallback
            self._record(None if fallback is None else self._depth(states, actions, fallback), fallback=True)
            raise
        self.__dict__["last_plan"] = np.asarray(plan, float)
        self._record(self._depth(states, actions, plan), fallback=False)
        return plan

    def _record(self, depth, fallback: bool) -> None:
        """One audit entry: the executed plan's depth and the inner planner's step statistics."""
        st = self.inner.last_stats or {}
        self.audit.append({"depth": depth, "fallback": fallback, "status": st.get("status"),
                           "constraint_binaries": st.get("constraint_binaries"), "seconds": st.get("seconds"),
                           "plan_source": "fallback" if fallback else st.get("plan_source"), "gap": st.get("gap"),
                           "solve_seconds": st.get("solve_seconds")})


def push_region(cfg: ObstaclesConfig, env, data_path=None):
    """The planners' push region: fitted to the training pushes (``data_path``), the end within
    ``region_end_radius`` of the T's centre."""
    from nn2mip.control.region import PushRegion
    from nn2mip.data import load_dataset

    ds = load_dataset(data_path)
    C, c0 = env.center_map()
    region = PushRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, ds.action_dim), C, c0,
                            quantile=cfg.region_quantile, workspace=env.workspace, end=True)
    region.end_radius = np.full(2, float(cfg.region_end_radius))
    return region


def build_planner(cfg: ObstaclesConfig, name: str, model, setup, region, constraint, env, weight: float):
    """Planner ``name`` on ``model`` with the obstacles in its cost (rows in the MIP, a penalty of
    ``weight`` per unit of depth elsewhere), wrapped in a :class:`ScenePlanner`."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner

    con = copy.deepcopy(constraint)
    con.weight = float(weight)
    cost = Cost("l1", terminal_weight=cfg.terminal_weight, constraints=(con,))
    opts = dict(cfg.planner_options.get(name, {}))
    if isinstance(opts.get("warm_planner"), dict):  # the MIP's warm-start sampler: same cost, penalty included
        opts["warm_planner"] = {**opts["warm_planner"], "cost": cost}
    inner = make_planner(name, model, setup, horizon=cfg.horizon, time_limit=cfg.time_limit, cost=cost,
                         solver=cfg.solver, seed=cfg.seed, action_region=copy.deepcopy(region), **opts)
    return ScenePlanner(inner, env, con, model)


# ---- episodes -----------------------------------------------------------------------------
def episode_record(env, planner, ep: dict, observations) -> dict:
    """What the experiment keeps of one episode (the simulator's verdict and the plans' audit)."""
    m = ep["metrics"]
    # the planner's own plans; the fallback plans executed after a failed call are counted apart
    audit = [a for a in planner.audit if not a.get("fallback")]
    fallback = [a for a in planner.audit if a.get("fallback")]
    secs = [r["seconds"] for r in ep["steps"] if r.get("replanned") and r.get("seconds") is not None]
    C, c0 = env.center_map()
    out = {"seed": ep["seed"], "planner": ep["planner"], "distance": float(m["distance"]),
           "initial_distance": float(ep["initial_metrics"]["distance"]), "reached": bool(m["success"]),
           "contacts": int(env.collisions["contacts"]), "contact_steps": int(env.collisions["steps"]),
           "t_contacts": int(env.collisions["t_contacts"]), "pusher_contacts": int(env.collisions["pusher_contacts"]),
           "steps": len(ep["steps"]), "plans": len(audit),
           "plans_entering": int(sum(a["depth"] > ENTER_TOL for a in audit)),
           "max_plan_depth": float(max([a["depth"] for a in audit], default=0.0)),
           "step_seconds_median": float(np.median(secs)) if secs else None,
           "fallbacks": int(ep["fallbacks"]), "errors": int(ep["errors"]),
           "fallback_plans": len(fallback),
           "fallback_plans_entering": int(sum(a["depth"] is not None and a["depth"] > ENTER_TOL for a in fallback)),
           "fallback_plans_unaudited": int(sum(a["depth"] is None for a in fallback)),
           "error_kinds": sorted({r["error"].split(":")[0] for r in ep["steps"] if r.get("error")}),
           "start_obs": np.asarray(observations[0], float).round(2).tolist(),
           "centres": (np.asarray(observations, float) @ C.T + c0).round(2).tolist()}
    out["success"] = bool(out["reached"] and out["contacts"] == 0)
    status = [a["status"] for a in audit if a["status"] is not None]
    if any(a.get("constraint_binaries") is not None for a in audit):
        out["optimal_fraction"] = float(np.mean([s == "optimal" for s in status])) if status else None
        out["constraint_binaries_median"] = float(np.median([a["constraint_binaries"] for a in audit
                                                             if a["constraint_binaries"] is not None]))
        # per-step solve statistics: how often the solver's own plan was taken over the warm start,
        # whether it had an incumbent at all, and its gap at the time limit
        out["solver_plans"] = int(sum(a.get("plan_source") == "solver" for a in audit))
        out["statuses"] = {k: int(sum(x == k for x in status)) for k in sorted(set(status))}
        gaps = [a["gap"] for a in audit if a.get("gap") is not None]
        out["gaps"] = [float(g) for g in gaps]
        out["solve_seconds"] = [float(a["solve_seconds"]) for a in audit if a.get("solve_seconds") is not None]
    return out


def run_goal(env, planner, cfg: ObstaclesConfig, seed: int) -> dict:
    from nn2mip.control.mpc import run_episode

    obs = []
    ep = run_episode(env, planner, steps=cfg.steps, seed=seed, observations=obs)
    return episode_record(env, planner, ep, obs)


def tune_penalty(cfg: ObstaclesConfig, model, setup, region, constraint, env) -> dict:
    """The penalty weight of ``cfg.penalty_weights`` with which ``cfg.tune_planner`` does best on
    ``cfg.tune_goals`` scenes of their own (seeds 10000+): most successes, then the lowest mean
    final distance."""
    rows = []
    for w in cfg.penalty_weights:
        p = build_planner(cfg, cfg.tune_planner, model, setup, region, constraint, env, w)
        recs = [run_goal(env, p, cfg, 10_000 + k) for k in range(cfg.tune_goals)]
        rows.append({"weight": w, "successes": int(sum(r["success"] for r in recs)),
                     "contacts": int(sum(r["contacts"] for r in recs)),
                     "distance_mean": float(np.mean([r["distance"] for r in recs]))})
        say(f"  penalty weight {w:g}: {rows[-1]}")
    best = max(rows, key=lambda r: (r["successes"], -r["distance_mean"]))
    return {"planner": cfg.tune_planner, "goals": cfg.tune_goals, "rows": rows, "chosen": best["weight"]}


def summarize(records: list[dict], names, reference: str, boot: int, seed: int = 0) -> dict:
    """Per planner: success / reached rates with bootstrap intervals, contacts, final distance; paired
    against ``reference``: success difference and final-distance ratio intervals."""
    from nn2mip.experiments.stats import paired, paired_difference

    by = {n: [r for r in records if r["planner"] == n] for n in names}
    k = min(len(v) for v in by.values())
    rng = np.random.default_rng(seed)
    out = {"goals": k, "planners": {}, "paired": {}}
    for n in names:
        rs = by[n][:k]
        if not rs:
            continue
        succ = np.array([r["success"] for r in rs], float)
        means = succ[rng.integers(0, len(succ), (boot, len(succ)))].mean(1)
        secs = [r["step_seconds_median"] for r in rs if r["step_seconds_median"] is not None]
        out["planners"][n] = {
            "success_rate": float(succ.mean()),
            "success_ci95": [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))],
            "reached_rate": float(np.mean([r["reached"] for r in rs])),
            "episodes_with_contact": int(sum(r["contacts"] > 0 for r in rs)),
            "contacts": int(sum(r["contacts"] for r in rs)),
            "contact_steps": int(sum(r["contact_steps"] for r in rs)),
            "plans": int(sum(r["plans"] for r in rs)), "plans_entering": int(sum(r["plans_entering"] for r in rs)),
            "max_plan_depth": float(max(r["max_plan_depth"] for r in rs)),
            "distance_mean": float(np.mean([r["distance"] for r in rs])),
            "distance_median": float(np.median([r["distance"] for r in rs])),
            "step_seconds_median": float(np.median(secs)) if secs else None,
            "fallbacks": int(sum(r["fallbacks"] for r in rs)), "errors": int(sum(r["errors"] for r in rs)),
            # None where a record predates the fallback audit (unknown, not zero)
            "fallback_plans_entering": (int(sum(r["fallback_plans_entering"] for r in rs))
                                        if all("fallback_plans_entering" in r for r in rs) else None),
            "fallback_plans_unaudited": (int(sum(r["fallback_plans_unaudited"] for r in rs))
                                         if all("fallback_plans_unaudited" in r for r in rs) else None)}
        if any("optimal_fraction" in r for r in rs):
            out["planners"][n]["optimal_fraction"] = float(np.mean([r.get("optimal_fraction") or 0.0 for r in rs]))
        if any("statuses" in r for r in rs):  # the MIP's per-step solve statistics over all its plans
            st = {}
            for r in rs:
                for k_, v in r["statuses"].items():
                    st[k_] = st.get(k_, 0) + v
            gaps = [g for r in rs for g in r.get("gaps", [])]  # absent from slim records
            solve = [x for r in rs for x in r.get("solve_seconds", [])]
            out["planners"][n]["solve"] = {
                "statuses": st, "solver_plan_fraction": float(sum(r["solver_plans"] for r in rs) / max(
                    sum(r["plans"] for r in rs), 1)),
                "gap_median": float(np.median(gaps)) if gaps else None,
                "gap_quartiles": [float(np.quantile(gaps, q)) for q in (0.25, 0.75)] if gaps else None,
                "solve_seconds_median": float(np.median(solve)) if solve else None,
                "constraint_binaries_median": float(np.median([r["constraint_binaries_median"] for r in rs]))}
    if reference in out["planners"]:
        ref = [r["success"] for r in by[reference][:k]]
        for n in names:
            if n == reference or n not in out["planners"]:
                continue
            own = [r["success"] for r in by[n][:k]]
            out["paired"][n] = {
                "success_minus_" + reference: paired_difference(own, ref, boot=boot, seed=seed),
                "contact_free_minus_" + reference: paired_difference(
                    [r["contacts"] == 0 for r in by[n][:k]], [r["contacts"] == 0 for r in by[reference][:k]],
                    boot=boot, seed=seed),
                "distance": paired({n: [r["distance"] for r in by[n][:k]],
                                    reference: [r["distance"] for r in by[reference][:k]]}, ref=n, other=reference,
                                   boot=boot, seed=seed)}
    return out


def targets(summary: dict, exact=("mip", "bab"), reference: str = "mppi") -> dict:
    """The closed-loop target: the best exact planner succeeds at least twice as often as
    ``reference``, none of its plans enters an obstacle under the model, and the paired interval
    of the success difference excludes 0."""
    pl = summary["planners"]
    cands = [n for n in exact if n in pl]
    if not cands or reference not in pl:
        return {"evaluated": False}
    best = max(cands, key=lambda n: pl[n]["success_rate"])
    ref = pl[reference]["success_rate"]
    diff = summary["paired"].get(best, {}).get("success_minus_" + reference, {})
    ratio = pl[best]["success_rate"] / ref if ref > 0 else (float("inf") if pl[best]["success_rate"] > 0 else None)
    two_x = bool(pl[best]["success_rate"] >= 2 * ref and pl[best]["success_rate"] > 0)
    # every executed plan counts: the planner's own and the fallbacks after a failed call (unknown
    # for records without the fallback audit, or with a random fallback action: not clear)
    clear = (pl[best]["plans_entering"] == 0 and pl[best].get("fallback_plans_entering") == 0
             and pl[best].get("fallback_plans_unaudited") == 0)
    excl = bool(diff.get("excludes_zero")) and diff.get("difference", 0) > 0
    return {"evaluated": True, "best_exact": best, "success_ratio_to_" + reference: ratio, "two_x": two_x,
            "no_plan_enters": clear, "difference_ci_excludes_zero": excl, "met": bool(two_x and clear and excl)}


# ---- the run --------------------------------------------------------------------------------
def scene_env(cfg: ObstaclesConfig):
    """The ``push_t_obstacles`` env of ``cfg``: its scene preset; ``gap``, ``shift``, ``distance`` and
    ``clearance`` where set."""
    from nn2mip.envs import make

    return make("push_t_obstacles", n_obstacles=cfg.n_obstacles, scene=cfg.scene,
                **{k: tuple(getattr(cfg, k)) for k in ("gap", "shift", "distance") if getattr(cfg, k) is not None},
                **({} if cfg.clearance is None else {"clearance": float(cfg.clearance)}))


def result_name(cfg: ObstaclesConfig) -> str:
    """The results' file stem: ``closed_loop`` for the default gate scenes, ``closed_loop_<scene>`` else."""
    return "closed_loop" if cfg.scene == "gate" else f"closed_loop_{cfg.scene}"


def run(cfg: ObstaclesConfig, out, model_dir=None, progress: bool = False, name: str | None = None) -> dict:
    """Train (or reuse ``model_dir``'s) model, tune the penalty, run ``cfg.goals`` goals with every
    planner of ``cfg.planners`` interleaved goal by goal, and write ``out/<name>.json`` (after
    every goal) and ``out/<name>.png`` (``name``: :func:`result_name`). Returns the JSON payload."""
    from nn2mip.control.factory import planner_setup
    from nn2mip.control.obstacles import ObstacleConstraint
    from nn2mip.experiments.demo.common import write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    model_dir = Path(model_dir) if model_dir is not None else out / "model"
    spectrum_dir = train_model(cfg, model_dir, progress=progress)
    model, meta, relus = load_model(spectrum_dir, cfg.relus)
    name = name or result_name(cfg)
    env = scene_env(cfg)
    env.reset(seed=cfg.seed)
    setup = planner_setup(meta, env)
    region = push_region(cfg, env, model_dir / "push_t.npz")
    max_step = None
    if cfg.max_step_quantile is not None:
        from nn2mip.data import load_dataset
        ds = load_dataset(model_dir / "push_t.npz")
        max_step = np.quantile(np.abs(np.diff(ds.obs, axis=1)).reshape(-1, ds.obs_dim), cfg.max_step_quantile, axis=0)
    constraint = ObstacleConstraint(env.obstacles, env.body_point_maps(*cfg.body_points), margin=cfg.margin,
                                    max_step=max_step,
                                    action_points=env.pusher_point_maps(cfg.pusher_points) if cfg.pusher_points else None,
                                    action_margin=cfg.pusher_margin)
    tuning = None
    weight = cfg.penalty_weight
    if weight is None:
        say(f"tuning the penalty weight of {cfg.tune_planner} on {cfg.tune_goals} scenes ...")
        tuning = tune_penalty(cfg, model, setup, region, constraint, env)
        weight = tuning["chosen"]
    planners = {n: build_planner(cfg, n, model, setup, region, constraint, env, cfg.planner_weights.get(n, weight))
                for n in cfg.planners}
    payload = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
               "model": {"relus": relus, "spectrum": str(spectrum_dir),
                         "data": "push-T random pushes (no obstacles): free pushes have the same physics"},
               "penalty_weight": weight, "tuning": tuning, "region": region.describe(),
               "planner_weights": {n: cfg.planner_weights.get(n, weight) for n in cfg.planners},
               "constraint": {k: v for k, v in constraint.describe().items() if k not in ("polygons", "weight")},
               "machine": {"cpus": _cpus(), "note": "2 CPU cores shared with other jobs; planners interleaved goal "
                                                    "by goal so load hits them alike"},
               "scenes": [], "records": [], "summary": {}, "targets": {}}
    names = list(cfg.planners)
    say(f"{cfg.goals} goals x {names}, {cfg.steps} pushes, H={cfg.horizon}, {cfg.time_limit:g} s per step, "
        f"{relus}-ReLU model, penalty weight {weight:g}")
    t_loop = time.perf_counter()
    for k in range(cfg.goals):
        seed = cfg.seed + cfg.first_goal + k
        for n in names:
            payload["records"].append(run_goal(env, planners[n], cfg, seed))
            if n == names[0]:
                payload["scenes"].append({"seed": seed, "obstacles": [o.tolist() for o in env.obstacles],
                                          "goal": env.goal.tolist(), "start": payload["records"][-1]["centres"][0]})
        payload["summary"] = summarize(payload["records"], names, cfg.reference, cfg.boot, cfg.seed)
        payload["targets"] = targets(payload["summary"], reference=cfg.reference)
        payload["seconds"] = time.perf_counter() - t_start
        write_json(out / f"{name}.json", payload)
        say(f"  goal {k + 1}/{cfg.goals}: " + ", ".join(
            f"{n} {'ok' if r['success'] else ('hit' if r['contacts'] else 'miss')} {r['distance']:.0f}"
            for n, r in zip(names, payload["records"][-len(names):])))
        plot(payload, out / f"{name}.png")  # every goal: an interrupted run keeps its figure
        if cfg.max_minutes is not None and time.perf_counter() - t_loop > 60 * cfg.max_minutes and k + 1 < cfg.goals:
            payload["stopped_early"] = f"after {k + 1} of {cfg.goals} goals: max_minutes={cfg.max_minutes:g} passed"
            write_json(out / f"{name}.json", payload)
            say(payload["stopped_early"])
            break
    return payload


class MergeError(Nn2mipError, ValueError):
    """Result files that are not parts of one split run."""


#: per-record lists that :func:`merge` drops with ``slim=True`` (the trajectories and per-step lists)
BULKY = ("centres", "start_obs", "gaps", "solve_seconds")


def merge(paths, out, name: str, slim: bool = False) -> dict:
    """One payload from runs of the same configuration over disjoint goals (``first_goal``), e.g. the
    halves of a run split over two processes: records and scenes concatenated in seed order, the
    summary and the target recomputed; written to ``out/<name>.json`` and ``.png``. ``slim``: the
    JSON keeps each record's scalars (enough to recompute every interval) but not its
    trajectory and per-step lists (:data:`BULKY`), nor the scenes' polygons, only the plotted
    scene's (the figure is drawn from the full payload)."""
    from nn2mip.experiments.demo.common import write_json

    parts = [json.loads(Path(p).read_text()) for p in paths]
    base = parts[0]
    for p in parts[1:]:
        a = {k: v for k, v in p["config"].items() if k not in ("first_goal", "goals", "max_minutes")}
        b = {k: v for k, v in base["config"].items() if k not in ("first_goal", "goals", "max_minutes")}
        if a != b or p["penalty_weight"] != base["penalty_weight"]:
            raise MergeError(f"merge: {paths[0]} and another part differ in their configuration; merge only "
                             "parts of one run")
    seeds = [s["seed"] for p in parts for s in p["scenes"]]
    if len(set(seeds)) != len(seeds):
        raise MergeError("merge: the parts share goals (give each part its own first_goal)")
    names = list(base["config"]["planners"])
    payload = dict(base)
    payload["records"] = sorted((r for p in parts for r in p["records"]),
                                key=lambda r: (r["seed"], names.index(r["planner"])))
    payload["scenes"] = sorted((s for p in parts for s in p["scenes"]), key=lambda s: s["seed"])
    payload["parts"] = [{"path": str(pth), "first_goal": p["config"]["first_goal"], "goals": len(p["scenes"]),
                         "seconds": p.get("seconds")} for pth, p in zip(paths, parts)]
    payload["config"] = {**base["config"], "first_goal": min(p["config"]["first_goal"] for p in parts),
                         "goals": len(payload["scenes"])}
    payload["summary"] = summarize(payload["records"], names, base["config"]["reference"], base["config"]["boot"],
                                   base["config"]["seed"])
    payload["targets"] = targets(payload["summary"], reference=base["config"]["reference"])
    out = Path(out)
    picked = plot(payload, out / f"{name}.png")
    if slim:
        payload = {**payload, "slim": f"per-record {', '.join(BULKY)} and the polygons of scenes other than "
                                      f"the plotted one ({picked}) left out",
                   "records": [{k: v for k, v in r.items() if k not in BULKY} for r in payload["records"]],
                   "scenes": [s if s["seed"] == picked else {"seed": s["seed"]} for s in payload["scenes"]]}
    write_json(out / f"{name}.json", payload)
    return payload


def _cpus() -> int:
    import os
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def plot(payload: dict, path) -> int:
    """Success rates with their 95% intervals (hatched: reached, contact or not), and one scene's
    trajectories of the T's centre with the obstacles, start and goal; returns that scene's seed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.envs.push_t_obstacles import PushTObstaclesEnv
    from nn2mip.fileio import atomic_path

    summ = payload["summary"]["planners"]
    names = list(summ)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2))
    x = np.arange(len(names))
    rates = [summ[n]["success_rate"] for n in names]
    lo = [summ[n]["success_rate"] - summ[n]["success_ci95"][0] for n in names]
    hi = [summ[n]["success_ci95"][1] - summ[n]["success_rate"] for n in names]
    ax.bar(x - 0.2, rates, 0.4, yerr=[lo, hi], capsize=4, label="success (reached, no contact)")
    ax.bar(x + 0.2, [summ[n]["reached_rate"] for n in names], 0.4, hatch="//", alpha=0.5, label="reached")
    for i, n in enumerate(names):
        fb = summ[n].get("fallback_plans_entering")
        fb = f"\n+{fb} fallback plans enter" if fb else ""  # the shifted plans after failed calls
        ax.text(i, max(summ[n]["success_ci95"][1], summ[n]["reached_rate"]) + 0.03,
                f"{summ[n]['episodes_with_contact']} with contact\n{summ[n]['plans_entering']} plans enter{fb}",
                ha="center", fontsize=8)
    ax.set_xticks(x)
    ax.set_xticklabels(names)
    ax.set_ylim(0, 1.15)
    ax.set_ylabel(f"fraction of {payload['summary']['goals']} goals")
    ax.set_title(f"push-T with obstacles ({payload['config'].get('scene', 'gate')}), "
                 f"{payload['config']['time_limit']:g} s/step, H={payload['config']['horizon']}")
    ax.legend(fontsize=8, loc="upper left")
    # the trajectory picture: the first scene where the exact planner succeeded and the reference did not
    recs = payload["records"]
    ref = payload["config"]["reference"]
    by_seed = {}
    for r in recs:
        by_seed.setdefault(r["seed"], {})[r["planner"]] = r
    pick = next((s for s, rs in by_seed.items() if rs.get("mip", {}).get("success") and not rs.get(ref, {}).get("success")),
                next(iter(by_seed)))
    scene = next(s for s in payload["scenes"] if s["seed"] == pick)
    env = PushTObstaclesEnv()
    for o in scene["obstacles"]:
        bx.fill(*np.asarray(o).T, color="0.35")
    goal_pose = env.pose_of_keypoints(np.asarray(scene["goal"]))
    for poly in env._t_polygons(goal_pose):
        bx.fill(*poly.T, color="tab:green", alpha=0.3)
    for n, r in by_seed[pick].items():
        c = np.asarray(r["centres"])
        bx.plot(c[:, 0], c[:, 1], "o-", ms=3, label=f"{n}: {'success' if r['success'] else 'fail'}, "
                                                    f"{r['contacts']} contacts, final {r['distance']:.0f}")
    bx.plot(*np.asarray(by_seed[pick][names[0]]["centres"][0]), "k*", ms=10, label="start")
    bx.set_xlim(0, env.workspace)
    bx.set_ylim(0, env.workspace)
    bx.set_aspect("equal")
    bx.set_title(f"scene seed {pick}: the T's centre per push (goal in green)")
    bx.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    with atomic_path(path, force=True, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return int(pick)


def main(argv=None) -> int:
    """``examples/push_obstacles.py``: the closed loop on push_t_obstacles (``--help``)."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-o", "--out", default="results/push_obstacles", help="folder for closed_loop.json/.png")
    ap.add_argument("--model-dir", default="runs/push_obstacles/model",
                    help="folder with (or for) the trained model and its data (reused when there)")
    ap.add_argument("--goals", type=int, help="goals per planner (default 40)")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--time-limit", type=float, help="seconds per step, every planner")
    ap.add_argument("--horizon", type=int)
    ap.add_argument("--planners", help="comma-separated, e.g. mip,mppi,cem,gd")
    ap.add_argument("--penalty-weight", type=float, help="skip tuning, use this weight")
    ap.add_argument("--relus", type=int)
    ap.add_argument("--max-minutes", type=float, help="stop after the goal that passes this much wall clock")
    ap.add_argument("--tune-goals", type=int, help="scenes the penalty weight is tuned on")
    ap.add_argument("--quick", action="store_true", help="a tiny model and 2 short goals")
    ap.add_argument("--scene", help="scene preset of push_t_obstacles: gate (default), narrow_gate, offset_gate, wall")
    ap.add_argument("--first-goal", type=int, help="start at this goal (scene seed offset), for a split run")
    ap.add_argument("--terminal-weight", type=float, help="extra cost weight of the last predicted step")
    ap.add_argument("--gap", type=lambda v: tuple(float(x) for x in v.split(",")),
                    help="the opening's range LO,HI (default: the scene preset's)")
    ap.add_argument("--shift", type=lambda v: tuple(float(x) for x in v.split(",")),
                    help="the range LO,HI of the opening's shift off the start-goal line (default: the preset's)")
    ap.add_argument("--distance", type=lambda v: tuple(float(x) for x in v.split(",")),
                    help="the range LO,HI of the start-goal distance (default: the preset's)")
    ap.add_argument("--clearance", type=float, help="how far start and goal keep from the obstacles")
    ap.add_argument("--margin", type=float, help="how far the T's body points stay outside the obstacles")
    ap.add_argument("--formulation", help="the MIP's ReLU formulation (bigm, sos1, ideal, partition)")
    ap.add_argument("--mip-warm-time", type=float, help="seconds of the MIP's MPPI warm start, within its step")
    ap.add_argument("--name", help="file stem of the results (default closed_loop[_<scene>])")
    ap.add_argument("--merge", nargs="+", metavar="JSON",
                    help="only merge these parts of one split run into OUT/NAME.json/.png")
    ap.add_argument("--slim", action="store_true", help="with --merge: leave the trajectories out of the JSON")
    a = ap.parse_args(argv)
    if a.merge:
        res = merge(a.merge, a.out, a.name or Path(a.merge[0]).stem.split(".")[0], slim=a.slim)
        print(json.dumps({"summary": res["summary"], "targets": res["targets"]}, indent=1))
        return 0
    cfg = ObstaclesConfig.quick() if a.quick else ObstaclesConfig()
    for k in ("goals", "steps", "time_limit", "horizon", "penalty_weight", "relus", "max_minutes", "tune_goals",
              "scene", "first_goal", "terminal_weight", "margin", "gap", "shift", "clearance", "distance"):
        if getattr(a, k) is not None:
            setattr(cfg, k, getattr(a, k))
    mip_opts = cfg.planner_options.setdefault("mip", {})
    if a.formulation:
        mip_opts["formulation"] = a.formulation
    if a.mip_warm_time is not None:
        mip_opts["warm_planner"] = {**mip_opts.get("warm_planner", {}), "time_limit": a.mip_warm_time}
    if a.planners:
        cfg.planners = tuple(p.strip() for p in a.planners.split(",") if p.strip())
    torch.set_num_threads(1)  # small models: one thread (nn2mip.experiments.demo.common.small_model_threads)
    res = run(cfg, a.out, model_dir=a.model_dir, name=a.name)
    print(json.dumps({"summary": res["summary"], "targets": res["targets"]}, indent=1))
    return 0
