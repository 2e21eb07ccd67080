"""Object sorting: PPO and SAC on exactly the starts of the MIP / MPPI closed loop.

``examples/sorting_control.py`` ran MIP-MPC and MPPI on the paper's sorting variations
(colours x objects per colour), episode ``k`` of variation N objects from seed
``seed + 1000 N + k``, ``round(steps_per_object * N)`` pushes, early stop on success. This
script trains (or loads) one PPO and one SAC policy per variation -- the observation holds
every object's position, so its size is fixed by the variation and, as in the paper, each
variation has its own policy -- runs them (deterministic actions) on those seeds, checks that
every start is the recorded one (the initial distance of each episode against the control
file's ``initial.distance``), and pairs the final distances with the MIP's and MPPI's: per
variation, the RL policy's mean final distance over the planner's with a 95% bootstrap
interval over episodes (push_experiment's ``paired``), and the success rates.

Budget: the model-based pipeline's GNN learned from 60,000 random 2-object transitions
(``runs/experiments/sorting/default/data-*.settings.json``); each policy gets 60,000
environment interactions on its own variation (``--budget``). Training episodes are as long
as the closed loop's (``round(steps_per_object * N)`` pushes) and end on success; the reward
is minus 0.01 times the task's distance (``nn2mip.baselines.rl.TASK_SETTINGS``). The policies
act in the full action box (a push from any point to any point, as long as the box allows); the
planners were restricted to pushes at an object no longer than the random pushes the GNN learned
from (sorting_control's trust region), so the policies may move an object further per push
(``push_length_mean`` in every row; older control files kept no actions).

Saved policies: ``--policies/sorting<C>x<P>_<algo>_<budget>_seed<s>.zip`` (+ JSON sidecar); a
rerun loads the finished ones and trains only the missing ones, so an interrupted run resumes
policy by policy (a policy interrupted mid-training starts again).

    python examples/sorting_vs_rl.py --train-only --algos ppo --variations 2x1,3x1,2x2,3x2,2x3,2x4  # ~2-4 min each
    python examples/sorting_vs_rl.py --train-only --algos sac --variations 2x1,2x2 --sac-budget 2x2=30000  # ~1 h
    python examples/sorting_vs_rl.py --variations 2x1,3x1,2x2,3x2,2x3,2x4 --sac-budget 2x2=30000 --no-train
    python examples/sorting_vs_rl.py ... --control results/sorting/relu8_h1_40episodes/control.json --name sorting_same_starts_h1_40
    python examples/sorting_vs_rl.py --quick --out OUT                       # smoke test (tiny policies)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from nn2mip.experiments.rl.runtime import rl_args
from nn2mip.experiments.rl.sorting_plot import PLANNERS, plot
from nn2mip.experiments.stats import paired

GENERATOR = "examples/sorting_vs_rl.py"
# how the machine was shared (the results' machine entry)
NOTE = "2 CPU cores shared with other jobs (load 3-5); training and policies on CPU, one torch thread"


class StartMismatchError(ValueError):
    """An RL episode did not start where the recorded closed-loop episode did."""


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--control", default="results/sorting/control.json", help="sorting_control.py's results file")
    ap.add_argument("--variations", default=None, help="e.g. 2x1,2x2 (default: 2x1,2x2; quick: 2x1)")
    ap.add_argument("--algos", default="ppo,sac")
    ap.add_argument("--budget", type=int, default=None, help="interactions per policy (default 60000; quick 256)")
    ap.add_argument("--sac-budget", default=None,
                    help="SAC's interactions if not --budget: N for every variation or VAR=N,... for some, e.g. "
                         "2x2=30000 (a SAC step costs ~20-30x a PPO step here)")
    ap.add_argument("--policy-seed", type=int, default=0)
    ap.add_argument("--sac-train-freq", type=int, default=None,
                    help="SAC: one gradient step per this many interactions (default SB3's 1); a policy trained "
                         "with it records it in its sidecar's algo_kwargs")
    ap.add_argument("--policies", default="results/rl/policies", help="folder of the SB3 zips")
    ap.add_argument("--no-train", dest="train", action="store_false",
                    help="train nothing: a missing policy is left out (listed under missing_policies)")
    ap.add_argument("--train-only", action="store_true", help="train the missing policies and stop")
    ap.add_argument("--episodes", type=int, default=None, help="episodes per variation (default: the control "
                                                               "file's; quick 2)")
    ap.add_argument("--out", default="results/rl")
    ap.add_argument("--name", default="sorting_same_starts", help="output basename (another --control beside "
                                                                  "the default one)")
    ap.add_argument("--quick", action="store_true", help="256-step policies, 2x1, 2 episodes: *_quick.*")
    ap.add_argument("--force", action="store_true", help="overwrite existing outputs")
    ap.add_argument("--boot", type=int, default=2000, help="bootstrap resamples of the 95%% intervals")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    return ap.parse_args(argv)


def parse_variation(v: str) -> tuple[int, int]:
    try:
        nc, npc = (int(x) for x in v.lower().split("x"))
    except ValueError:
        raise SystemExit(f"variation {v!r}: write colours x objects per colour, e.g. 2x1 or 3x2") from None
    return nc, npc


# ---------------------------------------------------------------- the recorded closed loop
def load_control(path) -> dict:
    """The control file's setup and episodes: ``{"seed", "steps_per_object", "episodes":
    {var: {planner: [compact episode logs, k = 0, 1, ...]}}, "summary"}``."""
    path = Path(path)
    if not path.exists():
        raise SystemExit(f"{path} is missing: run examples/sorting_control.py first, or pass --control")
    data = json.loads(path.read_text())
    ctl = data["settings"]["control"]
    eps: dict = {}
    for name, case in data["cases"].items():
        parts = name.split("/")
        if len(parts) == 4 and parts[0] == "control":
            eps.setdefault(parts[1], {}).setdefault(parts[2], {})[int(parts[3])] = case
    eps = {v: {p: [by[k] for k in sorted(by)] for p, by in pls.items()} for v, pls in eps.items()}
    return {"path": str(path), "seed": int(ctl["seed"]), "steps_per_object": float(ctl["steps_per_object"]),
            "time_limit": ctl.get("time_limit"), "horizon": ctl.get("horizon"), "episodes": eps,
            "model": data.get("control_model", {}), "scale": data.get("scale")}


def episode_seeds(seed: int, n_objects: int, episodes: int) -> list[int]:
    """sorting_control's episode seeds: episode k of a variation with N objects has ``seed + 1000 N + k``."""
    return [seed + 1000 * n_objects + k for k in range(episodes)]


