import time

import numpy as np
import pytest
import torch

from nn2mip.control.costs import Cost
from nn2mip.control.gd import GradientDescent
from nn2mip.control.rollout import evaluate
from nn2mip.control.sampling import CEM, MPPI, RandomShooting
from nn2mip.control.toy import point_mass_model, pwa_model

H = 4
HIST = (np.array([[-2.5]]), np.zeros((0, 1)))
GOAL = [1.5]
FAST = {"mppi": dict(samples=200, iterations=4), "cem": dict(samples=200, elites=20, iterations=4),
        "gd": dict(restarts=4, steps=30), "random": dict(samples=200)}
CLASSES = {"mppi": MPPI, "cem": CEM, "gd": GradientDescent, "random": RandomShooting}


def make(name, model=None, **kw):
    kw = {**dict(horizon=H, state_dim=1, action_dim=1, seed=0, cost=Cost("l1")), **FAST[name], **kw}
    return CLASSES[name](model if model is not None else pwa_model(), **kw)


def random_cost(model, n=200, values=None):
    rng = np.random.default_rng(0)
    plans = rng.uniform(-1, 1, (n, H, 1)) if values is None else rng.choice(values, (n, H, 1))
    return evaluate(model, *HIST, plans, Cost("l1"), GOAL)


@pytest.mark.parametrize("name", ["mppi", "cem", "gd"])
def test_optimisers_beat_random_actions(name):
    model = pwa_model()
    plan = make(name).plan(HIST, GOAL)
    c = evaluate(model, *HIST, plan[None], Cost("l1"), GOAL)[0]
    rand = random_cost(model)
    assert c < np.percentile(rand, 5), (c, np.percentile(rand, 5))
    assert np.all(plan >= -1) and np.all(plan <= 1)


@pytest.mark.parametrize("name", ["mppi", "cem", "gd", "random"])
def test_seeded_and_reported(name):
    a = make(name).plan(HIST, GOAL)
    p = make(name)
    b = p.plan(HIST, GOAL)
    np.testing.assert_array_equal(a, b)
    st = p.last_stats
    assert st["planner"] == name and st["seconds"] > 0
    assert st["objective"] == pytest.approx(evaluate(pwa_model(), *HIST, b[None], Cost("l1"), GOAL)[0], rel=1e-6)


@pytest.mark.parametrize("name", ["mppi", "cem", "gd", "random"])
def test_time_budget_is_spent_not_exceeded_much(name):
    p = make(name, time_budget=0.15)
    t0 = time.perf_counter()
    p.plan(HIST, GOAL)
    dt = time.perf_counter() - t0
    assert 0.15 <= dt < 0.6
    assert p.last_stats["iterations"] > 1


@pytest.mark.parametrize("name", ["mppi", "cem", "gd", "random"])
def test_discrete_actions_stay_in_values(name):
    values = [-1.0, 0.0, 1.0]
    model = pwa_model()
    plan = make(name, action_values=values).plan(HIST, GOAL)
    assert set(np.unique(plan)).issubset(values)
    if name != "random":
        c = evaluate(model, *HIST, plan[None], Cost("l1"), GOAL)[0]
        assert c <= np.median(random_cost(model, values=values))


def test_warm_start_is_used_on_the_next_step():
    p = make("cem")
    first = p.plan(HIST, GOAL)
    assert p.warm_start().tolist() == [*first[1:].tolist(), first[-1].tolist()]
    p.reset()
    assert p.warm_start() is None


def test_two_dimensional_point_mass():
    model = point_mass_model()
    hist = (np.array([[0.0, 0.0]]), np.zeros((0, 2)))
    for name in ("mppi", "cem", "gd"):
        kw = {**FAST[name]}
        p = CLASSES[name](model, horizon=3, state_dim=2, action_dim=2, seed=1, **kw)
        plan = p.plan(hist, [1.0, -1.0])
        # optimum: move (0.5,-0.5) per step at full action -> cost 1 + 0 + 0 = 1
        assert evaluate(model, *hist, plan[None], p.cost, [1.0, -1.0])[0] < 1.3, name
    assert torch.get_num_threads() >= 1
