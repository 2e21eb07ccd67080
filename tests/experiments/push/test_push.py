"""nn2mip.experiments.push: the closed-loop stage machinery on a toy system (planners built
from the config's options, goal-by-goal resume of an episode log, compact MIP step stats), the
data, training, diagnosis and summary stages and the command line."""

import json

import numpy as np

from nn2mip.control.toy import point_mass_env, point_mass_model
from nn2mip.experiments.push.cli import config_from_args, parser
from nn2mip.experiments.push.compare import episode_log_tag, fingerprint, mip_step_stats, run_model
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.data import region_from_data, stage_data
from nn2mip.experiments.push.diagnose import diagnose, spearman, stage_diagnose
from nn2mip.experiments.push.planners import build_planners, close_planners, load_models
from nn2mip.experiments.push.records import jsonable
from nn2mip.experiments.push.summarize import add_paired, summarize_levers
from nn2mip.experiments.push.train import stage_polish, stage_spectrum
from nn2mip.experiments.stats import paired


def _setup(env):
    return {"state_dim": env.obs_dim, "action_dim": env.action_dim, "history": 1,
            "action_low": env.action_low, "action_high": env.action_high, "action_values": None,
            "state_bounds": (env.state_low - 1.0, env.state_high + 1.0)}


def _pushes_near_the_t(env, episodes, steps, seed=0):
    """Observations jittered around one T pose and pushes starting within 50 of its centre,
    up to 80 long: ``(obs (E, T+1, 8), actions (E, T, 4), centres (E*T, 2))``."""
    rng = np.random.default_rng(seed)
    obs = (np.tile(np.asarray(env.reset(seed=0)[0], float)[None, None], (episodes, steps + 1, 1))
           + rng.normal(0, 1, (episodes, steps + 1, 8)))
    centre = obs[:, :-1].reshape(-1, 8) @ env.center_map()[0].T
    start = centre + rng.uniform(-50, 50, centre.shape)
    actions = np.concatenate([start, start + rng.uniform(-80, 80, start.shape)], -1).reshape(episodes, steps, 4)
    return obs, actions, centre


def _cfg(episodes, solver_process=False):
    return Config(episodes=episodes, steps=2, horizon=2, time_limit=0.2, planners=("mip", "mppi"),
                     planner_options={"mppi": {"samples": 64}, "mip": {"warm_planner": "mppi", "warm_time": 0.05}},
                     solver_process=solver_process)


def test_planners_take_the_config_options_and_the_mip_its_warm_sampler():
    env = point_mass_env()
    ps = build_planners(_cfg(1), ("mip", "mppi"), point_mass_model(), _setup(env), None)
    assert ps["mppi"].samples == 64 and ps["mppi"].time_budget == 0.2
    assert ps["mip"].warm_planner.samples == 64 and ps["mip"].warm_planner.time_budget == 0.05
    assert ps["mip"].time_limit == 0.2


def test_the_mip_plans_in_a_worker_process_by_default_and_is_closed_after_the_run(tmp_path):
    from nn2mip.control.isolated import IsolatedPlanner

    assert Config().solver_process is True
    env, cfg = point_mass_env(), _cfg(1, solver_process=True)
    ps = build_planners(cfg, ("mip", "mppi"), point_mass_model(), _setup(env), None)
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
    assert fingerprint(cfg, 0, ("mip",), False) == fingerprint(_cfg(1), 0, ("mip",), False)
    c = config_from_args(parser().parse_args(["--no-solver-process"]))
    assert c.solver_process is False


def test_run_model_resumes_goal_by_goal(tmp_path):
    env, log = point_mass_env(), tmp_path / "episodes.json"
    cfg = _cfg(1)
    fp = fingerprint(cfg, 0, ("mip", "mppi"), False)
    ps = build_planners(cfg, ("mip", "mppi"), point_mass_model(), _setup(env), None)
    first = run_model(cfg, env, ps, log, fp)
    assert all(len(first["planners"][n]["episodes"]) == 1 for n in ps)
    saved = json.loads(log.read_text())
    cfg2 = _cfg(2)
    second = run_model(cfg2, env, ps, log, fp)  # same fingerprint: goal 1 kept, goal 2 run
    for n in ps:
        eps = second["planners"][n]["episodes"]
        assert len(eps) == 2 and eps[0] == saved["planners"][n]["episodes"][0]
        assert eps[1]["seed"] == 1000 + cfg2.seed + 1
    other = fingerprint(Config(**{**vars(cfg2), "horizon": 3}), 0, ("mip", "mppi"), False)
    before = log.read_text()
    third = run_model(_cfg(1), env, ps, log, other)  # another config: starts afresh ...
    assert len(third["planners"]["mip"]["episodes"]) == 1
    aside = list(tmp_path.glob("episodes.replaced-*.json"))  # ... and the other protocol's log is kept
    assert len(aside) == 1 and aside[0].read_text() == before
    assert json.loads(log.read_text())["meta"] == other
    stats = mip_step_stats(second["planners"]["mip"]["episodes"])
    assert stats["steps"] == 4 and 0.0 <= stats["optimal_fraction"] <= 1.0
    assert stats["binaries_median"] is not None and np.isfinite(stats["step_seconds_median"])


