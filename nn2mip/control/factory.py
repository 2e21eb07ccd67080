"""Build planners from a checkpoint's metadata (and a task env), for the CLI and examples.

:func:`planner_setup` reads what every planner needs — dims, history, action box,
discrete action values, state bounds (data ranges widened by ``margin`` of their width,
for the MIP's big-M) — from a checkpoint ``meta`` dict, falling back to the env.
:func:`make_planner` builds one by name with a per-step time budget: the MIP's
``time_limit``, the samplers' ``time_budget`` (equal wall-clock comparisons).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from nn2mip.control.costs import Cost
from nn2mip.errors import Nn2mipError

#: the built-in planners; :data:`nn2mip.registry.planners` holds these and plugins' (group nn2mip.planners)
PLANNER_NAMES = ("mip", "mppi", "cem", "gd", "random", "bab")


def planner_setup(meta: dict, env=None, margin: float = 0.1) -> dict:
    """Planner keyword arguments from checkpoint ``meta`` (keys of ``nn2mip.train.checkpoint_meta``).

    State bounds: the data ranges widened by ``margin``; without data ranges, the env's
    observation space when finite (with a warning); otherwise none (the MIP planner then
    refuses to build, naming the fix). ``state_bounds_source`` records which.
    """
    meta = dict(meta or {})
    s = meta.get("obs_dim", getattr(env, "obs_dim", None))
    a = meta.get("action_dim", getattr(env, "action_dim", None))
    if s is None or a is None:
        raise Nn2mipError("the checkpoint's metadata has no obs_dim/action_dim and no env gives them; "
                          "save models with nn2mip train (nn2mip.train.checkpoint_meta)")
    lo = meta.get("action_low") if meta.get("action_low") is not None else getattr(env, "action_low", None)
    hi = meta.get("action_high") if meta.get("action_high") is not None else getattr(env, "action_high", None)
    ranges = meta.get("data_ranges") or {}
    if lo is None and "action_min" in ranges:
        lo, hi = ranges["action_min"], ranges["action_max"]
    values = meta.get("discrete_actions")
    if values is None and env is not None:
        values = getattr(env, "discrete_actions", None)
    out = {"state_dim": int(s), "action_dim": int(a), "history": int(meta.get("history", 1)),
           "action_low": None if lo is None else np.asarray(lo, float),
           "action_high": None if hi is None else np.asarray(hi, float),
           "action_values": None if values is None else np.asarray(values, float)}
    if "obs_min" in ranges:
        omin, omax = np.asarray(ranges["obs_min"], float), np.asarray(ranges["obs_max"], float)
        w = np.maximum(omax - omin, 1e-6)
        out["state_bounds"] = (omin - margin * w, omax + margin * w)
        out["data_box"] = (omin, omax)
        out["state_bounds_source"] = f"data ranges +- {margin:g} of their width"
    elif env is not None and hasattr(env, "observation_space"):
        lo_o = np.asarray(getattr(env.observation_space, "low", np.nan), float)
        hi_o = np.asarray(getattr(env.observation_space, "high", np.nan), float)
        if lo_o.shape == (int(s),) and np.all(np.isfinite(lo_o)) and np.all(np.isfinite(hi_o)):
            # looser than data ranges (weaker big-M, slower MIPs), so say so
            warnings.warn("the checkpoint's metadata has no data_ranges: the MIP uses the env's observation "
                          "space as state bounds, which is loose; save models with nn2mip train for tight "
                          "bounds", stacklevel=2)
            out["state_bounds"] = (lo_o, hi_o)
            out["state_bounds_source"] = "env observation space"
    if env is not None and getattr(env, "n_objects", None) is not None:
        # object-centric models (the sorting GNN) lower for a number of objects and their features
        opts = {"n_objects": int(env.n_objects)}
        feats = getattr(env, "node_features", None)
        if feats is not None:
            opts["features"] = np.asarray(feats, float)
        out["model_options"] = opts
    return out


class WithFeatures(torch.nn.Module):
    """``model(x, features)`` as a one-argument module: the planners' flat-window contract."""

    def __init__(self, model, features):
        super().__init__()
        self.inner = model
        self.register_buffer("features", torch.as_tensor(np.asarray(features, float), dtype=torch.float32))

    def forward(self, x):
        return self.inner(x, self.features.to(x.dtype))


def _takes_features(model) -> bool:
    import inspect
    try:
        return "features" in inspect.signature(model.forward).parameters
    except (AttributeError, TypeError, ValueError):
        return False


