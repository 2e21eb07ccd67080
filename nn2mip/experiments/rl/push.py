"""Pushing: PPO and SAC on exactly the goals of the MIP-MPC closed-loop comparison.

``examples/rl_baselines.py`` evaluates its policies on the seeds of ``closed_loop.py``, not on
the 20 goals of ``examples/push_experiment.py``'s closed loop (Fig. 5), so its distances and the
MIP/MPPI ones were measured on different goals and starts. This script runs the saved SB3
policies (deterministic actions) on push_experiment's episodes -- the same ``Config`` seed and
episode count, the same episode seeds (``1000 + seed + k``, hence the same start states and
goals, which it checks against the recorded logs), the same 10 pushes with early stop on
success -- and pairs their final keypoint distances with the MIP / MPPI / CEM / GD ones that
push_experiment recorded for those goals (``RUN/episodes_relu*_h*.json``): per model and
planner, the RL policy's mean final distance over the planner's, with a bootstrap 95%
interval over goals (push_experiment's ``paired``). A policy trained with another episode
length than ``Config.steps`` is also reported at its own length.

Budgets: the model-based pipeline learned from 50k random pushes (``runs/push_exp/push_t.npz``);
PPO and SAC were trained for 50k environment interactions (``rl_baselines.py``).

    python examples/push_vs_rl.py                 # results/rl/push_same_goals.{json,png}
    python examples/push_vs_rl.py --quick --ppo P.zip --algos ppo --run RUN --out OUT   # smoke test, 2 goals
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from nn2mip.experiments.push.config import Config
from nn2mip.experiments.rl.push_plot import plot
from nn2mip.experiments.rl.runtime import rl_args
from nn2mip.experiments.stats import paired

GENERATOR = "examples/push_vs_rl.py"
# how the machine was shared (the results' machine entry)
NOTE = "2 CPU cores shared with other jobs; the policies run on CPU, one thread"


def episode_seeds(cfg) -> list[int]:
    """The episode seeds of push_experiment's closed loop (``run_model``: goal k has seed
    ``1000 + cfg.seed + k``); ``run_episode`` derives the start state and goal from them."""
    return [1000 + cfg.seed + k for k in range(cfg.episodes)]


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policies", default="results/rl/policies", help="folder of the SB3 zips (rl_baselines.py)")
    ap.add_argument("--budget", type=int, default=50_000, help="which saved policies: <task>_<algo>_<budget>_seed<s>")
    ap.add_argument("--policy-seed", type=int, default=0)
    ap.add_argument("--algos", default="ppo,sac")
    ap.add_argument("--ppo", default=None, help="a PPO zip instead of the one under --policies")
    ap.add_argument("--sac", default=None, help="a SAC zip instead of the one under --policies")
    ap.add_argument("--run", default="runs/push_exp", help="push_experiment's RUN folder (episode logs)")
    ap.add_argument("--comparison", default="results/push/comparison.json",
                    help="push_experiment's comparison.json (its config: seed, goals, pushes, horizon)")
    ap.add_argument("--models", default=None, help="ReLU counts to pair with (default: the comparison's models)")
    ap.add_argument("--episodes", type=int, default=None, help="goals (default: the comparison's, 20)")
    ap.add_argument("--out", default="results/rl")
    ap.add_argument("--quick", action="store_true", help="2 goals; writes push_same_goals_quick.*")
    ap.add_argument("--force", action="store_true", help="overwrite existing outputs")
    ap.add_argument("--boot", type=int, default=2000, help="bootstrap resamples of the 95%% intervals")
    return ap.parse_args(argv)


def make_config(args):
    """push_experiment's Config, with seed / goals / pushes / horizon from the comparison that
    is paired with (so the episodes are the recorded ones), else the defaults."""
    cfg = Config()
    path = Path(args.comparison) if args.comparison else None
    recorded = json.loads(path.read_text())["config"] if path is not None and path.exists() else {}
    fields = {k: recorded[k] for k in ("seed", "episodes", "steps", "horizon") if k in recorded}
    if "models" in recorded:
        fields["models"] = tuple(recorded["models"])
    if args.models:
        fields["models"] = tuple(int(m) for m in args.models.split(","))
    if args.episodes is not None or args.quick:
        fields["episodes"] = args.episodes if args.episodes is not None else 2
    for k, v in fields.items():
        setattr(cfg, k, v)
    return cfg, (str(path) if recorded else None)


def load_recorded(cfg, run: Path) -> dict:
    """``{relus: {planner: [episode logs]}}`` from push_experiment's episode logs of the models
    in ``cfg.models`` (first ``cfg.episodes`` goals); models without a log are left out."""
    out = {}
    for n in cfg.models:
        p = run / f"episodes_relu{n}_h{cfg.horizon}.json"
        if not p.exists():
            continue
        log = json.loads(p.read_text())
        meta = log.get("meta", {})
        for k in ("seed", "steps", "horizon"):
            if k in meta and meta[k] != getattr(cfg, k):
                raise SystemExit(f"{p} was recorded with {k}={meta[k]}, this comparison uses {getattr(cfg, k)}: "
                                 "pass the matching --comparison / --run")
        eps = {pl: v["episodes"][:cfg.episodes] for pl, v in log["planners"].items()}
        short = {pl: len(e) for pl, e in eps.items() if len(e) < cfg.episodes}
        if short:
            raise SystemExit(f"{p} holds fewer than {cfg.episodes} finished goals ({short}); finish that run "
                             "or pass --episodes")
        out[str(n)] = eps
    return out


def check_same_episodes(rl_eps: list[dict], recorded: dict) -> None:
    """Raise unless every recorded episode has the RL episode's seed, goal and initial distance."""
    for relus, planners in recorded.items():
        for pl, eps in planners.items():
            for a, b in zip(rl_eps, eps):
                same = (a["seed"] == b["seed"] and np.allclose(a["goal"], b["goal"], atol=1e-9)
                        and abs(a["initial_metrics"]["distance"] - b["initial_metrics"]["distance"]) < 1e-6)
                if not same:
                    raise SystemExit(f"goal seed {a['seed']}: the RL episode's start/goal differ from {pl}'s at "
                                     f"{relus} ReLUs (seed {b['seed']}): push_experiment's episode setup changed; "
                                     "re-record its closed loop or fix episode_seeds()")