def episode_steps(steps_per_object: float, n_objects: int) -> int:
    """sorting_control's pushes per episode."""
    return max(1, int(round(steps_per_object * n_objects)))


def recorded_for(control: dict, var: str, episodes: int) -> dict:
    """``{planner: first ``episodes`` recorded episodes}`` of variation ``var``; raises if short."""
    pls = control["episodes"].get(var, {})
    out = {}
    for p in PLANNERS:
        eps = pls.get(p, [])
        if len(eps) < episodes:
            raise SystemExit(f"{control['path']} holds {len(eps)} {p} episodes of {var}, fewer than {episodes}: "
                             "pass --episodes or finish sorting_control's run")
        out[p] = eps[:episodes]
    return out


def check_same_starts(rl_eps: list[dict], recorded: dict, var: str, tol: float = 1e-2) -> None:
    """Raise :class:`StartMismatchError` unless every recorded episode has the RL episode's seed
    and initial distance (the control file rounds distances to 3 decimals)."""
    for p, eps in recorded.items():
        for a, b in zip(rl_eps, eps, strict=True):
            d_rl, d_rec = float(a["initial_metrics"]["distance"]), float(b["initial"]["distance"])
            if a["seed"] != b["seed"] or abs(d_rl - d_rec) > tol:
                raise StartMismatchError(
                    f"{var} seed {a['seed']}: the RL episode starts at distance {d_rl:.3f}, the recorded {p} episode "
                    f"(seed {b['seed']}) at {d_rec:.3f}: the episode setup differs from sorting_control's (seeds "
                    "seed + 1000 N + k, SortingEnv(n_colors, n_per_color)); fix episode_seeds() or re-record")


