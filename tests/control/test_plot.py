import numpy as np
import pytest
from PIL import Image

from nn2mip.control.mpc import run_episode
from nn2mip.control.plot import frame_indices, plot_episode, plot_frames, save_gif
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


def test_frame_indices_spread_from_start_to_final():
    assert frame_indices(11, 4) == [0, 3, 7, 10]
    assert frame_indices(3, 4) == [0, 1, 2]  # a short episode: every frame once
    assert frame_indices(1, 3) == [0]
    with pytest.raises(ValueError, match="no frames"):
        frame_indices(0, 3)
    with pytest.raises(ValueError, match="panels"):
        frame_indices(5, 1)


def test_plot_frames(tmp_path):
    frames = [np.full((16, 16, 3), 20 * k, np.uint8) for k in range(6)]
    shown = plot_frames(frames, tmp_path / "f.png", distances=[5, 4, 3, 2, 1, 0.5], panels=3, title="t", note="n")
    assert shown == [0, 2, 5]  # round(2.5) is 2 (banker's rounding in Python)
    assert Image.open(tmp_path / "f.png").size[0] > 300
    with pytest.raises(FileExistsError):
        plot_frames(frames, tmp_path / "f.png")
    plot_frames(frames, tmp_path / "f.png", force=True)  # no distances: frames only
    with pytest.raises(ValueError, match="one per frame"):
        plot_frames(frames, tmp_path / "g.png", distances=[1.0, 2.0])