def policy_path(args, algo: str) -> Path:
    from nn2mip.baselines.rl import policy_filename

    given = getattr(args, algo)
    return Path(given) if given else Path(args.policies) / policy_filename("push_t", algo, args.policy_seed,
                                                                            args.budget)


def run_policy(policy, cfg, steps: int) -> list[dict]:
    """The policy (deterministic) in push_experiment's episodes, ``steps`` pushes each."""
    from nn2mip.baselines.rl import PolicyPlanner, RLSettings, RLTaskEnv
    from nn2mip.control.mpc import run_episode
    from nn2mip.envs import make

    info = policy.nn2mip_info
    rl_env = RLTaskEnv(make("push_t", **info.get("env_kwargs", {})), RLSettings(**info["settings"]))
    planner = PolicyPlanner(policy, rl_env, name=info["algo"])
    return [run_episode(rl_env.task, planner, steps=steps, seed=s) for s in episode_seeds(cfg)]


def _final(eps) -> list[float]:
    return [float(e["metrics"]["distance"]) for e in eps]


def _summary(eps) -> dict:
    d = np.array(_final(eps))
    return {"goals": len(eps), "distance_mean": float(d.mean()), "distance_median": float(np.median(d)),
            "success_rate": float(np.mean([bool(e["metrics"].get("success")) for e in eps])),
            "pushes_mean": float(np.mean([len(e["steps"]) for e in eps])),
            # final == start: no push of the episode touched the T (the RL policies act in the whole box)
            "untouched_goals": int(sum(abs(e["metrics"]["distance"] - e["initial_metrics"]["distance"]) < 1e-6
                                       for e in eps)),
            "initial_distance_mean": float(np.mean([e["initial_metrics"]["distance"] for e in eps]))}


def compare(rl: dict, recorded: dict, boot: int) -> dict:
    """``{relus: {planner: {algo: paired(...)}}}``: each RL policy's mean final distance over
    the planner's on the same goals (>1: the planner ends closer), with its 95% interval."""
    out = {}
    for relus, planners in recorded.items():
        out[relus] = {pl: {algo: paired({pl: _final(eps), algo: rl_final}, ref=pl, other=algo, boot=boot)
                           for algo, rl_final in rl.items()}
                      for pl, eps in planners.items()}
    return out


