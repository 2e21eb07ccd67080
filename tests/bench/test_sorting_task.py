"""bench/sorting_task.py: the sorting problems' MIP with the push region, exact against the GNN."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def task_mod(load_bench):
    return load_bench("sorting_task")


def _compile(task, H, y0, goal):
    import nn2mip

    prog = nn2mip.compile(task.model, horizon=H, state_dim=2 * task.n_objects, action_dim=4,
                          state_bounds=task.state_bounds, action_bounds=task.action_bounds, initial=y0,
                          n_objects=task.n_objects)
    prog.minimize_distance(goal, norm="l1")
    return prog


@pytest.mark.parametrize("H", [1, 2])
def test_region_mip_is_exact_and_its_plan_pushes_at_an_object(task_mod, small_sorting_task, H):
    """With the region added (rows surviving the rebuild from the start), the MIP's optimum is
    the torch cost of its plan, the plan lies in the region along its own predicted scenes,
    and the region constrains: the optimum is no better than without it."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.rollout import evaluate, predict

    task = small_sorting_task(2)
    y0, goal = task.problems[0]
    prog = _compile(task, H, y0, goal)
    task_mod.add_region(prog, task.region, y0)
    assert prog.model.num_int >= H * task.n_objects  # the selector binaries are there after the rebuild
    sol = prog.solve(time_limit=60)
    assert sol.status == "optimal"
    plan = np.asarray(sol.actions, float).reshape(H, 4)
    hist = (y0[None], np.zeros((0, 4)))
    assert evaluate(task.model, *hist, plan[None], Cost("l1"), goal)[0] == pytest.approx(sol.objective, rel=1e-6,
                                                                                           abs=1e-6)
    assert np.max(task.region.violation(predict(task.model, *hist, plan)[:-1], plan)) <= 1e-5
    free = _compile(task, H, y0, goal).solve(time_limit=60)
    assert free.status == "optimal" and free.objective <= sol.objective + 1e-6


def test_setup_lowers_for_the_task_objects(small_sorting_task):
    task = small_sorting_task(2)
    s = task.setup()
    assert s["state_dim"] == 4 and s["action_dim"] == 4 and s["history"] == 1
    assert s["model_options"] == {"n_objects": 2}


def test_unknown_object_count_is_a_clear_error(task_mod):
    from nn2mip.errors import Nn2mipError

    with pytest.raises(Nn2mipError, match="n_objects must be one of"):
        task_mod.sorting_task(5, problems=1)


@pytest.mark.slow
def test_quick_task_trains_an_8_relu_gnn_with_problems_in_bounds(task_mod, tmp_path):
    task = task_mod.sorting_task(3, problems=4, quick=True, work=str(tmp_path))
    assert task.relus <= 8 and task.n_objects == 3 and len(task.problems) == 4
    lo, hi = task.state_bounds
    for y0, goal in task.problems:
        assert y0.shape == goal.shape == (6,)
        assert np.all(y0 >= lo) and np.all(y0 <= hi)
    assert len({tuple(np.round(y0, 6)) for y0, _ in task.problems}) == 4  # distinct start scenes
