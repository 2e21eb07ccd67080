"""Program inputs that would give a wrong model silently: NaN/inf goals, bounds, weights, values."""

import numpy as np
import pytest
import torch

import nn2mip
from nn2mip.errors import ShapeError

torch.manual_seed(0)
NET = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))


def program(**kw):
    return nn2mip.compile(NET, horizon=2, state_dim=2, action_dim=1, **{"state_bounds": (-1, 1),
                                                                         "action_bounds": (-1, 1), **kw})


@pytest.mark.parametrize("goal", [[np.nan, 0.0], [np.inf, 0.0], [0.0, -np.inf], [[0.0, 0.0], [np.nan, 1.0]]])
def test_non_finite_goals_are_refused(goal):
    """A NaN goal term was dropped (objective 0, "optimal"); an infinite one became 1.8e308."""
    prog = program(initial=[0.0, 0.0])
    with pytest.raises(ShapeError, match="goal must be finite"):
        prog.minimize_distance(goal)
    assert prog._objective_spec is None  # nothing half-set


@pytest.mark.parametrize("kw,match", [
    ({"step_weights": np.nan}, "step_weights must be finite"),
    ({"terminal_weight": np.inf}, "terminal_weight must be finite"),
    ({"dim_weights": [1.0, np.nan]}, "dim_weights must be finite"),
    ({"dim_weights": [1.0, 1.0, 1.0]}, "dim_weights must be a scalar or have state_dim"),
    ({"terminal_weight": -1.0}, "non-negative"),
    ({"norm": "l2sq", "breakpoints": 0}, "breakpoints must be at least 1"),
])
def test_bad_cost_weights_are_refused(kw, match):
    with pytest.raises(ShapeError, match=match):
        program().minimize_distance([0.0, 0.0], **kw)


@pytest.mark.parametrize("kw,match", [
    ({"state_bounds": (np.nan, 1.0)}, "state_bounds: lower bound of entry 0 is NaN"),
    ({"action_bounds": (-1.0, [np.nan])}, "action_bounds: upper bound of entry 0 is NaN"),
    ({"state_bounds": (np.inf, np.inf)}, "which no number lies in"),
    ({"action_values": [0.0, np.nan]}, "action_values .* must be finite"),
    ({"initial": [0.0, np.inf]}, "must be finite"),
])
def test_bad_bounds_values_and_initial_states_are_refused(kw, match):
    with pytest.raises(ShapeError, match=match):
        program(**kw)


def test_infinite_bounds_still_mean_unbounded():
    prog = nn2mip.compile(NET, horizon=1, state_dim=2, action_dim=1, state_bounds=(-np.inf, np.inf),
                          action_bounds=(-1, 1), initial=[0.2, -0.1])
    prog.minimize_distance([0.5, 0.5])
    assert prog.solve().status == "optimal"


def test_set_initial_refuses_non_finite_states():
    prog = program()
    with pytest.raises(ShapeError, match="finite"):
        prog.set_initial([np.nan, 0.0])