def main(argv=None) -> int:

    from nn2mip.baselines.rl import load_policy, machine_info
    from nn2mip.fileio import FileExistsNoForceError, atomic_path, check_writable

    if (args := rl_args(parse, argv)) is None:
        return 2
    suffix = "_quick" if args.quick else ""
    out = Path(args.out)
    json_path, png_path = out / f"push_same_goals{suffix}.json", out / f"push_same_goals{suffix}.png"
    try:
        for p in (json_path, png_path):
            check_writable(p, args.force)
    except FileExistsNoForceError as exc:
        print(exc, file=sys.stderr)
        return 2
    cfg, comparison = make_config(args)
    recorded = load_recorded(cfg, Path(args.run))
    if not recorded and not args.quick:
        print(f"no episode logs episodes_relu{{{','.join(map(str, cfg.models))}}}_h{cfg.horizon}.json under "
              f"{args.run}: run examples/push_experiment.py first, or pass --run", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rl, own = {}, {}
    for algo in [a.strip() for a in args.algos.split(",") if a.strip()]:
        path = policy_path(args, algo)
        if not path.exists():
            print(f"{path} is missing: train it with examples/rl_baselines.py (or pass --{algo})", file=sys.stderr)
            return 2
        policy = load_policy(path)
        if policy.nn2mip_info.get("algo") != algo or policy.nn2mip_info.get("task") != "push_t":
            print(f"{path} is a {policy.nn2mip_info.get('task')} {policy.nn2mip_info.get('algo')} policy, "
                  f"not push_t {algo}", file=sys.stderr)
            return 2
        t1 = time.perf_counter()
        eps = run_policy(policy, cfg, cfg.steps)
        check_same_episodes(eps, recorded)
        info = policy.nn2mip_info
        rl[algo] = {"policy": str(path), "interactions": info.get("interactions"), "train_seconds":
                    info.get("train_seconds"), "train_episode_steps": info["settings"]["episode_steps"],
                    "steps": cfg.steps, "seconds": time.perf_counter() - t1, "summary": _summary(eps),
                    "final_distances": _final(eps), "seeds": [e["seed"] for e in eps],
                    "goals": [list(map(float, e["goal"])) for e in eps],
                    "initial_distances": [float(e["initial_metrics"]["distance"]) for e in eps]}
        n_own = int(info["settings"]["episode_steps"])
        if n_own != cfg.steps:  # also at the length it was trained for
            eps_own = run_policy(policy, cfg, n_own)
            own[algo] = {"steps": n_own, "summary": _summary(eps_own), "final_distances": _final(eps_own)}
        print(f"{algo}: mean final distance {rl[algo]['summary']['distance_mean']:.1f} over {cfg.episodes} goals "
              f"({time.perf_counter() - t1:.0f} s)")
    rec_out = {m: {pl: {"summary": _summary(eps), "final_distances": _final(eps)} for pl, eps in pls.items()}
               for m, pls in recorded.items()}
    first = next(iter(rl.values()))
    result = {
        "generator": GENERATOR, "command": " ".join(["python", GENERATOR] + list(argv if argv is not None
                                                                                 else sys.argv[1:])),
        "quick": args.quick, "machine": machine_info(NOTE), "seconds": time.perf_counter() - t0,
        "scale": {"goals": cfg.episodes, "pushes_per_goal": cfg.steps, "episode_seeds": episode_seeds(cfg),
                  "config_seed": cfg.seed, "early_stop": "on the task's success, as in push_experiment",
                  "policy_actions": "deterministic", "bootstrap": args.boot},
        "source": {"comparison": comparison, "episode_logs": {m: str(Path(args.run) / f"episodes_relu{m}_h"
                                                                    f"{cfg.horizon}.json") for m in recorded},
                   "mip_mpc_horizon": cfg.horizon, "mip_mpc_note": "MIP/MPPI/CEM/GD ran with the push trust "
                   "region and a per-step time limit (see the comparison's config); the RL policies act "
                   "in the full action box, one forward pass a push"},
        "same_episodes_checked": bool(recorded),
        "budget": {"model_based": "50k random pushes (runs/push_exp/push_t.npz) to train the dynamics model",
                   "rl": {a: r["interactions"] for a, r in rl.items()},
                   "statement": "budget-matched: the MIP-MPC models learned from 50,000 transitions, PPO and SAC "
                                "from 50,000 environment interactions each"},
        "initial_distance_mean": first["summary"]["initial_distance_mean"],
        "rl": rl, "rl_own_episode_length": own or {"note": "every policy was trained with "
                                                           f"{cfg.steps}-push episodes, the length used here"},
        "recorded": rec_out, "paired": compare({a: r["final_distances"] for a, r in rl.items()}, recorded, args.boot),
    }
    if len(rl) > 1:
        a, b = list(rl)[:2]
        result["paired_rl"] = paired({a: rl[a]["final_distances"], b: rl[b]["final_distances"]},
                                                       ref=b, other=a, boot=args.boot)
    with atomic_path(json_path, force=args.force) as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    with atomic_path(png_path, force=args.force, suffix=".png") as tmp:
        plot(result, tmp)
    for m, pls in result["paired"].items():
        for pl, by in pls.items():
            print(f"{m:>4} ReLUs {pl:<5} {rec_out[m][pl]['summary']['distance_mean']:7.1f}  " + "  ".join(
                f"{a}/{pl} {p[f'ratio_{a}_over_{pl}']:.2f} [{p['ratio_ci95'][0]:.2f}, {p['ratio_ci95'][1]:.2f}]"
                for a, p in by.items()))
    print(f"wrote {json_path} and {png_path}")
    return 0