def test_paired_ratio_interval_and_targets():
    fd = {"mip": [10.0, 20.0, 30.0, 40.0], "mppi": [20.0, 40.0, 60.0, 80.0]}
    p = paired(fd, "mip", "mppi", boot=200)
    assert p["ratio_mppi_over_mip"] == 2.0 and p["ratio_ci95"] == [2.0, 2.0] and p["mip_closer_fraction"] == 1.0
    result = {"config": {"horizon": 2, "time_limit": 1.0}, "models": {
        "24": {"summary": {"mip": {"distance_mean": 25.0}, "mppi": {"distance_mean": 50.0}},
               "final_distances": fd, "ratio_mppi_over_mip": 2.0,
               "mip_steps": {"steps": 8, "optimal_fraction": 0.25, "step_seconds_median": 0.9}},
        "35": {"summary": {"mip": {"distance_mean": 30.0}, "mppi": {"distance_mean": 33.0}},
               "final_distances": {"mip": [30.0], "mppi": [33.0]}, "ratio_mppi_over_mip": 1.1,
               "mip_steps": {"steps": 8, "optimal_fraction": 0.0, "step_seconds_median": 1.0}}}}
    t = add_paired(result)["targets"]
    assert t["best_model_relus"] == 24 and t["two_x_met"] and t["mip_optimal_fraction_le24"] == 0.25
    assert set(t["mip_step_seconds_median_le24"]) == {"24"}


def test_command_line_options_reach_the_config():
    args = parser().parse_args([
        "--horizon", "3", "--time-limit", "2", "--warm-time", "0.4", "--hidden", "256,256,256",
        "--schedule", "36,24,18", "--transitions", "100000", "--extend-data", "base.npz", "--batch-size", "256",
        "--max-push", "60", "--region-quantile", "0.8", "--planner-options", '{"mppi": {"noise": 0.1}, "cem": {"elites": 9}}'])
    cfg = config_from_args(args)
    assert (cfg.horizon, cfg.time_limit, cfg.hidden, cfg.schedule) == (3, 2.0, (256, 256, 256), (36, 24, 18))
    assert (cfg.transitions, cfg.extend_data, cfg.batch_size) == (100000, "base.npz", 256)
    assert (cfg.region_max_push, cfg.region_quantile) == (60.0, 0.8)
    # merged into the tuned options, not replacing them; the MIP keeps its warm-start planner
    assert cfg.planner_options["mppi"] == {"noise": 0.1, "temperature": 0.01, "samples": 1000}
    assert cfg.planner_options["mip"] == {"warm_planner": "mppi", "warm_time": 0.4}
    assert cfg.planner_options["cem"] == {"elites": 9}
    default = config_from_args(parser().parse_args([]))
    assert default == Config()  # no option given: the committed protocol, unchanged
    # a new option changes the resume fingerprint only when set (old logs still resume)
    assert "region_max_push" not in fingerprint(default, 24, ("mip",), True)
    assert fingerprint(cfg, 24, ("mip",), True)["region_max_push"] == 60.0


def test_region_from_data_overrides_only_what_is_given():
    from nn2mip.data import Dataset
    from nn2mip.envs import make

    env = make("push_t")
    obs, actions, centre = _pushes_near_the_t(env, episodes=20, steps=2)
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


