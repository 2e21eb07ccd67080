"""nn2mip.experiments.push.diagnose: --diagnose: the logged pushes replayed and scored, the members' disagreement, the log's protocol."""

import json

import numpy as np

from nn2mip.experiments.push.compare import fingerprint
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.diagnose import diagnose, spearman, stage_diagnose
from nn2mip.experiments.push.planners import load_models
from nn2mip.experiments.push.train import stage_spectrum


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
