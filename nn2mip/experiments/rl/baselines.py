"""RL baselines at the model-based pipeline's interaction budget (paper §4.3 and Appendices A-B).

Trains PPO and SAC (stable-baselines3: ``pip install -e '.[rl]'``) on pushing, rope (PPO),
CartPole-v1 (PPO: SAC needs a continuous action space) and Reacher, each for as many
environment transitions as the task's dynamics dataset (``nn2mip.envs.spec(task).transitions``),
then evaluates every policy in the MPC loop on the seeds and goals the MPC runs use
(``examples/closed_loop.py --seed 0``), so the rows line up with MIP/MPPI. With
``--model-based``, PPO is also trained inside learned CartPole models and evaluated in the
real CartPole-v1 (Appendix B): the models of ``--cartpole-spectrum DIR`` (``nn2mip sparsify``)
or, without one, a ReLU MLP fitted here to the same budget of random transitions.

The cases (task x algo x seed) run through :func:`nn2mip.experiments.sweep.run_sweep`: each finished
case is stored in ``OUT/cases/`` at once, so an interrupted run resumes where it stopped
(delete ``OUT/cases`` to recompute). Writes ``OUT/summary.json`` (rows, per-seed values,
machine and versions) and ``OUT/rl_baselines.png``; ``--quick`` writes ``summary_quick.json``
and ``rl_baselines_quick.png`` instead (tiny budgets; under a minute or two on 2 cores).

    python examples/rl_baselines.py --quick
    python examples/rl_baselines.py                       # the paper's budgets, 3 seeds
    python examples/rl_baselines.py --model-based --cartpole-spectrum runs/cartpole/spectrum
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from nn2mip.experiments.rl.runtime import rl_args

GENERATOR = "examples/rl_baselines.py"
DEFAULT_ALGOS = {"push_t": ["ppo", "sac"], "rope": ["ppo"], "cartpole": ["ppo"], "reacher": ["ppo", "sac"]}


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="push_t,rope,cartpole,reacher")
    ap.add_argument("--algos", default=None, help="comma list applied to every task (default: PPO and SAC, "
                                                   "PPO only on rope and CartPole)")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--budget", type=int, default=None, help="env transitions (default: the task's dataset size)")
    ap.add_argument("--episodes", type=int, default=20, help="evaluation episodes per policy")
    ap.add_argument("--model-based", action="store_true", help="also model-based PPO on CartPole (Appendix B)")
    ap.add_argument("--cartpole-spectrum", default=None, help="spectrum directory of CartPole models")
    ap.add_argument("--model-steps", type=int, default=100_000, help="simulated steps for model-based PPO")
    ap.add_argument("--backend", default="process", choices=("process", "ray", "serial"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="results/rl")
    ap.add_argument("--quick", action="store_true", help="budget 256 (rope 128), 2 episodes, seed 0, "
                                                         "model-based PPO on a tiny fitted model")
    ap.add_argument("--force", action="store_true", help="overwrite a summary this script did not write")
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.episodes, args.model_steps = "0", 2, 512
        args.model_based = True
    return args


def cases_for(args) -> tuple[list[dict], list[str]]:
    """The sweep cases and the notes on skipped combinations."""
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    seeds = [int(s) for s in args.seeds.split(",")]
    cases, notes = [], []
    for task in tasks:
        algos = args.algos.split(",") if args.algos else DEFAULT_ALGOS.get(task, ["ppo", "sac"])
        for algo in algos:
            if task == "cartpole" and algo == "sac":
                notes.append("SAC skipped on CartPole-v1: it needs a continuous action space")
                continue
            budget = args.budget or ((128 if task == "rope" else 256) if args.quick else None)
            for seed in seeds:
                case = {"task": task, "algo": algo, "seed": seed, "episodes": args.episodes, "eval_seed": 0,
                        "policy_dir": str(Path(args.out) / "policies")}
                if budget is not None:
                    case["budget"] = budget
                cases.append(case)
    return cases, notes


def model_based_cases(args, seeds) -> list[dict]:
    """Model-based PPO cases: one per (CartPole model, seed)."""
    out = Path(args.out)
    if args.cartpole_spectrum:
        index = json.loads((Path(args.cartpole_spectrum) / "spectrum.json").read_text())
        models = [(str(Path(args.cartpole_spectrum) / f), int(n)) for f, n in zip(index["files"], index["relu_counts"])]
    else:
        models = [(str(fit_model(args, out)), None)]
    return [{"task": "cartpole", "algo": "mb_ppo", "model": path, "relus": n, "seed": s,
             "model_steps": args.model_steps, "episodes": args.episodes, "eval_seed": 0}
            for path, n in models for s in seeds]


def fit_model(args, out: Path) -> Path:
    """A ReLU MLP fitted to random CartPole data at the RL budget (kept for resumed runs)."""
    from nn2mip.baselines.model_based_ppo import fit_cartpole_model
    from nn2mip.checkpoint import save_checkpoint
    from nn2mip.envs import spec

    transitions = 1000 if args.quick else (args.budget or spec("cartpole").transitions)
    path = out / "models" / f"cartpole_mlp_{transitions}{'_quick' if args.quick else ''}.pt"
    if not path.exists():
        print(f"fitting a CartPole model to {transitions} random transitions -> {path}")
        hidden, epochs = ((32, 32), 10) if args.quick else ((128, 128), 100)
        model, meta = fit_cartpole_model(transitions, seed=0, hidden=hidden, epochs=epochs, progress=not args.quick)
        save_checkpoint(path, model, meta)
    return path


def aggregate(records: list[dict]) -> list[dict]:
    """One row per (task, algo[, model]): means over seeds of the evaluation summaries."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        if r["status"] != "ok":
            continue
        c = r["case"]
        groups.setdefault((c["task"], c["algo"], c.get("relus"), c.get("model")), []).append(r)
    rows = []
    for (task, algo, relus, model), recs in groups.items():
        sums = [r["result"]["summary"] for r in recs]
        infos = [r["result"]["info"] for r in recs]
        row = {"task": task, "algo": algo, "seeds": [r["case"]["seed"] for r in recs],
               "interactions": infos[0].get("interactions", infos[0].get("real_interactions")),
               "train_seconds_mean": float(np.mean([i["train_seconds"] for i in infos]))}
        if algo == "mb_ppo":
            row.update(relus=relus, model=model, model_steps=infos[0].get("model_steps"))
        for key in ("distance_mean", "success_mean", "length_mean", "initial_distance_mean"):
            vals = [s[key] for s in sums if s.get(key) is not None]
            if vals:
                row[key] = float(np.mean(vals))
                row[key.replace("_mean", "") + "_per_seed"] = vals
        rows.append(row)
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.0), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        rs = [r for r in rows if r["task"] == task]
        key = "length_mean" if task == "cartpole" else "distance_mean"
        labels = [r["algo"] + (f"\n{r['relus']} ReLUs" if r.get("relus") is not None else "") for r in rs]
        vals = [r.get(key, np.nan) for r in rs]
        errs = [np.std(r.get(key.replace("_mean", "") + "_per_seed", [np.nan])) for r in rs]
        ax.bar(range(len(rs)), vals, yerr=errs, color="tab:blue", alpha=0.8)
        ax.set_xticks(range(len(rs)), labels, fontsize=7)
        ax.set_title(task, fontsize=9)
        ax.set_ylabel("episode length (return)" if task == "cartpole" else "final distance", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def machine() -> dict:
    import torch

    from nn2mip.baselines.rl import sb3

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
            "stable_baselines3": sb3().__version__}


