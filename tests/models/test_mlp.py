"""DynamicsMLP: input layout, forward/step/rollout agreement, config round trip, exact lowering."""

import itertools

import numpy as np
import pytest
import torch

from nn2mip.frontends.dynamics_mlp import lower_dynamics_mlp
from nn2mip.ir import ID, RELU, ZERO
from nn2mip.models import registry
from nn2mip.models.mlp import DynamicsMLP, relative_input_map


def _random_normalization(model, rng):
    model.set_normalization(rng.normal(size=model.in_dim), rng.uniform(0.3, 3.0, model.in_dim),
                            rng.normal(size=model.obs_dim), rng.uniform(0.3, 3.0, model.obs_dim))


def _perturb(model, seed):
    """Random non-trivial weights and biases (default init has small biases)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            if p.dim() <= 2 and not p.shape[-1:] == (3,):  # leave gate logits alone
                p.copy_(torch.randn(p.shape, generator=g, dtype=p.dtype) * 0.5)


def test_registered_and_config_round_trip():
    m = DynamicsMLP(4, 2, hidden=[8, 5], history=2, residual=False)
    assert registry.get("DynamicsMLP") is DynamicsMLP
    m2 = DynamicsMLP(**m.config())
    assert m2.config() == m.config()
    m2.load_state_dict(m.state_dict())
    x = torch.randn(7, m.in_dim)
    torch.testing.assert_close(m(x), m2(x))


def test_input_layout_is_states_then_actions_oldest_first():
    m = DynamicsMLP(3, 2, hidden=[], history=3, residual=True)
    lay = m.input_layout()
    assert lay["states"] == [(0, 3), (3, 6), (6, 9)]
    assert lay["actions"] == [(9, 11), (11, 13), (13, 15)]
    # with a zero network, a residual model returns exactly y_t: the last state slot
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
    x = torch.arange(15.0)[None]
    torch.testing.assert_close(m(x), torch.tensor([[6.0, 7.0, 8.0]]))


def test_step_matches_forward_on_flat_window():
    torch.manual_seed(0)
    m = DynamicsMLP(3, 2, hidden=[6], history=2)
    s, a = torch.randn(5, 2, 3), torch.randn(5, 2, 2)
    x = torch.cat([s[:, 0], s[:, 1], a[:, 0], a[:, 1]], dim=1)
    torch.testing.assert_close(m.step(s, a), m(x))


def test_rollout_feeds_predictions_back():
    torch.manual_seed(1)
    m = DynamicsMLP(2, 1, hidden=[5], history=2)
    y_hist, u_hist, fut = torch.randn(4, 2, 2), torch.randn(4, 1, 1), torch.randn(4, 3, 1)
    out = m.rollout(y_hist, u_hist, fut)
    # by hand: slide the window by one step each time
    ys, us = [y_hist[:, 0], y_hist[:, 1]], [u_hist[:, 0]]
    for k in range(3):
        us.append(fut[:, k])
        y = m(torch.cat([ys[-2], ys[-1], us[-2], us[-1]], dim=1))
        torch.testing.assert_close(out[:, k], y)
        ys.append(y)
    # a single history broadcasts over a batch of action sequences
    out_b = m.rollout(y_hist[:1], u_hist[:1], fut)
    torch.testing.assert_close(out_b[0], out[0])
    assert out_b.shape == (4, 3, 2)
    torch.testing.assert_close(m.rollout(y_hist[1], u_hist[1], fut[1]), out[1])  # unbatched


def test_rollout_shape_errors_are_explained():
    m = DynamicsMLP(2, 1, hidden=[3], history=2)
    with pytest.raises(ValueError, match="u_hist"):
        m.rollout(torch.zeros(1, 2, 2), None, torch.zeros(1, 3, 1))
    with pytest.raises(ValueError, match="windows of 6 numbers"):
        m(torch.zeros(2, 5))


@pytest.mark.parametrize("residual,normalize,history,hidden",
                         list(itertools.product([True, False], [True, False], [1, 2, 3], [[7, 5], []])))
def test_lowering_is_exact(residual, normalize, history, hidden):
    rng = np.random.default_rng(history * 10 + residual)
    m = DynamicsMLP(3, 2, hidden=hidden, history=history, residual=residual).double()
    _perturb(m, seed=history)
    if normalize:
        _random_normalization(m, rng)
    g = lower_dynamics_mlp(m)
    g.lint()
    assert g.inputs == ["x"] and g.input_size == history * 5 and g.output_size == 3
    x = rng.normal(size=(200, m.in_dim)) * 3
    expect = m(torch.as_tensor(x)).detach().numpy()
    np.testing.assert_allclose(g.evaluate(x), expect, rtol=0, atol=1e-9)
    # the residual is a skip edge into the output node
    assert ("x" in g.parents("out")) == (residual or not hidden)
    assert g.summary().relu == sum(hidden)


def test_lowering_through_nn2mip_lower():
    import nn2mip

    m = DynamicsMLP(2, 1, hidden=[4], history=1).double()
    g = nn2mip.lower(m, input_bounds=(-1.0, 1.0))
    x = np.random.default_rng(0).uniform(-1, 1, size=(50, 3))
    np.testing.assert_allclose(g.evaluate(x), m(torch.as_tensor(x)).detach().numpy(), atol=1e-9)


@pytest.mark.parametrize("residual,history", [(True, 1), (False, 2), (True, 3)])
def test_gated_lowering_with_mixed_kinds_is_exact(residual, history):
    rng = np.random.default_rng(history)
    m = DynamicsMLP(3, 2, hidden=[9, 6], history=history, residual=residual, gated=True).double()
    _perturb(m, seed=history)
    _random_normalization(m, rng)
    for gate in m.gates():
        kinds = rng.integers(0, 3, gate.num_units)
        kinds[:3] = [RELU, ID, ZERO]  # every kind present
        for kind in (RELU, ID, ZERO):
            gate.fix(np.flatnonzero(kinds == kind), kind)
    m.eval()
    g = lower_dynamics_mlp(m)
    acts = [n for n in g.topo() if g.op(n) == "act"]
    assert len(acts) == 2 and all(set(g.node(n)["kinds"]) == {RELU, ID, ZERO} for n in acts)
    x = rng.normal(size=(200, m.in_dim)) * 3
    np.testing.assert_allclose(g.evaluate(x), m(torch.as_tensor(x)).detach().numpy(), rtol=0, atol=1e-9)
    assert m.relu_count() == g.summary().relu


def test_gated_model_config_round_trip():
    m = DynamicsMLP(2, 1, hidden=[4], gated=True, tau=0.5)
    m.gates()[0].fix([0, 1], "zero")
    m2 = DynamicsMLP(**m.config())
    m2.load_state_dict(m.state_dict())
    assert m2.gates()[0].tau == 0.5
    np.testing.assert_array_equal(m2.gates()[0].nn2mip_unit_kinds(), m.gates()[0].nn2mip_unit_kinds())


def test_compact_drops_zero_units_and_keeps_the_function():
    rng = np.random.default_rng(5)
    m = DynamicsMLP(3, 2, hidden=[8, 6], history=2, gated=True).double()
    _perturb(m, seed=5)
    _random_normalization(m, rng)
    g0, g1 = m.gates()
    g0.fix([0, 3, 4], ZERO)
    g0.fix([1], ID)
    g1.fix(slice(None), ZERO)  # a layer of only Zero units keeps one
    g0.fix([2, 5, 6, 7], RELU)
    small = m.compact()
    assert small.hidden == [5, 1] and small.config()["history"] == 2
    m.eval()
    small.eval()
    x = torch.as_tensor(rng.normal(size=(50, m.in_dim)))
    torch.testing.assert_close(small(x), m(x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(lower_dynamics_mlp(small).evaluate(x.numpy()), m(x).detach().numpy(), atol=1e-9)
    plain = DynamicsMLP(2, 1, hidden=[3])
    assert plain.compact() is plain


# ---------------------------------------------------------------- input maps (relative frames)
def _relative_model(history, gated=False, seed=0):
    """Two 2-D points as the state (4 numbers), one 2-D point as the action, centre = mean."""
    C = np.array([[0.5, 0, 0.5, 0], [0, 0.5, 0, 0.5]])
    P = relative_input_map(4, 2, history, C, state_points=[(0, 1), (2, 3)], action_points=[(0, 1)])
    m = DynamicsMLP(4, 2, hidden=[7, 5], history=history, gated=gated, input_map=P).double()
    _perturb(m, seed)
    rng = np.random.default_rng(seed)
    m.set_normalization(rng.normal(size=m.feature_dim), rng.uniform(0.3, 3.0, m.feature_dim),
                        rng.normal(size=4), rng.uniform(0.3, 3.0, 4))
    return m


def _shift(history, dx, dy):
    """The window offset that moves every point of the scene by (dx, dy)."""
    return torch.as_tensor(np.concatenate([np.tile([dx, dy], 2 * history), np.tile([dx, dy], history)]))


@pytest.mark.parametrize("history", [1, 2])
def test_relative_input_map_makes_the_model_translation_equivariant(history):
    m = _relative_model(history)
    x = torch.as_tensor(np.random.default_rng(1).normal(size=(20, m.in_dim)) * 50)
    shift = _shift(history, 37.0, -12.5)
    torch.testing.assert_close(m.features(x + shift), m.features(x), rtol=0, atol=1e-9)
    # a residual model's next state moves with the scene
    torch.testing.assert_close(m(x + shift), m(x) + torch.tensor([37.0, -12.5] * 2, dtype=x.dtype),
                               rtol=0, atol=1e-8)
    plain = DynamicsMLP(4, 2, hidden=[7, 5], history=history).double()
    _perturb(plain, 0)
    assert not torch.allclose(plain(x + shift), plain(x) + torch.tensor([37.0, -12.5] * 2, dtype=x.dtype))


@pytest.mark.parametrize("history,gated", [(1, False), (2, True)])
def test_input_map_lowers_exactly(history, gated):
    m = _relative_model(history, gated=gated, seed=history)
    if gated:
        rng = np.random.default_rng(3)
        for gate in m.gates():
            kinds = rng.integers(0, 3, gate.num_units)
            kinds[:3] = [RELU, ID, ZERO]
            for kind in (RELU, ID, ZERO):
                gate.fix(np.flatnonzero(kinds == kind), kind)
    m.eval()
    g = lower_dynamics_mlp(m)
    g.lint()
    assert g.input_size == m.in_dim
    x = np.random.default_rng(2).normal(size=(200, m.in_dim)) * 40
    np.testing.assert_allclose(g.evaluate(x), m(torch.as_tensor(x)).detach().numpy(), rtol=0, atol=1e-8)


def test_input_map_survives_config_checkpoint_and_compact(tmp_path):
    from nn2mip.checkpoint import load_checkpoint, save_checkpoint

    m = _relative_model(1, gated=True, seed=4)
    m.gates()[0].fix([0, 2], ZERO)
    m.gates()[1].fix(slice(None), RELU)
    m.eval()
    x = torch.as_tensor(np.random.default_rng(5).normal(size=(30, m.in_dim)) * 30)
    m2 = DynamicsMLP(**m.config()).double()
    m2.load_state_dict(m.state_dict())
    m2.eval()
    torch.testing.assert_close(m2(x), m(x), rtol=0, atol=0)
    small = m.compact()
    assert small.hidden == [5, 5] and small.feature_dim == m.feature_dim
    torch.testing.assert_close(small.eval()(x), m(x), rtol=0, atol=1e-12)
    save_checkpoint(tmp_path / "m.pt", m)
    loaded = load_checkpoint(tmp_path / "m.pt")
    loaded = loaded[0] if isinstance(loaded, tuple) else loaded
    loaded = loaded.double().eval()
    torch.testing.assert_close(loaded(x), m(x), rtol=1e-5, atol=1e-4)  # loaded as float32
    assert "input_map" not in DynamicsMLP(4, 2, hidden=[3]).config()  # plain configs unchanged


def test_fit_normalization_uses_the_features_the_network_reads():
    from nn2mip.data import Dataset
    from nn2mip.train import fit_normalization

    rng = np.random.default_rng(6)
    obs = rng.normal(size=(5, 11, 4)) * 10 + 200  # far from the origin: absolute stats differ a lot
    ds = Dataset(obs, rng.normal(size=(5, 10, 2)) * 10 + 200, {})
    m = _relative_model(1)
    fit_normalization(m, ds)
    x = np.concatenate([obs[:, :-1].reshape(-1, 4), ds.actions.reshape(-1, 2)], axis=1)
    feats = x @ m.input_map.numpy().T
    np.testing.assert_allclose(m.in_mean.numpy(), feats.mean(0), atol=1e-9)
    np.testing.assert_allclose(m.in_std.numpy(), feats.std(0), atol=1e-9)
    assert np.all(np.abs(m.in_mean.numpy()) < 50)  # relative coordinates, not ~200


def test_bad_input_maps_are_explained():
    from nn2mip.errors import ShapeError

    with pytest.raises(ShapeError, match=r"\(features, 6\)"):
        DynamicsMLP(4, 2, hidden=[3], input_map=np.eye(5))
    with pytest.raises(ShapeError, match="non-finite"):
        DynamicsMLP(4, 2, hidden=[3], input_map=np.full((6, 6), np.nan))
    with pytest.raises(ShapeError, match="indices below 4"):
        relative_input_map(4, 2, 1, np.zeros((2, 4)), state_points=[(3, 4)])
    with pytest.raises(ShapeError, match=r"\(d, 4\)"):
        relative_input_map(4, 2, 1, np.zeros((2, 3)))
