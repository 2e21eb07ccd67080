import numpy as np
import pytest

from nn2mip.control import PlanningError
from nn2mip.control.base import check_history, shift_plan
from nn2mip.control.sampling import MPPI
from nn2mip.control.toy import pwa_model
from nn2mip.errors import ShapeError


def test_nan_state_is_a_clear_error():
    p = MPPI(pwa_model(), horizon=3, state_dim=1, action_dim=1, samples=10, iterations=1)
    with pytest.raises(PlanningError, match="NaN"):
        p.plan((np.array([[np.nan]]), np.zeros((0, 1))), [1.0])
    with pytest.raises(PlanningError, match="goal"):
        p.plan((np.array([[0.0]]), np.zeros((0, 1))), [np.nan])


def test_shapes_are_checked():
    with pytest.raises(ShapeError, match=r"\(2, 3\)"):
        check_history((np.zeros((1, 3)), np.zeros((1, 1))), 3, 1, 2)
    with pytest.raises(ShapeError, match="actions"):
        check_history((np.zeros((2, 3)), np.zeros((0, 1))), 3, 1, 2)
    with pytest.raises(ShapeError, match="pair"):
        check_history(np.zeros((2, 3)), 3, 1, 2)
    # longer windows are cut to the last h states / h-1 actions
    s, a = check_history((np.arange(9.0).reshape(3, 3), np.arange(3.0).reshape(3, 1)), 3, 1, 2)
    assert s.tolist() == [[3, 4, 5], [6, 7, 8]] and a.tolist() == [[2.0]]


def test_shift_plan():
    p = np.array([[1.0], [2.0], [3.0]])
    assert shift_plan(p).tolist() == [[2], [3], [3]]
    assert shift_plan(p, 5).tolist() == [[3], [3], [3]]
