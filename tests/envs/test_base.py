"""TaskEnv's action checks and the numpy rasteriser."""

import numpy as np
import pytest

from nn2mip.envs import make
from nn2mip.envs.base import Canvas
from nn2mip.envs.push_t import PushTEnv


@pytest.fixture(scope="module")
def env():
    e = PushTEnv()
    e.reset(seed=0)
    return e


@pytest.mark.parametrize("action, words", [
    ([np.nan, 1, 2, 3], "NaN"),
    ([0, 1, np.inf, 3], "NaN or infinite"),
    ([0, 1, 2], "shape"),
    ([0, 1, 600, 3], "outside the action space"),
    ([-5, 1, 2, 3], "outside the action space"),
])
def test_bad_actions_raise_a_clear_value_error(env, action, words):
    with pytest.raises(ValueError, match=words):
        env.step(action)


def test_round_off_overshoot_is_clipped(env):
    a = env.check_action([500 + 1e-7, -1e-7, 10, 10])
    assert a[0] == 500.0 and a[1] == 0.0


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        PushTEnv().step([0, 0, 1, 1])


def test_canvas_fills_polygon_and_disc_where_they_are():
    c = Canvas(100, 100.0)
    c.polygon([(10, 10), (30, 10), (30, 30), (10, 30)], (255, 0, 0))  # clockwise or not: both work
    c.disc((70, 70), 5, (0, 0, 255))
    img = c.image
    # y points up: workspace (20, 20) is image row 100 - 20 = 80
    assert tuple(img[80, 20]) == (255, 0, 0)
    assert tuple(img[30, 70]) == (0, 0, 255)
    assert tuple(img[50, 50]) == (245, 245, 245)
    c2 = Canvas(100, 100.0)
    c2.polygon([(10, 30), (30, 30), (30, 10), (10, 10)], (255, 0, 0))
    assert np.array_equal(c2.image[:, :50], img[:, :50])


@pytest.mark.parametrize("name", ["push_t", "sorting", "rope", "cartpole", "reacher"])
def test_gymnasium_env_checker_passes(name):
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice only (normalised action boxes, infinite obs bounds)
        check_env(make(name), skip_render_check=False)