# ---------------------------------------------------------------- policies
def policy_path(args, var: str, algo: str) -> Path:
    from nn2mip.baselines.rl import policy_filename

    return Path(args.policies) / policy_filename(f"sorting{var}", algo, args.policy_seed, budget_of(args, algo, var))


def budget_of(args, algo: str, var: str) -> int:
    """The interactions of ``algo``'s policy of ``var``: ``--budget``, or ``--sac-budget``'s for SAC."""
    spec = (args.sac_budget or "").strip() if algo == "sac" else ""
    if not spec:
        return args.budget
    if "=" not in spec:
        return int(spec)
    by = dict(item.split("=") for item in spec.split(","))
    return int(by[var]) if var in by else args.budget


def get_policy(args, var: str, algo: str, steps: int):
    """``(policy, trained_now)``: the saved policy of ``var`` / ``algo``, or one trained now and
    saved, or with ``--no-train`` ``(None, False)`` when none is saved."""
    from nn2mip.baselines.rl import load_policy, train_rl

    nc, npc = parse_variation(var)
    path = policy_path(args, var, algo)
    if path.exists():
        policy = load_policy(path)
        i = policy.nn2mip_info
        kw = i.get("env_kwargs", {})
        if i.get("task") != "sorting" or i.get("algo") != algo or (kw.get("n_colors"), kw.get("n_per_color")) != (nc,
                                                                                                                   npc):
            raise SystemExit(f"{path} is a {i.get('task')} {i.get('algo')} policy with {kw}, not sorting {var} {algo}")
        return policy, False
    if not args.train:
        print(f"{path} is missing (--no-train): left out; run without --no-train to train it", file=sys.stderr)
        return None, False
    print(f"training {algo} on sorting {var}: {budget_of(args, algo, var)} interactions, {steps}-push episodes", flush=True)
    kw = {"train_freq": args.sac_train_freq} if algo == "sac" and args.sac_train_freq else {}
    policy = train_rl("sorting", algo, budget=budget_of(args, algo, var), seed=args.policy_seed, progress=args.progress,
                      out_dir=args.policies, settings={"episode_steps": steps},
                      env_kwargs={"n_colors": nc, "n_per_color": npc}, **kw)
    print(f"  {policy.nn2mip_info['train_seconds']:.0f} s, saved {path}", flush=True)
    return policy, True


def run_policy(policy, seeds: list[int], steps: int) -> list[dict]:
    """The policy (deterministic) from sorting_control's starts, ``steps`` pushes, stop on success."""
    from nn2mip.baselines.rl import PolicyPlanner, RLSettings, RLTaskEnv
    from nn2mip.control.mpc import run_episode
    from nn2mip.envs import make

    info = policy.nn2mip_info
    rl_env = RLTaskEnv(make("sorting", **info.get("env_kwargs", {})), RLSettings(**info["settings"]))
    planner = PolicyPlanner(policy, rl_env, name=info["algo"])
    return [run_episode(rl_env.task, planner, steps=steps, seed=s) for s in seeds]


# ---------------------------------------------------------------- tables
def push_lengths(eps: list[dict]) -> list[float]:
    """Length of every push (action = start x, y, end x, y) the episodes logged (older control files
    kept no actions)."""
    return [float(np.hypot(*(np.asarray(r["action"][2:], float) - r["action"][:2]))) for e in eps for r in e["steps"]
            if r.get("action") is not None]


def _summary(final: list[float], success: list[bool], initial: list[float], pushes: list[int],
             lengths: list[float]) -> dict:
    d = np.asarray(final, float)
    return {"episodes": len(d), "distance_mean": float(d.mean()), "distance_median": float(np.median(d)),
            "distance_sem": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else None,
            "success_rate": float(np.mean(success)), "pushes_mean": float(np.mean(pushes)),
            "initial_distance_mean": float(np.mean(initial)),
            # final == start: no push of the episode moved an object (the policies act in the whole box)
            "untouched_episodes": int(sum(abs(a - b) < 1e-6 for a, b in zip(final, initial))),
            # the planners push within the data's trust region (at most ~155 long); the policies anywhere
            "push_length_mean": float(np.mean(lengths)) if lengths else None,
            "push_length_max": float(np.max(lengths)) if lengths else None}