def main(argv=None) -> int:

    from nn2mip.baselines import run_case
    from nn2mip.experiments.sweep import run_sweep
    from nn2mip.fileio import atomic_path

    if (args := rl_args(parse, argv)) is None:
        return 2
    out = Path(args.out)
    suffix = "_quick" if args.quick else ""
    summary_path, png_path = out / f"summary{suffix}.json", out / f"rl_baselines{suffix}.png"
    if summary_path.exists() and not args.force:
        old = json.loads(summary_path.read_text())
        if old.get("generator") != GENERATOR:
            print(f"{summary_path} exists and was not written by {GENERATOR}; pass --force", file=sys.stderr)
            return 2
    cases, notes = cases_for(args)
    if args.model_based:
        cases += model_based_cases(args, sorted({c["seed"] for c in cases}) or [0])
    for n in sorted(set(notes)):
        print("note:", n)
    t0 = time.perf_counter()
    records = run_sweep(run_case, cases, out / "cases", backend=args.backend, workers=args.workers)
    failed = [r for r in records if r["status"] != "ok"]
    for r in failed:
        print(f"FAILED {r['case']['task']} {r['case']['algo']} seed {r['case']['seed']}: {r['error']}",
              file=sys.stderr)
    rows = aggregate(records)
    payload = {"generator": GENERATOR, "command": " ".join(["python", GENERATOR] + list(argv or sys.argv[1:])),
               "quick": args.quick, "machine": machine(), "seconds": time.perf_counter() - t0,
               "notes": sorted(set(notes)), "failed": [{"case": r["case"], "error": r["error"]} for r in failed],
               "rows": rows}
    with atomic_path(summary_path, force=True) as tmp:
        tmp.write_text(json.dumps(payload, indent=1))
    with atomic_path(png_path, force=True) as tmp:
        plot(rows, tmp)
    print(f"{'task':<10}{'algo':<8}{'relus':>6}{'interactions':>14}{'distance':>12}{'success':>9}{'length':>8}")
    for r in rows:
        relus = "" if r.get("relus") is None else r["relus"]
        print(f"{r['task']:<10}{r['algo']:<8}{relus!s:>6}{r['interactions']!s:>14}"
              f"{r.get('distance_mean', float('nan')):>12.4g}{r.get('success_mean', float('nan')):>9.2f}"
              f"{r.get('length_mean', float('nan')):>8.1f}")
    print(f"wrote {summary_path} and {png_path}")
    return 1 if failed else 0
