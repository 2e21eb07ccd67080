import numpy as np
import torch

from nn2mip.control.toy import pwa_env, pwa_model


def _pwa(y, u):
    return y + u - 0.5 * max(y - 1, 0) + 0.3 * max(-y - 1, 0)


def test_pwa_model_is_exact():
    net = pwa_model()
    rng = np.random.default_rng(1)
    for y, u in rng.uniform(-3, 3, (50, 2)):
        assert net(torch.tensor([[y, u]], dtype=torch.float64)).item() == _pwa(y, u) or \
            abs(net(torch.tensor([[y, u]], dtype=torch.float64)).item() - _pwa(y, u)) < 1e-12


def test_env_step_follows_model_and_clips_action():
    env = pwa_env(start=[2.0])
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step([5.0])  # clipped to 1
    assert obs[0] == _pwa(2.0, 1.0)
    m = env.metrics(obs, [obs[0] + 0.05])
    assert m["success"] and abs(m["distance"] - 0.05) < 1e-12