def rl_row(eps: list[dict]) -> dict:
    return _summary([e["metrics"]["distance"] for e in eps], [bool(e["metrics"]["success"]) for e in eps],
                    [e["initial_metrics"]["distance"] for e in eps], [len(e["steps"]) for e in eps], push_lengths(eps))


def recorded_row(eps: list[dict]) -> dict:
    return _summary([e["final"]["distance"] for e in eps], [bool(e["final"]["success"]) for e in eps],
                    [e["initial"]["distance"] for e in eps], [len(e["steps"]) for e in eps], push_lengths(eps))


def evaluate_variation(args, control: dict, var: str, algos: list[str], episodes: int) -> dict:
    """Every algorithm on ``var``'s recorded starts, beside the recorded MIP and MPPI, paired."""
    nc, npc = parse_variation(var)
    n = nc * npc
    steps = episode_steps(control["steps_per_object"], n)
    recorded = recorded_for(control, var, episodes)
    seeds = episode_seeds(control["seed"], n, episodes)
    out = {"n_objects": n, "steps": steps, "seeds": seeds, "rl": {}, "recorded": {}, "paired": {},
           "missing_policies": []}
    for p, eps in recorded.items():
        out["recorded"][p] = {"summary": recorded_row(eps), "final_distances": [e["final"]["distance"] for e in eps]}
    for algo in algos:
        policy, trained = get_policy(args, var, algo, steps)
        if policy is None:
            out["missing_policies"].append(str(policy_path(args, var, algo)))
            continue
        t0 = time.perf_counter()
        eps = run_policy(policy, seeds, steps)
        check_same_starts(eps, recorded, var)
        info = policy.nn2mip_info
        final = [float(e["metrics"]["distance"]) for e in eps]
        out["rl"][algo] = {"policy": str(policy_path(args, var, algo)), "trained_in_this_run": trained,
                           "interactions": info.get("interactions"), "train_seconds": info.get("train_seconds"),
                           "train_episode_steps": info["settings"]["episode_steps"],
                           "algo_kwargs": info.get("algo_kwargs", {}), "eval_seconds":
                           time.perf_counter() - t0, "summary": rl_row(eps), "final_distances": final,
                           "initial_distances": [float(e["initial_metrics"]["distance"]) for e in eps],
                           "successes": [bool(e["metrics"]["success"]) for e in eps]}
        out["paired"][algo] = {p: paired({p: out["recorded"][p]["final_distances"], algo: final}, ref=p, other=algo,
                                         boot=args.boot) for p in recorded}
        s = out["rl"][algo]["summary"]
        print(f"{var} {algo}: final distance {s['distance_mean']:.0f} (start {s['initial_distance_mean']:.0f}), "
              f"success {s['success_rate']:.0%}", flush=True)
    out["starts_checked"] = bool(out["rl"])
    return out


def budget_statement(res: dict, matched: int = 60_000) -> dict:
    """The interactions of every evaluated policy, and which ones fall short of the model's data."""
    per = {v: {a: r["interactions"] for a, r in vr["rl"].items()} for v, vr in res.items()}
    short = [f"{a} {v}: {n}" for v, by in per.items() for a, n in by.items() if n is None or n < matched]
    return {"model_based": f"{matched:,} random 2-object transitions (runs/experiments/sorting/default) for one GNN "
                           "used on every variation",
            "rl_per_policy": per,
            "statement": "one policy per variation (the observation size is the variation's); "
                         + (f"every policy had {matched:,} environment interactions: budget-matched with the GNN's "
                            "data" if not short else f"NOT the model-based budget ({matched:,}) for: "
                            + ", ".join(short))}


