import numpy as np
import pytest
from PIL import Image

from nn2mip.control.mpc import run_episode
from nn2mip.control.plot import plot_episode, save_gif
from nn2mip.control.sampling import MPPI
from nn2mip.control.toy import pwa_env


def test_plot_and_gif(tmp_path):
    env = pwa_env(start=[-1.0])
    ep = run_episode(env, MPPI(env.dynamics, horizon=2, state_dim=1, action_dim=1, samples=20, iterations=1),
                     goal=[1.0], steps=3, seed=0)
    plot_episode(ep, tmp_path / "ep.png")
    assert Image.open(tmp_path / "ep.png").size[0] > 100
    with pytest.raises(FileExistsError):
        plot_episode(ep, tmp_path / "ep.png")
    frames = [np.full((8, 8, 3), 40 * k, np.uint8) for k in range(4)]
    save_gif(frames, tmp_path / "ep.gif")
    assert Image.open(tmp_path / "ep.gif").n_frames == 4
    with pytest.raises(ValueError, match="no frames"):
        save_gif([None], tmp_path / "empty.gif")
