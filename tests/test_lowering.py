"""nn2mip.lower: frontend choice, bounds, passes, and the errors a user meets first."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.errors import RegistryError, ShapeError, UnsupportedModelError

torch.set_num_threads(1)
F64 = torch.float64


def mlp(seed=0):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 8), nn.ReLU(), nn.Linear(8, 2)).to(F64).eval()


def test_lower_sequential_with_bounds_is_exact_and_bounded():
    m = mlp()
    naive = nn2mip.lower(m, passes=None)
    g = nn2mip.lower(m, input_bounds=([-1, -2, -1], [1, 2, 1]), debug=True)
    g.lint(require_bounds=True)
    assert g.summary().binaries <= naive.summary().binaries
    X = np.random.default_rng(0).uniform([-1, -2, -1], [1, 2, 1], size=(100, 3))
    np.testing.assert_allclose(g.evaluate(X), m(torch.tensor(X)).detach().numpy(), rtol=1e-9, atol=1e-9)
    lb, ub = g.output_bounds()
    Y = g.evaluate(X)
    assert np.all(np.isfinite(lb)) and np.all(Y >= lb - 1e-9) and np.all(Y <= ub + 1e-9)


def test_lower_graph_copies_it():
    g = nn2mip.lower(mlp(), passes=None)
    g2 = nn2mip.lower(g, input_bounds=(-1, 1))
    assert np.all(np.isinf(g.input_bounds()[0])) and np.all(g2.input_bounds()[0] == -1)


def test_exported_program_lowered_through_the_front_door():
    m = mlp(1)
    ep = torch.export.export(m, (torch.zeros(1, 3, dtype=F64),))
    g = nn2mip.lower(ep, input_bounds=(-1, 1))
    X = np.random.default_rng(1).uniform(-1, 1, size=(50, 3))
    np.testing.assert_allclose(g.evaluate(X), m(torch.tensor(X)).detach().numpy(), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("model, needle", [
    ("model.pt2", "load the file first with nn2mip.checkpoint.load_model"),
    (None, "model is None"),
    (42, "no frontend accepts a builtins.int"),
    (nn.LSTM(2, 2), "export it first"),
])
def test_non_models_are_clear_errors(model, needle):
    with pytest.raises(UnsupportedModelError) as info:
        nn2mip.lower(model)
    msg = str(info.value)
    assert needle in msg
    assert "supported models" in msg and "torch_export" in msg


def test_bad_input_bounds_and_options():
    m = mlp()
    with pytest.raises(ShapeError, match="takes 3 inputs"):
        nn2mip.lower(m, input_bounds=(np.zeros(4), np.ones(4)))
    with pytest.raises(ShapeError, match="pair"):
        nn2mip.lower(m, input_bounds=-1.0)
    with pytest.raises(ShapeError, match="lower"):
        nn2mip.lower(m, input_bounds=(1.0, -1.0))
    with pytest.raises(RegistryError, match="passes='fast': unknown pass 'fast'; known: .*interval_bounds"):
        nn2mip.lower(m, passes="fast")


def test_lower_takes_a_pass_pipeline_by_name():
    m, bounds = mlp(), (-1, 1)
    by_name = nn2mip.lower(m, input_bounds=bounds, passes="drop_zero,fold_identity,interval_bounds,stable_relu")
    from nn2mip.passes import DropZero, FoldIdentity, IntervalBounds, StableRelu

    by_object = nn2mip.lower(m, input_bounds=bounds, passes=[DropZero(), FoldIdentity(), IntervalBounds(),
                                                             StableRelu()])
    assert str(by_name) == str(by_object) and by_name.summary() == by_object.summary()
    assert str(nn2mip.lower(m, input_bounds=bounds, passes="default")) == str(nn2mip.lower(m, input_bounds=bounds))
    # a compile takes the same spec through lower
    prog = nn2mip.compile(m, input_bounds=bounds, passes="interval_bounds,stable_relu")
    assert prog.graph.summary() == nn2mip.lower(m, input_bounds=bounds, passes="interval_bounds,stable_relu").summary()
