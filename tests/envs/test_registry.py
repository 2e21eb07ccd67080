"""Task registry: names, aliases, and errors that name the problem."""

import pytest

from nn2mip.envs import make, spec, task_names
from nn2mip.envs.registry import TaskParameterError
from nn2mip.errors import RegistryError


def test_all_tasks_build_with_their_dims():
    dims = {"push_t": (8, 4), "sorting": (4, 4), "rope": (8, 4), "cartpole": (4, 1), "reacher": (10, 2),
            "push_t_obstacles": (8, 4)}
    assert set(task_names()) == set(dims)
    for name, (o, a) in dims.items():
        env = make(name)
        assert (env.obs_dim, env.action_dim) == (o, a), name
        assert env.action_low.shape == env.action_high.shape == (a,)


def test_aliases_and_paper_sizes():
    assert spec("pushing").name == "push_t"
    assert spec("push_t").transitions == 50_000
    assert spec("sorting").transitions == 150_000 and spec("sorting").defaults["n_per_color"] == 1
    assert spec("rope").transitions == 60_000


def test_unknown_task_and_parameter_are_named():
    with pytest.raises(RegistryError, match="unknown task 'nope'.*push_t"):
        make("nope")
    with pytest.raises(TaskParameterError, match="no parameter.*colours.*n_colors"):
        make("sorting", colours=3)