def test_diagnose_replays_the_logged_pushes_and_scores_the_model_on_them():
    import torch

    from nn2mip.envs import make

    class NoMotion(torch.nn.Module):  # predicts that no push moves the T
        def forward(self, x):
            return x[..., :8]

    env = make("push_t")
    episodes, moved = [], []
    for seed in (3, 4):
        obs, _ = env.reset(seed=seed)
        goal = env.sample_goal(np.random.default_rng(seed))
        env.set_goal(goal)
        rng, steps = np.random.default_rng(seed), []
        for _ in range(3):
            a = env.sample_action(rng)
            nxt = env.step(a)[0]
            moved.append(np.linalg.norm((np.asarray(nxt) - obs).reshape(4, 2), axis=1).mean())
            steps.append({"action": list(map(float, a))})
            obs = np.asarray(nxt, float)
        episodes.append({"seed": seed, "goal": list(map(float, goal)), "steps": steps, "final_obs": list(obs)})
    out = diagnose(env, NoMotion(), {"p": {"episodes": episodes}}, reference=NoMotion())["p"]
    assert out["pushes"] == 6 and out["replay_mismatch"] < 1e-9  # the replay reproduces the logged states
    assert np.isclose(out["one_step_error_mean"], np.mean(moved))  # error of "no motion" = the real motion
    assert np.isclose(out["reference_one_step_error_mean"], out["one_step_error_mean"])
    assert out["predicted_gain_mean"] == 0.0 and np.isclose(out["stuck_fraction"], np.mean(np.array(moved) < 1.0))
    assert max(moved) > 1.0  # the random pushes do move the T, so the test can fail
    assert out["member_disagreement_mean"] is None and out["spearman_disagreement_vs_error"] is None
    assert out["spearman_reference_gap_vs_error"] is None  # model == reference: the gap is 0 on every push


def test_diagnose_reports_the_members_disagreement_and_how_it_ranks_the_error():
    import torch

    from nn2mip.envs import make

    class Offset(torch.nn.Module):  # "no motion" plus scale * the push's first action coordinate
        def __init__(self, scale):
            super().__init__()
            self.scale = scale

        def forward(self, x):
            return x[..., :8] + self.scale * x[..., 8:9]

    class Pair(torch.nn.Module):  # a two-member mean, as MeanEnsemble predicts
        def __init__(self):
            super().__init__()
            self.members = torch.nn.ModuleList([Offset(0.0), Offset(0.1)])

        def forward(self, x):
            return torch.stack([m(x) for m in self.members]).mean(0)

    env = make("push_t")
    obs, _ = env.reset(seed=5)
    goal = env.sample_goal(np.random.default_rng(5))
    rng = np.random.default_rng(5)
    actions = [env.sample_action(rng) for _ in range(6)]
    env.set_goal(goal)
    for a in actions:
        obs = env.step(a)[0]
    episodes = [{"seed": 5, "goal": list(map(float, goal)), "steps": [{"action": list(map(float, a))} for a in actions],
                 "final_obs": list(map(float, obs))}]
    out = diagnose(env, Pair(), {"p": {"episodes": episodes}}, reference=Offset(0.0))["p"]
    # each member is 0.05 * a0 from the mean in x and y: sqrt(2) * 0.05 * |a0| px
    expected = np.mean([np.sqrt(2) * 0.05 * abs(a[0]) for a in actions])
    assert np.isclose(out["member_disagreement_mean"], expected, rtol=1e-5) and expected > 0
    rho = out["spearman_disagreement_vs_error"]
    assert rho is not None and -1.0 <= rho <= 1.0
    # the reference (member 0) is 0.05 * a0 * sqrt(2) from the mean too: the same ranking as the disagreement
    assert np.isclose(out["spearman_reference_gap_vs_error"], rho)
    errors = out["other_one_step_error_means"]  # each member's own error on the same pushes
    assert set(errors) == {"member0", "member1"} and errors["member0"] != errors["member1"]
    zero = diagnose(env, Offset(0.0), {"p": {"episodes": episodes}}, others={"zero": Offset(0.0)})["p"]
    assert np.isclose(zero["other_one_step_error_means"]["zero"], zero["one_step_error_mean"])
    assert np.isclose(errors["member0"], zero["one_step_error_mean"])


def test_spearman_ranks_monotone_and_reversed_orders_and_refuses_constants():
    x = np.array([3.0, 1.0, 2.0, 10.0])
    assert np.isclose(spearman(x, np.exp(x)), 1.0)
    assert np.isclose(spearman(x, -x), -1.0)
    assert spearman(x, np.ones(4)) is None and spearman(x, [1.0, np.nan, 2.0, 3.0]) is None


