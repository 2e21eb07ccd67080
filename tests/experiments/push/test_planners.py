"""nn2mip.experiments.push.planners: build_planners, load_models: each planner with the config's options, the MIP in a worker process, ensembles."""


import numpy as np

from nn2mip.control.toy import point_mass_env, point_mass_model
from nn2mip.experiments.push.cli import config_from_args, parser
from nn2mip.experiments.push.compare import episode_log_tag, fingerprint, run_model
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.planners import build_planners, close_planners, load_models
from nn2mip.experiments.push.train import stage_polish, stage_spectrum

from .conftest import toy_config, toy_setup


def test_planners_take_the_config_options_and_the_mip_its_warm_sampler():
    env = point_mass_env()
    ps = build_planners(toy_config(1), ("mip", "mppi"), point_mass_model(), toy_setup(env), None)
    assert ps["mppi"].samples == 64 and ps["mppi"].time_budget == 0.2
    assert ps["mip"].warm_planner.samples == 64 and ps["mip"].warm_planner.time_budget == 0.05
    assert ps["mip"].time_limit == 0.2


def test_the_mip_plans_in_a_worker_process_by_default_and_is_closed_after_the_run(tmp_path):
    from nn2mip.control.isolated import IsolatedPlanner

    assert Config().solver_process is True
    env, cfg = point_mass_env(), toy_config(1, solver_process=True)
    ps = build_planners(cfg, ("mip", "mppi"), point_mass_model(), toy_setup(env), None)
    assert isinstance(ps["mip"], IsolatedPlanner) and not isinstance(ps["mppi"], IsolatedPlanner)
    pid = ps["mip"].pid
    try:
        res = run_model(cfg, env, ps, tmp_path / "e.json", fingerprint(cfg, 0, ("mip", "mppi"), False))
    finally:
        close_planners(ps)
    assert pid is not None and ps["mip"].pid is None  # the worker stopped
    steps = res["planners"]["mip"]["episodes"][0]["steps"]
    assert len(steps) == 2 and all(r["error"] is None for r in steps)
    # the fingerprint does not carry it: a run resumes in either mode
    assert fingerprint(cfg, 0, ("mip",), False) == fingerprint(toy_config(1), 0, ("mip",), False)
    c = config_from_args(parser().parse_args(["--no-solver-process"]))
    assert c.solver_process is False


def test_ensemble_plans_on_the_mean_of_the_spectra_models_and_keeps_its_own_logs(tmp_path):
    """--ensemble: each ReLU count's model is the MeanEnsemble of RUN's and the other spectra's
    (meta: RUN's), a ReLU count missing in one spectrum is dropped, and the ensemble's episode
    log never resumes the single model's (another file, another fingerprint)."""
    import pytest
    import torch

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.experiments.spectra import load_spectrum
    from nn2mip.models.ensemble import MeanEnsemble

    rng = np.random.default_rng(1)
    save_dataset(tmp_path / "d.npz", np.cumsum(rng.normal(size=(30, 4, 8)), axis=1),
                 rng.uniform(0, 500, size=(30, 3, 4)), {"task": "push_t"})
    ds = load_dataset(tmp_path / "d.npz")
    cfg = Config(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1)
    stage_spectrum(cfg, tmp_path / "a", ds)
    torch.manual_seed(5)
    stage_polish(cfg, tmp_path / "b", ds, tmp_path / "a" / "spectrum", epochs=1)
    single = {n: m for n, m, _ in load_spectrum(tmp_path / "a" / "spectrum")}
    other = {n: m for n, m, _ in load_spectrum(tmp_path / "b" / "spectrum")}
    cfg.ensemble = (str(tmp_path / "b" / "spectrum"),)
    models = load_models(cfg, tmp_path / "a")
    assert sorted(models) == sorted(single)
    for n, (model, meta) in models.items():
        assert isinstance(model, MeanEnsemble) and meta["relu_count"] == n
        x = torch.randn(7, model.in_dim)
        torch.testing.assert_close(model(x), (single[n](x) + other[n](x)) / 2)
    assert episode_log_tag(cfg, True).startswith("_ens2-") and episode_log_tag(Config(), False) == "_noregion"
    other_pair = Config(ensemble=(str(tmp_path / "c" / "spectrum"),))
    assert episode_log_tag(other_pair, True).startswith("_ens2-") and episode_log_tag(other_pair, True) != episode_log_tag(cfg, True)
    assert fingerprint(cfg, 6, ("mip",), True) != fingerprint(Config(), 6, ("mip",), True)
    stage_spectrum(Config(hidden=(8, 8), rollout=2, schedule=(3,), epochs_initial=1, epochs_per_round=1),
                      tmp_path / "c", ds)
    counts_c = {n for n, _, _ in load_spectrum(tmp_path / "c" / "spectrum")}
    cfg.ensemble = (str(tmp_path / "c" / "spectrum"),)
    assert set(load_models(cfg, tmp_path / "a")) == set(single) & counts_c  # shared counts only
    c = config_from_args(parser().parse_args(["--ensemble", "S1,S2"]))
    assert c.ensemble == ("S1", "S2")
    from unittest import mock

    def no_shared_count(directory):  # RUN's spectrum has only 6 ReLUs, the other only 999
        return [(999, None, {})] if "other" in str(directory) else [(6, None, {})]
    with mock.patch("nn2mip.experiments.spectra.load_spectrum", no_shared_count), \
            pytest.raises(SystemExit, match="no ReLU count is in every spectrum"):
        load_models(Config(ensemble=("other/spectrum",)), tmp_path)
