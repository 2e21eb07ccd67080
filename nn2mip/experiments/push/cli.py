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
from pathlib import Path

import torch

from nn2mip.experiments.push.compare import stage_compare
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.data import stage_data
from nn2mip.experiments.push.diagnose import stage_diagnose
from nn2mip.experiments.push.openloop import stage_openloop
from nn2mip.experiments.push.plots import plot, plot_openloop
from nn2mip.experiments.push.records import say, write_result
from nn2mip.experiments.push.summarize import add_paired, summarize_levers
from nn2mip.experiments.push.train import stage_polish, stage_spectrum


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
        write_result(out / f"comparison{tag}.json", add_paired(result))
        plot(result, out, f"comparison{tag}.png")
        say(f"wrote {out / f'comparison{tag}.json'} and {out / f'comparison{tag}.png'}")
    if args.until == "openloop" and not args.no_region:
        res = stage_openloop(cfg, run, out, ds, args.force)
        plot_openloop(res, out)
        say(f"wrote {out / 'open_loop.json'} and {out / 'open_loop.png'}")
        result = {**result, "open_loop": res}
    return result