def test_summarize_levers_tabulates_paired_ratios_of_several_runs(tmp_path):
    def run(name, mip, mppi, horizon, **extra):
        p = tmp_path / name / "comparison.json"
        p.parent.mkdir()
        p.write_text(json.dumps({"config": {**jsonable(vars(Config(horizon=horizon)))}, **extra, "models": {
            "24": {"final_distances": {"mip": mip, "mppi": mppi}, "mip_steps": {"optimal_fraction": 0.5}},
            "18": {"final_distances": {"mppi": mppi}}}}))  # no MIP here: no row
        return p

    paths = [run("a", [10.0, 20.0], [20.0, 40.0], 2), run("b", [10.0, 30.0], [10.0, 30.0], 3, data={
        "transitions": 125880, "aggregation_rounds": 2}, spectrum={"polished_from": "runs/x/spectrum",
                                                                   "ensemble": ["s1", "s2"]})]
    res = summarize_levers(paths, tmp_path / "out")
    assert [(r["run"], r["relus"], r["horizon"]) for r in res["rows"]] == [("a", 24, 2), ("b", 24, 3)]
    assert [(r["aggregation_rounds"], r["polished"], r["ensemble"]) for r in res["rows"]] == [(0, False, 1),
                                                                                              (2, True, 3)]
    assert res["rows"][0]["ratio_mppi_over_mip"] == 2.0 and res["rows"][1]["ratio_mppi_over_mip"] == 1.0
    assert res["rows"][0]["mip_optimal_fraction"] == 0.5
    assert (tmp_path / "out" / "levers.png").stat().st_size > 0
    assert json.loads((tmp_path / "out" / "levers.json").read_text())["rows"] == res["rows"]


def test_stage_polish_trains_the_sparse_models_on_and_keeps_their_units(tmp_path):
    import torch

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.experiments.spectra import load_spectrum
    from nn2mip.sparsify.gates import gates_of

    rng = np.random.default_rng(0)
    obs = np.cumsum(rng.normal(size=(40, 6, 8)), axis=1)
    actions = rng.uniform(0, 500, size=(40, 5, 4))
    save_dataset(tmp_path / "d.npz", obs, actions, {"task": "push_t"})
    ds = load_dataset(tmp_path / "d.npz")
    cfg = Config(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1)
    stage_spectrum(cfg, tmp_path / "src", ds)
    index = stage_polish(cfg, tmp_path / "dst", ds, tmp_path / "src" / "spectrum", epochs=2)
    src, dst = load_spectrum(tmp_path / "src" / "spectrum"), load_spectrum(tmp_path / "dst" / "spectrum")
    assert [n for n, _, _ in dst] == [n for n, _, _ in src] and index["relu_counts"] == [n for n, _, _ in src]
    (_, full0, _), (_, sp0, _) = src
    (_, full1, _), (_, sp1, _) = dst
    assert all(torch.equal(a, b) for a, b in zip(full0.state_dict().values(), full1.state_dict().values()))
    assert not all(torch.equal(a, b) for a, b in zip(sp0.state_dict().values(), sp1.state_dict().values()))
    kinds = [g.eval_kinds().tolist() for _, g in gates_of(sp0)]
    kinds1 = [g.eval_kinds().tolist() for _, g in gates_of(sp1)]
    assert kinds == kinds1  # same ReLUs: the MIP keeps its size
    rounds = index["meta"]["rounds"]
    assert rounds[0]["val_error_before"] == rounds[0]["val_error_after"]  # the full model is not trained
    assert np.isfinite(rounds[1]["val_error_after"])


def test_region_data_draws_the_new_pushes_from_the_base_data_region(tmp_path, monkeypatch):
    """--region-data: the extension is collected with the push region fitted to the base data,
    and that recorded region (not one refitted to the mixed data) is what the planners get."""
    import nn2mip.envs.collect as collect_mod
    from nn2mip.data import Dataset, load_dataset, save_dataset
    from nn2mip.envs import make

    env = make("push_t")
    obs, actions, _ = _pushes_near_the_t(env, episodes=3, steps=10)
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


