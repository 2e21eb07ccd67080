"""Planning and closed-loop control with (sparsified) neural dynamics models.

One interface, ``planner.plan(history, goal) -> (H, action_dim) actions``
(:mod:`nn2mip.control.base`), for every planner built from the same torch model:
:class:`MIPPlanner` (the model as a MIP, paper §3.5), :class:`MPPI`, :class:`CEM`,
:class:`GradientDescent`, :class:`RandomShooting` and :class:`BaBPlanner` (branch and bound on
the IR's linear bounds, with a certified gap). The shared cost is
:class:`Cost`; the MPC loop is :func:`run_episode` / :func:`run_episodes`
(:func:`~nn2mip.control.mpc.run_comparison` for planners side by side).
:func:`~nn2mip.control.aggregate.closed_loop_data` turns closed loops into training data
(DAgger-style: the planners' own states and actions, plus noisy branches from them).

Typical use, from a checkpoint written by ``nn2mip train`` (or a spectrum model)::

    from nn2mip.checkpoint import load_checkpoint
    from nn2mip.control import run_episode
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.envs import make

    model, meta = load_checkpoint("runs/push/sparse_24.pt")
    env = make("push_t")
    setup = planner_setup(meta, env)           # dims, action box, data-derived state bounds
    mip = make_planner("mip", model, setup, horizon=3, time_limit=1.0)
    log = run_episode(env, mip, steps=10, seed=0)
    print(log["metrics"], [s["status"] for s in log["steps"]])

The command line is ``nn2mip control TASK --model M.pt --planner mip,mppi ...``.
"""

from nn2mip.control.bab import BaBPlanner
from nn2mip.control.base import InfeasiblePlanError, Planner, PlanningError
from nn2mip.control.costs import Cost
from nn2mip.control.gd import GradientDescent
from nn2mip.control.mip import MIPPlanner
from nn2mip.control.mpc import format_summary, run_episode, run_episodes, summarize
from nn2mip.control.sampling import CEM, MPPI, RandomShooting
from nn2mip.registry import planners as PLANNERS

for _name, _cls in (("mip", MIPPlanner), ("mppi", MPPI), ("cem", CEM), ("gd", GradientDescent),
                    ("random", RandomShooting), ("bab", BaBPlanner)):
    PLANNERS.register(_name, _cls, origin=f"{_cls.__module__}.{_cls.__qualname__}")

__all__ = ["Planner", "PlanningError", "InfeasiblePlanError", "Cost", "MIPPlanner", "MPPI", "CEM",
           "GradientDescent", "RandomShooting", "BaBPlanner", "run_episode", "run_episodes", "summarize",
           "format_summary", "PLANNERS"]
