"""The planners and models of a pushing run: each planner with its tuned options, the same
budget and push region; RUN's spectrum, or its mean with other spectra (an ensemble).
"""

from __future__ import annotations

from pathlib import Path

from nn2mip.experiments.push.config import Config


def build_planners(cfg: Config, names, model, setup, region) -> dict:
    """The planners of ``names`` with their ``cfg.planner_options`` (tuned settings, the MIP's
    warm-start planner), all with the same per-step budget ``cfg.time_limit`` and region."""
    from nn2mip.control.factory import make_planner

    out = {}
    for p in names:
        opts = dict(cfg.planner_options.get(p, {}))
        own = region
        if cfg.adaptive_region and region is not None:  # each planner its own region, shrunk by its own misses
            import copy
            own = copy.deepcopy(region)
        if p == "mip":
            warm = opts.pop("warm_planner", None)
            if warm is not None:  # a sampler spends warm_time of the step; CBC gets the rest
                # a spec: make_planner builds it (in the worker process with --solver-process)
                opts["warm_planner"] = {"name": warm, "time_limit": opts.pop("warm_time"),
                                        **cfg.planner_options.get(warm, {})}
        kw = dict(horizon=cfg.horizon, time_limit=cfg.time_limit, seed=cfg.seed, action_region=own, **opts)
        if p == "mip" and cfg.solver_process and own is region:
            from nn2mip.control.isolated import IsolatedPlanner
            out[p] = IsolatedPlanner(make_planner, p, model, setup, timeout=max(60.0, 10 * cfg.time_limit), **kw)
        else:
            out[p] = make_planner(p, model, setup, **kw)
        if own is not region:
            from nn2mip.control.region import AdaptiveRegion
            out[p] = AdaptiveRegion(out[p], own, model)
    return out


def load_models(cfg: Config, run: Path) -> dict:
    """``{relus: (model, meta)}`` of RUN's spectrum; with ``cfg.ensemble`` each model is the
    :class:`~nn2mip.models.ensemble.MeanEnsemble` of RUN's and every listed spectrum's model of
    that ReLU count (meta: RUN's, whose data the bounds and the region come from)."""
    from nn2mip.experiments.spectra import load_spectrum
    from nn2mip.models.ensemble import MeanEnsemble

    entries = {n: (m, meta) for n, m, meta in load_spectrum(run / "spectrum")}
    if not cfg.ensemble:
        return entries
    others = [{n: m for n, m, _ in load_spectrum(Path(d))} for d in cfg.ensemble]
    out = {}
    for n, (model, meta) in entries.items():
        if all(n in o for o in others):
            out[n] = (MeanEnsemble([model, *(o[n] for o in others)]).eval(), meta)
    if not out:
        raise SystemExit(f"--ensemble: no ReLU count is in every spectrum ({run / 'spectrum'}: {sorted(entries)}; "
                         + "; ".join(f"{d}: {sorted(o)}" for d, o in zip(cfg.ensemble, others)) + ")")
    return out


def close_planners(planners: dict) -> None:
    """Stop the planners' worker processes (``--solver-process``)."""
    for p in planners.values():
        if hasattr(p, "close"):
            p.close()