def test_object_frame_spectrum_models_read_the_object_frame(tmp_path):
    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import load_spectrum

    rng = np.random.default_rng(0)
    obs = 250 + np.cumsum(rng.normal(size=(30, 6, 8)), axis=1)
    save_dataset(tmp_path / "d.npz", obs, rng.uniform(0, 500, size=(30, 5, 4)), {"task": "push_t"})
    cfg = Config(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1, frame="object")
    stage_spectrum(cfg, tmp_path / "run", load_dataset(tmp_path / "d.npz"))
    P = make("push_t").object_frame_map(1)
    for _, model, _ in load_spectrum(tmp_path / "run" / "spectrum"):
        np.testing.assert_allclose(model.input_map.numpy(), P, atol=1e-7)


def test_aggregate_from_adds_the_source_planners_closed_loops_and_keeps_its_region(tmp_path):
    """--aggregate-from: the source run's data, then closed loops of its planners on its model
    and noisy branches; the push region the comparison gets is the source's."""
    import pytest

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs import make

    env = make("push_t")
    obs, actions, _ = _pushes_near_the_t(env, episodes=12, steps=2)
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


def test_train_seed_trains_an_independent_model_on_the_same_data_and_keeps_the_goals(tmp_path):
    import torch

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.experiments.spectra import load_spectrum

    rng = np.random.default_rng(2)
    save_dataset(tmp_path / "d.npz", np.cumsum(rng.normal(size=(30, 4, 8)), axis=1),
                 rng.uniform(0, 500, size=(30, 3, 4)), {"task": "push_t"})
    ds = load_dataset(tmp_path / "d.npz")
    small = dict(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1)
    for name, seed in (("a", None), ("b", 0), ("c", 3)):
        stage_spectrum(Config(train_seed=seed, **small), tmp_path / name, ds)
    full = {name: load_spectrum(tmp_path / name / "spectrum")[0][1].state_dict() for name in "abc"}
    assert all(torch.equal(full["a"][k], full["b"][k]) for k in full["a"])  # None: the run's seed, 0
    assert not all(torch.equal(full["a"][k], full["c"][k]) for k in full["a"])
    c = config_from_args(parser().parse_args(["--train-seed", "3"]))
    assert c.train_seed == 3 and c.seed == 0
    assert fingerprint(c, 24, ("mip",), True) == fingerprint(Config(), 24, ("mip",), True)  # same goals


def test_diagnose_replays_only_its_own_protocols_log_unless_given_one(tmp_path):
    import pytest

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs import make

    rng = np.random.default_rng(3)
    save_dataset(tmp_path / "d.npz", np.cumsum(rng.normal(size=(30, 4, 8)), axis=1),
                 rng.uniform(0, 500, size=(30, 3, 4)), {"task": "push_t"})
    cfg = Config(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1, models=(6,),
                    full_models=(6,), planners=("mip", "mppi"), horizon=2)
    run = tmp_path / "run"
    stage_spectrum(cfg, run, load_dataset(tmp_path / "d.npz"))
    relus = min(load_models(cfg, run))  # the sparse model (the spectrum's other one is the full model)
    cfg.models = cfg.full_models = (relus,)
    env = make("push_t")
    obs, _ = env.reset(seed=1000)
    goal = env.sample_goal(np.random.default_rng(0))
    env.set_goal(goal)
    steps = []
    for _ in range(2):
        a = env.sample_action(rng)
        obs = env.step(a)[0]
        steps.append({"action": list(map(float, a))})
    episode = {"seed": 1000, "goal": list(map(float, goal)), "steps": steps, "final_obs": list(map(float, obs))}
    log = run / f"episodes_relu{relus}_h2.json"
    log.write_text(json.dumps({"meta": fingerprint(cfg, relus, ("mip",), True),
                               "planners": {"mip": {"episodes": [episode]}}}))
    res = stage_diagnose(cfg, run, tmp_path / "out")
    assert res["models"][str(relus)]["mip"]["pushes"] == 2 and res["logs"][str(relus)]["path"] == str(log)
    assert (tmp_path / "out" / "model_error.json").exists()
    other = Config(**{**vars(cfg), "time_limit": 3.0})
    with pytest.raises(SystemExit, match="another protocol's episodes .*time_limit"):
        stage_diagnose(other, run, tmp_path / "out2")
    res = stage_diagnose(other, run, tmp_path / "out3", episodes_log=log)  # replayed as asked
    assert res["models"][str(relus)]["mip"]["pushes"] == 2
    with pytest.raises(SystemExit, match="one --models count"):
        stage_diagnose(Config(**{**vars(cfg), "models": (relus, relus)}), run, tmp_path / "o4",
                          episodes_log=log)
