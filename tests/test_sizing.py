"""Size estimates before unrolling, and the refusal past max_size."""

import pytest
import torch

import nn2mip
from nn2mip import sizing
from nn2mip.lowering import lower
from nn2mip.models.mlp import DynamicsMLP

N, M = 3, 2


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return DynamicsMLP(obs_dim=N, action_dim=M, hidden=(8, 8), history=1)


@pytest.mark.parametrize("horizon", [3, 12])
def test_estimate_bounds_the_built_program(model, horizon):
    est = sizing.estimate(lower(model), horizon, N, M)
    prog = nn2mip.compile(model, horizon=horizon, state_dim=N, action_dim=M, state_bounds=(-2, 2),
                          action_bounds=(-1, 1))
    s = prog.stats
    for built, estimated in ((s["vars"], est.variables), (s["rows"], est.rows), (s["nonzeros"], est.nonzeros)):
        assert built <= estimated <= 2 * built + 50, (built, estimated)


def test_bound_propagation_grows_with_the_horizon_squared(model):
    g = lower(model)
    small, big = sizing.estimate(g, 100, N, M), sizing.estimate(g, 1000, N, M)
    assert big.nonzeros == 10 * small.nonzeros
    assert big.form_coefficients > 50 * small.form_coefficients  # linear growth would be 10x


def test_a_too_large_program_is_refused_before_building(model):
    with pytest.raises(sizing.ProgramTooLargeError, match=r"horizon 100000: .*GiB.*max_size="):
        nn2mip.compile(model, horizon=100_000, state_dim=N, action_dim=M, state_bounds=(-2, 2), action_bounds=(-1, 1))
    with pytest.raises(sizing.ProgramTooLargeError, match="limit of 1,000"):
        nn2mip.compile(model, horizon=5, state_dim=N, action_dim=M, state_bounds=(-2, 2), action_bounds=(-1, 1),
                       max_size=1000)
    prog = nn2mip.compile(model, horizon=5, state_dim=N, action_dim=M, state_bounds=(-2, 2), action_bounds=(-1, 1),
                          max_size=None)
    assert prog.stats["vars"] > 0