def make_planner(name: str, model, setup: dict, *, horizon: int, time_limit: float | None = 1.0,
                 cost: Cost | dict | None = None, solver: str = "cbc", isolate: bool = False, seed: int = 0,
                 gap: float = 1e-4, trust_region: bool = False, warm_start: str | None = "mppi",
                 retighten: bool = True, action_region=None, **extra):
    """A planner by name (``mip``, ``mppi``, ``cem``, ``gd``, ``random``, ``bab``, or a plugin's) with a
    per-step time budget (``bab``: :class:`~nn2mip.control.bab.BaBPlanner`, its ``time_budget``).

    ``setup`` comes from :func:`planner_setup`. ``trust_region=True`` constrains the MIP's
    predicted states to the data's per-dimension box. ``action_region`` (a
    :class:`~nn2mip.control.region.PushRegion`) restricts every planner's actions alike:
    linear rows in the MIP; for the samplers and GD, actions scored and returned projected
    onto the region (:class:`~nn2mip.control.region.RegionPlanner`). ``cost`` may be a dict of
    :class:`~nn2mip.control.costs.Cost` fields (so JSON settings can carry it, e.g.
    ``{"norm": "l1", "action_weight": 0.1, "action_diff": [[2, 0], [3, 1]]}``: push length).
    The MIP's ``warm_planner`` may be a planner or a spec ``{"name": "mppi", "time_limit": 0.2,
    **options}`` built here on the same model, setup, horizon, seed and region (a spec is what a
    worker process can take: :class:`~nn2mip.control.isolated.IsolatedPlanner`).
    A plugin planner (entry-point group ``nn2mip.planners``) is built like the samplers:
    ``cls(model, time_budget=, seed=, state_dim=, action_dim=, history=, action_low=,
    action_high=, action_values=, horizon=, cost=, **extra)``.
    """
    from nn2mip.registry import planners

    planner_cls = planners.get(name)  # an unknown name: a RegistryError listing the known ones
    if isinstance(model, torch.export.ExportedProgram):  # not callable, not picklable: wrap it
        from nn2mip.checkpoint import ExportedModel
        model = ExportedModel(model).eval()
    if isinstance(extra.get("warm_planner"), dict):
        spec = dict(extra["warm_planner"])
        if "name" not in spec or "time_limit" not in spec:
            raise Nn2mipError(f"a warm_planner spec needs 'name' and 'time_limit', got {sorted(spec)}")
        extra["warm_planner"] = make_planner(spec.pop("name"), model, setup, horizon=horizon,
                                             time_limit=spec.pop("time_limit"), seed=seed,
                                             action_region=action_region, **spec)
    compile_kw = {}
    opts = setup.get("model_options")
    if opts and _takes_features(model):
        opts = dict(opts)
        feats = opts.get("features")
        if feats is not None and getattr(model, "feature_dim", None) != np.shape(feats)[-1]:
            opts.pop("features")  # a model trained without these features (e.g. colour-blind)
        compile_kw = {"compile_model": model, "compile_options": opts}
        if opts.get("features") is not None:
            model = WithFeatures(model, opts["features"])
    kw = {k: setup[k] for k in ("state_dim", "action_dim", "history", "action_low", "action_high",
                                "action_values")}
    kw.update(horizon=horizon, cost=cost_from(cost))
    if "compile_options" in compile_kw and "compile_options" in extra:  # e.g. a GNN's features and bound_scope
        compile_kw["compile_options"] = {**compile_kw["compile_options"], **extra.pop("compile_options")}
    if name == "mip":
        if "state_bounds" not in setup:
            raise Nn2mipError("the MIP planner needs state bounds: the checkpoint's metadata has no data_ranges; "
                              "pass state_bounds in setup (e.g. the data's min/max with a margin)")
        tr = setup.get("data_box") if trust_region else None
        return planner_cls(model, state_bounds=setup["state_bounds"], time_limit=time_limit or 1.0, gap=gap,
                              solver=solver, isolate=isolate, trust_region=tr, warm_start=warm_start,
                              retighten=retighten, action_region=action_region, **compile_kw, **kw, **extra)
    if name == "bab":
        # branch and bound lowers the model for its bounds: the GNN's options as for the MIP
        # the push region: plans projected into it and its rows pruned (nn2mip.control.bab module doc)
        return planner_cls(model, time_budget=time_limit, seed=seed, action_region=action_region, **compile_kw,
                           **kw, **extra)
    if action_region is None:
        return planner_cls(model, time_budget=time_limit, seed=seed, **kw, **extra)
    from nn2mip.control.region import ProjectedModel, RegionPlanner

    inner = planner_cls(ProjectedModel(model, action_region, kw["history"]), time_budget=time_limit, seed=seed,
                           **kw, **extra)
    return RegionPlanner(inner, action_region, model)


def cost_from(spec) -> Cost:
    """A :class:`~nn2mip.control.costs.Cost` from a Cost, None (the default L1 cost) or a dict
    of its fields (JSON-friendly: ``action_diff`` as a list of pairs)."""
    if spec is None:
        return Cost()
    if isinstance(spec, Cost):
        return spec
    if not isinstance(spec, dict):
        raise Nn2mipError(f"cost must be a Cost or a dict of its fields, got {type(spec).__name__}")
    fields = {f for f in Cost.__dataclass_fields__}
    unknown = sorted(set(spec) - fields)
    if unknown:
        raise Nn2mipError(f"unknown cost field(s) {', '.join(unknown)}; a cost has {', '.join(sorted(fields))}")
    spec = dict(spec)
    if spec.get("action_diff") is not None:
        spec["action_diff"] = tuple(tuple(int(i) for i in pair) for pair in spec["action_diff"])
    return Cost(**spec)
