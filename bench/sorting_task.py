"""The sorting task as the benchmarks use it: a small sparsified GNN, fixed problems, the push region.

The model is the sorting experiments' chain (:class:`nn2mip.experiments.sorting.run.SortingRun`:
random pushes with 2 objects, a gated InteractionGNN trained on one-step windows with resting
far objects added, sparsified in rounds) at a size that trains in about a minute on one core;
the spectrum's smallest model (8 ReLUs in the shared weights) is the one planned with, lowered
for ``n_objects`` objects. Stages are cached under ``work`` (``runs/``, ignored), so the second
benchmark reuses the first's model.

A problem is a start scene (a seeded reset of the environment with N objects, one colour each
for N = 3) and the task's goal scene (every object at its colour's goal centre), cost the L1
distance of the predicted scenes to it. Every planner is held to the sorting experiments'
action trust region (:class:`~nn2mip.control.sorting_region.SortingRegion`: each push goes at
one of the objects, as in the data): rows with one selector binary per object and step in the
MIP (:func:`add_region`), projection onto the same set for the samplers
(:func:`nn2mip.control.factory.make_planner` with ``action_region``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: the chain's sizes here: about 45 s of training on one core (SortingConfig's defaults take half an hour)
CONFIG = dict(transitions=20_000, eval_episodes=30, width=16, schedule=(16, 8), epochs=20, epochs_search=5,
              epochs_per_round=5)
#: a smoke-test model (seconds): the same chain, less data and fewer epochs
QUICK = dict(transitions=3_000, eval_episodes=10, width=16, schedule=(16, 8), epochs=3, epochs_search=1,
             epochs_per_round=1)


@dataclass
class SortingTask:
    """What a benchmark needs of the sorting task for N objects; see the module doc."""

    model: object            # the GNN (double, eval), ``model(x)`` on flat windows of N objects
    relus: int               # ReLUs of its shared weights
    n_objects: int
    state_bounds: tuple      # (lo, hi) per state entry: the data's position box with a 10 % margin
    action_bounds: tuple     # (lo, hi): the workspace
    region: object           # SortingRegion for n_objects
    problems: list = field(default_factory=list)   # [(start (2N,), goal (2N,))]
    info: dict = field(default_factory=dict)

    def setup(self) -> dict:
        """``make_planner``'s setup dict (history 1, the GNN's ``n_objects`` lowering option)."""
        return {"state_dim": 2 * self.n_objects, "action_dim": 4, "history": 1,
                "action_low": np.asarray(self.action_bounds[0], float),
                "action_high": np.asarray(self.action_bounds[1], float), "action_values": None,
                "state_bounds": self.state_bounds, "model_options": {"n_objects": self.n_objects}}


def sorting_task(n_objects: int = 3, problems: int = 20, seed: int = 0, quick: bool = False,
                 work: str = "runs/bench/sorting", progress: bool = False) -> SortingTask:
    """The trained 8-ReLU sorting GNN, ``problems`` fixed start scenes with ``n_objects`` objects
    (resets seeded ``1000 + k``), the goal scene and the push region."""
    from nn2mip.envs.sorting import SortingEnv
    from nn2mip.errors import Nn2mipError
    from nn2mip.experiments.sorting.planners import position_bounds, region_of
    from nn2mip.experiments.sorting.run import EVAL_SIZES, SortingConfig, SortingRun

    if n_objects not in EVAL_SIZES:
        raise Nn2mipError(f"sorting: n_objects must be one of {sorted(EVAL_SIZES)} (the environment's "
                          f"colour x per-colour layouts), got {n_objects}")
    cfg = SortingConfig(seed=seed, **(QUICK if quick else CONFIG))
    run = SortingRun(cfg, work, progress=progress)
    spec = run.spectrum()
    model = spec.models[-1].double().eval()
    lo, hi = position_bounds(run)
    ws = float(run.data().meta.get("workspace", 500.0))
    region = region_of(run, 0.95).for_objects(n_objects)
    env = SortingEnv(*EVAL_SIZES[n_objects])
    goal = env.sample_goal()
    probs = [(np.asarray(env.reset(seed=1000 + k)[0], float), goal.copy()) for k in range(problems)]
    info = {"config": cfg.to_dict(), "budget": int(spec.budgets[-1]), "relus": int(spec.relu_counts[-1]),
            "val_loss": float(spec.val_errors[-1]), "cache": spec.meta.get("cache"),
            "region": region.describe(), "goal": goal.tolist(),
            "problems": "start: SortingEnv reset(seed=1000+k); goal: each object at its colour's goal centre"}
    return SortingTask(model=model, relus=int(spec.relu_counts[-1]), n_objects=n_objects,
                       state_bounds=(np.tile(lo, n_objects), np.tile(hi, n_objects)),
                       action_bounds=(np.zeros(4), np.full(4, ws)), region=region, problems=probs, info=info)


def add_region(prog, region, start) -> None:
    """Hold ``prog``'s pushes to ``region``: its rows as a constraint builder (they survive
    rebuilds), and step 0's action box tightened to the region's box at ``start`` (the tighter
    big-M the MIP planner builds with), applied by a rebuild from ``start``."""
    prog.add_constraint_builder(lambda p: region.add_to_mip(p.model, p.states, p.actions))
    prog.action_bounds_at = {0: region.action_box(start)}
    prog.set_initial(np.asarray(start, float)[None])
