"""prediction_error: exact models give zero error; a known bias gives known, growing errors."""

import numpy as np
import pytest
import torch

from nn2mip.data import Dataset
from nn2mip.evaluation import prediction_error
from nn2mip.models.mlp import DynamicsMLP

A = np.array([[0.9, 0.2], [-0.1, 0.95]])
B = np.array([[0.5], [0.3]])


def _linear_dataset(E=6, T=15, seed=0):
    rng = np.random.default_rng(seed)
    obs = np.zeros((E, T + 1, 2))
    act = rng.uniform(-1, 1, (E, T, 1))
    obs[:, 0] = rng.uniform(-1, 1, (E, 2))
    for t in range(T):
        obs[:, t + 1] = obs[:, t] @ A.T + act[:, t] @ B.T
    return Dataset(obs, act, {"task": "linear"})


def _exact_linear_model(residual):
    m = DynamicsMLP(2, 1, hidden=[], history=1, residual=residual).double()
    with torch.no_grad():
        lin = m.net[0]
        lin.weight.copy_(torch.as_tensor(np.hstack([A - np.eye(2) if residual else A, B])))
        lin.bias.zero_()
    return m


@pytest.mark.parametrize("residual", [True, False])
def test_perfect_model_has_zero_error(residual):
    ds = _linear_dataset()
    errs = prediction_error(_exact_linear_model(residual), ds, horizon=10)
    assert errs.errors.shape == (6 * (16 - 11 + 1), 10)
    for p in (25, 50, 75):
        assert np.max(np.abs(errs.percentiles[p])) < 1e-12
        assert np.max(np.abs(errs.percentiles_pct[p])) < 1e-10


def test_constant_bias_gives_linearly_growing_error():
    # truth: y_{t+1} = y_t; model: y_{t+1} = y_t + c  ->  error after k steps is k * |c|
    E, T = 4, 12
    obs = np.repeat(np.random.default_rng(1).uniform(0, 1, (E, 1, 2)) * [10.0, 4.0], T + 1, axis=1)
    obs[0, :, 0] = 0.0
    obs[1, :, 0] = 10.0  # dimension 0 spans a range of 10
    obs[0, :, 1] = 0.0
    obs[1, :, 1] = 4.0   # dimension 1 spans a range of 4
    ds = Dataset(obs, np.zeros((E, T, 1)), {})
    m = DynamicsMLP(2, 1, hidden=[], residual=True).double()
    with torch.no_grad():
        m.net[0].weight.zero_()
        m.net[0].bias.copy_(torch.tensor([0.3, 0.4], dtype=torch.float64))
    errs = prediction_error(m, ds, horizon=5, metric="mae")
    k = np.arange(1, 6)
    for p in (25, 50, 75):
        np.testing.assert_allclose(errs.percentiles[p], k * 0.35, atol=1e-12)
        np.testing.assert_allclose(errs.percentiles_pct[p], k * (0.3 / 10 + 0.4 / 4) / 2 * 100, atol=1e-9)
    rmse = prediction_error(m, ds, horizon=5, metric="rmse")
    np.testing.assert_allclose(rmse.percentiles[50], k * np.sqrt((0.09 + 0.16) / 2), atol=1e-12)
    assert rmse.median(1) == pytest.approx(np.sqrt(0.125))
    assert set(rmse.to_dict()["percentiles"]) == {"25", "50", "75"}


def test_percentiles_spread_over_windows():
    # a still model: error 0 on the resting episodes' windows, 1 on the moving ones'
    E, T = 4, 3
    obs = np.zeros((E, T + 1, 1))
    obs[2:] = np.arange(T + 1)[None, :, None]  # these episodes move by +1 each step
    ds = Dataset(obs, np.zeros((E, T, 1)), {})
    m = DynamicsMLP(1, 1, hidden=[], residual=True).double()
    with torch.no_grad():
        m.net[0].weight.zero_()
        m.net[0].bias.zero_()
    errs = prediction_error(m, ds, horizon=1, metric="mae")
    assert errs.percentiles[25][0] == 0.0 and errs.percentiles[75][0] == 1.0
    assert errs.percentiles[50][0] == pytest.approx(0.5)


def test_max_windows_subsamples_and_dims_are_checked():
    ds = _linear_dataset()
    errs = prediction_error(_exact_linear_model(True), ds, horizon=3, max_windows=7)
    assert errs.windows == 7
    with pytest.raises(ValueError, match="predicts 3 states"):
        prediction_error(DynamicsMLP(3, 1, hidden=[]), ds)


def test_persistence_baseline_equals_a_still_model():
    from nn2mip.evaluation import persistence_error

    ds = _linear_dataset()
    still = DynamicsMLP(2, 1, hidden=[], residual=True).double()
    with torch.no_grad():
        still.net[0].weight.zero_()
        still.net[0].bias.zero_()
    got = persistence_error(ds, horizon=4)
    np.testing.assert_allclose(got.errors, prediction_error(still, ds, horizon=4).errors, atol=1e-12)
    h2 = persistence_error(ds, horizon=4, history=2)
    assert h2.errors.shape == (6 * (16 - 6 + 1), 4) and np.all(h2.errors[:, -1] > 0)
