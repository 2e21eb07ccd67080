"""nn2mip.experiments.push.data: stage 1: extended, region-drawn and aggregated push data, the push region fitted to it."""


import numpy as np

from nn2mip.experiments.push.cli import config_from_args, parser
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.data import region_from_data, stage_data
from nn2mip.experiments.push.train import stage_spectrum

from .conftest import pushes_near_the_t


def test_region_from_data_overrides_only_what_is_given():
    from nn2mip.data import Dataset
    from nn2mip.envs import make

    env = make("push_t")
    obs, actions, centre = pushes_near_the_t(env, episodes=20, steps=2)
    ds = Dataset(obs, actions, {"task": "push_t"})
    fitted = region_from_data(ds, env, 0.95)
    both = region_from_data(ds, env, 0.95, end_radius=25.0, max_push=30.0)
    push_only = region_from_data(ds, env, 0.95, max_push=30.0)
    assert np.all(both.end_radius == 25.0) and np.all(both.max_push == 30.0)
    assert np.allclose(both.radius, fitted.radius)
    assert np.allclose(push_only.end_radius, fitted.end_radius) and np.all(push_only.max_push == 30.0)
    # the overridden region is what the planners get: a long push is cut to max_push
    a = both.project(obs[0, 0], np.array([*(centre[0] - 40.0), *(centre[0] + 40.0)]))
    assert np.all(np.abs(a[2:] - a[:2]) <= 30.0 + 1e-9) and np.all(np.abs(a[2:] - centre[0]) <= 25.0 + 1e-9)
    assert np.max(np.abs(a[2:] - a[:2])) == 30.0  # the push bound binds, not just the end box


def test_stage_data_extends_a_dataset_with_new_pushes_only(tmp_path, monkeypatch):
    import nn2mip.envs.collect as collect_mod
    from nn2mip.data import Dataset, load_dataset, save_dataset

    rng = np.random.default_rng(1)
    base = tmp_path / "base.npz"
    save_dataset(base, rng.normal(size=(3, 11, 8)), rng.normal(size=(3, 10, 4)), {"task": "push_t", "seed": 0})
    calls = []

    def fake_collect(task, transitions, seed, **kw):
        calls.append((task, transitions, seed))
        n = transitions // 10
        return Dataset(np.full((n, 11, 8), 7.0, np.float32), np.full((n, 10, 4), 7.0, np.float32),
                       {"task": task, "seed": seed})

    monkeypatch.setattr(collect_mod, "collect", fake_collect)
    cfg = Config(transitions=50, extend_data=str(base))
    ds = stage_data(cfg, tmp_path / "run")
    assert calls == [("push_t", 20, 1)]  # only the missing 20 pushes, with another seed
    assert ds.obs.shape == (5, 11, 8) and np.all(ds.obs[3:] == 7.0)
    assert np.allclose(ds.obs[:3], load_dataset(base).obs)
    assert ds.meta["extends"]["transitions"] == 30
    assert stage_data(cfg, tmp_path / "run").obs.shape == (5, 11, 8) and len(calls) == 1  # reused
    import pytest
    with pytest.raises(SystemExit, match="already holds 30 pushes"):
        stage_data(Config(transitions=30, extend_data=str(base)), tmp_path / "run2")


def test_region_data_draws_the_new_pushes_from_the_base_data_region(tmp_path, monkeypatch):
    """--region-data: the extension is collected with the push region fitted to the base data,
    and that recorded region (not one refitted to the mixed data) is what the planners get."""
    import nn2mip.envs.collect as collect_mod
    from nn2mip.data import Dataset, load_dataset, save_dataset
    from nn2mip.envs import make

    env = make("push_t")
    obs, actions, _ = pushes_near_the_t(env, episodes=3, steps=10)
    base = save_dataset(tmp_path / "base.npz", obs, actions, {"task": "push_t", "seed": 0})
    seen = {}

    def fake_collect(task, transitions, seed, **kw):
        seen.update(kw)
        n = transitions // 10
        return Dataset(np.full((n, 11, 8), 7.0, np.float32), np.full((n, 10, 4), 7.0, np.float32),
                       {"task": task, "seed": seed})

    monkeypatch.setattr(collect_mod, "collect", fake_collect)
    cfg = Config(transitions=50, extend_data=str(base), region_data=True)
    ds = stage_data(cfg, tmp_path / "run")
    want = region_from_data(load_dataset(base), env, cfg.region_quantile, cfg.region_end_radius)
    assert np.allclose(seen["sample_region"]["radius"], want.radius)
    assert np.allclose(seen["sample_region"]["end_radius"], 25.0)
    got = region_from_data(ds, env, 0.5)  # the recorded region wins over a refit
    assert np.allclose(got.radius, want.radius) and np.allclose(got.max_push, want.max_push)
    import pytest
    with pytest.raises(SystemExit, match="give --extend-data"):
        stage_data(Config(transitions=50, region_data=True), tmp_path / "run2")
    args = parser().parse_args(["--frame", "object", "--region-data", "--extend-data", "b.npz"])
    assert config_from_args(args).frame == "object" and config_from_args(args).region_data


