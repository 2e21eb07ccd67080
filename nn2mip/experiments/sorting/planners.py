"""The planners of the sorting closed loop (MIP, MPPI on one GNN, the push trust region) and the
model check of an episode's pushes."""

from __future__ import annotations

import numpy as np

from nn2mip.experiments.sorting.run import SortingRun


def position_bounds(run: SortingRun, margin: float = 0.1):
    """Per-axis box of every object position: the data's range widened by ``margin`` of its width."""
    pts = run.data().obs.reshape(-1, 2)
    lo, hi = pts.min(0), pts.max(0)
    w = hi - lo
    ws = float(run.data().meta.get("workspace", 500.0))
    return np.maximum(lo - margin * w, 0.0), np.minimum(hi + margin * w, ws)


def region_of(run: SortingRun, quantile: float | None):
    from nn2mip.control.sorting_region import SortingRegion

    if quantile is None:
        return None
    ds = run.data()
    return SortingRegion.fit(ds.obs[:, :-1].reshape(-1, ds.obs_dim), ds.actions.reshape(-1, 4), n_objects=2,
                             quantile=quantile, workspace=float(ds.meta.get("workspace", 500.0)))


def make_planners(model, n_objects: int, run: SortingRun, cl: dict, region, solver_process: bool = False):
    """The planners of ``cl["planners"]`` for N objects; with ``solver_process`` the MIP one is an
    :class:`~nn2mip.control.isolated.IsolatedPlanner` (call ``close`` on it when done)."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.factory import make_planner
    from nn2mip.control.isolated import IsolatedPlanner
    from nn2mip.control.sorting_region import sorting_mip_planner

    ws = float(run.data().meta.get("workspace", 500.0))
    lo, hi = position_bounds(run)
    setup = {"state_dim": 2 * n_objects, "action_dim": 4, "history": 1, "action_low": np.zeros(4),
             "action_high": np.full(4, ws), "action_values": None,
             "state_bounds": (np.tile(lo, n_objects), np.tile(hi, n_objects)),
             "model_options": {"n_objects": n_objects}}
    reg = None if region is None else region.for_objects(n_objects)
    out = {}
    for name in cl["planners"]:
        kw = dict(horizon=cl["horizon"], time_limit=cl["time_limit"], cost=Cost("l1"), action_region=reg)
        if name == "mip":
            # make_planner's MIP, from the subclass whose warm-start check handles the region
            dims = {k: setup[k] for k in ("state_dim", "action_dim", "history", "action_low", "action_high",
                                          "action_values")}
            # CBC's cut level (python-mip Model.cuts), applied at every solve (it outlives the
            # re-tightening rebuilds); cuts 0 found better incumbents within 1 s here (see the docstring)
            opts = {} if cl["mip"].get("cuts") is None else {"cuts": int(cl["mip"]["cuts"])}
            mip_kw = dict(state_bounds=setup["state_bounds"], solver="cbc", warm_start=cl["mip"]["warm_start"],
                          compile_model=model, compile_options=setup["model_options"], solver_options=opts, **dims,
                          **kw)
            if solver_process:
                # the same planner, built in a worker from picklable arguments; the timeout
                # catches a hung CBC (seen once at 0 % CPU), as `nn2mip control` does
                out[name] = IsolatedPlanner(sorting_mip_planner, model, timeout=max(60.0, 10 * cl["time_limit"]),
                                            **mip_kw)
            else:
                out[name] = sorting_mip_planner(model, **mip_kw)
            continue
        if name == "mppi":
            kw.update(samples=cl["mppi"]["samples"], noise=cl["mppi"]["noise"])
        out[name] = make_planner(name, model, setup, seed=cl["seed"], **kw)
    return out


class Recording:
    """``env`` that keeps every observation ``reset`` and ``step`` return (the states the planner
    acted in), for :func:`model_check`; everything else is the env's own."""

    def __init__(self, env):
        self.env, self.observations = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.observations = [np.asarray(obs, float)]
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        self.observations.append(np.asarray(out[0], float))
        return out


def model_check(model, observations, actions, goal) -> list[dict]:
    """Per executed push: the planning cost (L1 to the goal) before it, after it as the model
    predicts from the true state, and after it in the simulator.

    ``l1_real - l1_model`` is the model's optimism about the push the planner chose. An exact
    optimiser of the model may pick pushes the model overrates (the optimiser's curse), so its
    gains under the model need not survive the simulator; this measures whether they do (on 2x1
    at horizon 1 they did: the MIP's pushes had the larger real gain and the smaller optimism).
    """
    from nn2mip.control.rollout import predict

    goal = np.asarray(goal, float)
    out = []
    for t, a in enumerate(actions):
        s, nxt = observations[t], observations[t + 1]
        pred = predict(model, s[None], np.zeros((0, len(a))), np.asarray(a, float)[None])[1]
        out.append({"l1_before": float(np.abs(s - goal).sum()), "l1_model": float(np.abs(pred - goal).sum()),
                    "l1_real": float(np.abs(nxt - goal).sum())})
    return out
