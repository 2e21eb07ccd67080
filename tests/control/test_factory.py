import numpy as np
import pytest
import torch

from nn2mip.control import MIPPlanner
from nn2mip.control.factory import WithFeatures, make_planner, planner_setup
from nn2mip.control.toy import point_mass_env, pwa_model
from nn2mip.errors import Nn2mipError

META = {"obs_dim": 1, "action_dim": 1, "history": 1, "action_low": [-1.0], "action_high": [1.0],
        "data_ranges": {"obs_min": [-2.0], "obs_max": [2.0], "action_min": [-1.0], "action_max": [1.0]}}


def test_setup_from_checkpoint_meta():
    s = planner_setup(META, margin=0.25)
    assert s["state_dim"] == 1 and s["history"] == 1 and s["action_values"] is None
    np.testing.assert_allclose(s["state_bounds"][0], [-3.0])  # 2 - 0.25 * 4
    np.testing.assert_allclose(s["data_box"][1], [2.0])


def test_every_planner_by_name_and_trust_region():
    s = planner_setup(META)
    for name in ("mip", "mppi", "cem", "gd", "random"):
        p = make_planner(name, pwa_model(), s, horizon=2, time_limit=0.05)
        assert p.plan((np.array([[0.0]]), np.zeros((0, 1))), [1.0]).shape == (2, 1)
        if name != "mip":
            assert p.time_budget == 0.05
    p = make_planner("mip", pwa_model(), s, horizon=2, trust_region=True)
    assert isinstance(p, MIPPlanner) and p.trust_region[1].tolist() == [2.0]
    with pytest.raises(Nn2mipError, match="unknown planner"):
        make_planner("ppo", pwa_model(), s, horizon=2)


def test_mip_without_bounds_names_the_fix():
    s = planner_setup({"obs_dim": 1, "action_dim": 1})
    with pytest.raises(Nn2mipError, match="data_ranges"):
        make_planner("mip", pwa_model(), s, horizon=2)


def test_env_observation_space_fallback_warns():
    class Space:
        low, high = np.array([-5.0, -5.0]), np.array([5.0, 5.0])

    env = point_mass_env()
    env.observation_space = Space()
    with pytest.warns(UserWarning, match="observation space"):
        s = planner_setup({}, env)
    assert s["state_bounds_source"] == "env observation space" and s["action_dim"] == 2


def test_with_features_binds_the_second_argument():
    class Needs(torch.nn.Module):
        def forward(self, x, features=None):
            return x[:, :1] + features.sum()

    m = WithFeatures(Needs(), np.ones((2, 3)))
    assert m(torch.zeros(4, 2)).tolist() == [[6.0]] * 4


def test_cost_from_a_json_dict_reaches_every_planner():
    from nn2mip.control import Cost

    s = planner_setup(META)
    spec = {"norm": "l1", "action_weight": 0.5, "action_diff": [[0, 0]]}  # |u0 - u0| = 0: a valid pair
    for name in ("mip", "mppi"):
        p = make_planner(name, pwa_model(), s, horizon=2, time_limit=0.05, cost={"norm": "linf", "action_weight": 0.5})
        assert p.cost == Cost("linf", action_weight=0.5)
    assert make_planner("mppi", pwa_model(), s, horizon=2, cost=spec).cost.action_diff == ((0, 0),)
    with pytest.raises(Nn2mipError, match="unknown cost field.*action_wieght"):
        make_planner("mppi", pwa_model(), s, horizon=2, cost={"action_wieght": 1.0})


def test_warm_planner_spec_is_built_on_the_same_model_and_checked():
    """A ``warm_planner`` dict (what a worker process can take) becomes that sampler with its
    options and time limit; a spec without a name or a time limit is refused."""
    s = planner_setup(META)
    p = make_planner("mip", pwa_model(), s, horizon=2, time_limit=0.3, seed=3,
                     warm_planner={"name": "mppi", "time_limit": 0.05, "samples": 32})
    assert p.warm_planner.samples == 32 and p.warm_planner.time_budget == 0.05
    assert p.plan((np.array([[0.0]]), np.zeros((0, 1))), [1.0]).shape == (2, 1)
    with pytest.raises(Nn2mipError, match="'name' and 'time_limit'"):
        make_planner("mip", pwa_model(), s, horizon=2, warm_planner={"name": "mppi"})