def test_aggregate_from_adds_the_source_planners_closed_loops_and_keeps_its_region(tmp_path):
    """--aggregate-from: the source run's data, then closed loops of its planners on its model
    and noisy branches; the push region the comparison gets is the source's."""
    import pytest

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs import make

    env = make("push_t")
    obs, actions, _ = pushes_near_the_t(env, episodes=12, steps=2)
    src = tmp_path / "src"
    src.mkdir()
    save_dataset(src / "push_t.npz", obs, actions, {"task": "push_t", "seed": 0})
    base = load_dataset(src / "push_t.npz")
    cfg = Config(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1, steps=2)
    index = stage_spectrum(cfg, src, base)
    n = index["relu_counts"][-1]
    cfg = Config(steps=2, time_limit=0.05, planners=("mppi",), full_models=(n,), aggregate_from=str(src),
                    aggregate_episodes=2, aggregate_branches=1, aggregate_noise=3.0,
                    planner_options={"mppi": {"samples": 16}})
    ds = stage_data(cfg, tmp_path / "run")
    assert ds.episodes == 12 + 2 * (1 + 2 * 1) and ds.transitions == ds.meta["transitions"]
    np.testing.assert_allclose(ds.obs[:12], base.obs, atol=1e-4)  # the source's data first, unchanged
    agg = ds.meta["aggregation"]
    assert agg["planners"] == ["mppi"] and agg["closed_loop_episodes"] == 2 and agg["branch_episodes"] == 4
    assert ds.meta["extends"]["relus"] == n
    want = region_from_data(base, env, cfg.region_quantile, cfg.region_end_radius)
    got = region_from_data(ds, env, 0.5)  # recorded: not refitted to the mixed data
    assert np.allclose(got.radius, want.radius) and np.allclose(got.max_push, want.max_push)
    assert ds.meta["aggregation_rounds"] == 1 and ds.meta["aggregation_history"] == [agg]
    # a second round on the first one's run: fresh goals, both rounds recorded
    (tmp_path / "run" / "spectrum").symlink_to(src / "spectrum", target_is_directory=True)
    cfg.aggregate_from = str(tmp_path / "run")
    ds2 = stage_data(cfg, tmp_path / "round2")
    assert ds2.episodes == ds.episodes + 2 * (1 + 2 * 1) and ds2.meta["aggregation_rounds"] == 2
    first, second = ds2.meta["aggregation_history"]
    assert first == agg and second["seed"] != first["seed"]
    np.testing.assert_allclose(ds2.obs[:ds.episodes], ds.obs, atol=1e-4)
    assert not np.allclose(ds2.obs[ds.episodes, 0], ds.obs[12, 0])  # another goal's start state
    with pytest.raises(SystemExit, match="--steps 2"):
        stage_data(Config(steps=10, aggregate_from=str(src)), tmp_path / "run2")
    with pytest.raises(SystemExit, match="no spectrum"):
        (tmp_path / "bare").mkdir()
        save_dataset(tmp_path / "bare" / "push_t.npz", obs, actions, {"task": "push_t"})
        stage_data(Config(steps=2, aggregate_from=str(tmp_path / "bare")), tmp_path / "run3")
    args = parser().parse_args(["--aggregate-from", "R", "--aggregate-episodes", "5", "--aggregate-branches", "0",
                                   "--aggregate-noise", "2"])
    c = config_from_args(args)
    assert (c.aggregate_from, c.aggregate_episodes, c.aggregate_branches, c.aggregate_noise) == ("R", 5, 0, 2.0)