def main(argv=None) -> int:

    from nn2mip.baselines.rl import machine_info
    from nn2mip.fileio import FileExistsNoForceError, atomic_path, check_writable

    if (args := rl_args(parse, argv)) is None:
        return 2
    args.budget = args.budget or (256 if args.quick else 60_000)
    variations = [f"{a}x{b}" for a, b in map(parse_variation, (args.variations or ("2x1" if args.quick else
                                                                                   "2x1,2x2")).split(","))]
    algos = [a.strip().lower() for a in args.algos.split(",") if a.strip()]
    suffix = "_quick" if args.quick else ""
    out = Path(args.out)
    json_path, png_path = out / f"{args.name}{suffix}.json", out / f"{args.name}{suffix}.png"
    if not args.train_only:
        try:
            for p in (json_path, png_path):
                check_writable(p, args.force)
        except FileExistsNoForceError as exc:
            print(exc, file=sys.stderr)
            return 2
    control = load_control(args.control)
    unknown = [v for v in variations if v not in control["episodes"]]
    if unknown:
        print(f"{control['path']} has no episodes of {unknown}; it has {sorted(control['episodes'])}", file=sys.stderr)
        return 2
    if args.train_only:
        for v in variations:
            n = np.prod(parse_variation(v))
            for a in algos:
                get_policy(args, v, a, episode_steps(control["steps_per_object"], int(n)))
        return 0
    # per variation every episode both planners finished (a control run may be further on some)
    episodes = {v: args.episodes or (2 if args.quick else min(len(control["episodes"][v].get(p, []))
                                                              for p in PLANNERS)) for v in variations}
    t0 = time.perf_counter()
    try:
        res = {v: evaluate_variation(args, control, v, algos, episodes[v]) for v in variations}
    except StartMismatchError as exc:
        print(exc, file=sys.stderr)
        return 3
    if not any(r["rl"] for r in res.values()):
        print("no saved policy to evaluate (--no-train): train them first (without --no-train)", file=sys.stderr)
        return 2
    result = {
        "generator": GENERATOR, "command": " ".join(["python", GENERATOR] + list(argv if argv is not None
                                                                                 else sys.argv[1:])),
        "quick": args.quick, "machine": machine_info(NOTE), "seconds": time.perf_counter() - t0, "algos": algos,
        "scale": {"episodes": episodes, "variations": variations, "policy_seed": args.policy_seed,
                  "episode_seeds": "control seed + 1000 N + k (sorting_control's)", "control_seed": control["seed"],
                  "pushes": f"round({control['steps_per_object']:g} N), early stop on success, as sorting_control",
                  "policy_actions": "deterministic", "bootstrap": args.boot},
        "source": {"control": control["path"], "control_scale": control["scale"], "control_model": control["model"],
                   "planner_note": f"MIP and MPPI: horizon {control['horizon']}, {control['time_limit']} s per step, "
                   "the action trust region (pushes at an object, no longer than the GNN's training pushes), L1 "
                   "planning cost; the RL policies act in the full action box (longer pushes allowed: see "
                   "push_length_mean), one forward pass a push, trained on the task distance (sum of Euclidean "
                   "distances)"},
        "budget": budget_statement(res),
        "variations": res,
    }
    with atomic_path(json_path, force=args.force) as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    with atomic_path(png_path, force=args.force, suffix=".png") as tmp:
        plot(result, tmp)
    for v, r in res.items():
        rec = "  ".join(f"{p} {r['recorded'][p]['summary']['distance_mean']:.0f} "
                        f"({r['recorded'][p]['summary']['success_rate']:.0%})" for p in PLANNERS)
        for a, by in r["paired"].items():
            s = r["rl"][a]["summary"]
            print(f"{v:>4} {rec}  {a} {s['distance_mean']:.0f} ({s['success_rate']:.0%})  " + "  ".join(
                f"{a}/{p} {q[f'ratio_{a}_over_{p}']:.2f} [{q['ratio_ci95'][0]:.2f}, {q['ratio_ci95'][1]:.2f}]"
                for p, q in by.items()))
    print(f"wrote {json_path} and {png_path}")
    return 0
