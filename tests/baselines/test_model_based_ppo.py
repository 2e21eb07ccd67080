"""Model-based PPO on CartPole: the learned-model environment and PPO inside it."""


import numpy as np
import pytest
import torch

from nn2mip.baselines.model_based_ppo import THETA_THRESHOLD, LearnedCartPoleEnv, train_model_based_ppo
from nn2mip.baselines.rl import RLBaselineError
from nn2mip.models.mlp import DynamicsMLP


def _model(history=1, seed=0):
    torch.manual_seed(seed)
    return DynamicsMLP(4, 1, hidden=[16], history=history)


@pytest.mark.parametrize("history", [1, 2])
def test_env_steps_with_the_model(history):
    model = _model(history)
    env = LearnedCartPoleEnv(model, max_steps=5)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (4,) and np.all(np.abs(obs) <= 0.05)
    states = [obs.astype(np.float64)] * history
    acts = [np.array([0.0])] * history
    for t, a in enumerate([1, 0, 1, 1, 0]):
        nxt, r, term, trunc, _ = env.step(a)
        acts = acts[1:] + [np.array([float(a)])]
        with torch.no_grad():
            expect = model.step(torch.tensor(np.array(states), dtype=torch.float32)[None],
                                torch.tensor(np.array(acts), dtype=torch.float32)[None])[0].numpy()
        np.testing.assert_allclose(nxt, expect, rtol=1e-6, atol=1e-7)  # the model's own prediction
        states = states[1:] + [nxt.astype(np.float64)]
        assert r == 1.0 and trunc == (t == 4)
        if term:
            break


def test_termination_rule_is_cartpoles():
    model = _model()
    with torch.no_grad():  # a model whose next state is always theta = 13 degrees
        for p in model.parameters():
            p.zero_()
        model.residual = False
        model.out_mean.copy_(torch.tensor([0.0, 0.0, 13 * np.pi / 180, 0.0]))
    env = LearnedCartPoleEnv(model)
    env.reset(seed=0)
    _, _, term, _, _ = env.step(0)
    assert term and 13 * np.pi / 180 > THETA_THRESHOLD


def test_bad_inputs():
    with pytest.raises(RLBaselineError, match="4 states and 1 action"):
        LearnedCartPoleEnv(DynamicsMLP(3, 1, hidden=[4]))
    env = LearnedCartPoleEnv(_model())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="0 \\(left\\) or 1"):
        env.step(2)


def test_ppo_in_the_model_then_in_the_real_env(tmp_path):
    from nn2mip.baselines.rl import evaluate_policy, load_policy

    policy = train_model_based_ppo(_model(), model_steps=256, seed=0, progress=False, real_interactions=1000,
                                   out_path=tmp_path / "mb.zip", n_epochs=2)
    info = policy.nn2mip_info
    assert info["model_steps"] == 256 and info["real_interactions"] == 1000 and info["variant"] == "model_based"
    res = evaluate_policy("cartpole", load_policy(tmp_path / "mb.zip"), episodes=2, seed=0, progress=False)
    assert res["summary"]["episodes"] == 2 and res["summary"]["length_mean"] >= 1
    assert res["meta"]["variant"] == "model_based"
