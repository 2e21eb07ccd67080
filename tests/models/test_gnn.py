"""InteractionGNN: layout, symmetries, features, rollouts, checkpoints, and the sparsifier on it."""

import numpy as np
import pytest
import torch

from nn2mip.checkpoint import load_checkpoint, save_checkpoint
from nn2mip.errors import ShapeError
from nn2mip.ir import ID, RELU, ZERO
from nn2mip.models.gnn import InteractionGNN

torch.set_num_threads(1)


def tiny(**kw):
    torch.manual_seed(kw.pop("seed", 0))
    args = dict(edge_hidden=[8, 8], pusher_hidden=[8], node_hidden=[8], effect_dim=4)
    args.update(kw)
    return InteractionGNN(**args).double().eval()


def rand_x(m, n, batch=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, m.input_dim(n, m.history), generator=g, dtype=torch.float64) * 4 - 2


def test_default_model_matches_the_paper_size():
    m = InteractionGNN()
    assert m.relu_count() == 512  # 64 hidden units per layer, 8 hidden layers
    g = InteractionGNN(gated=True)
    assert len(g.gates()) == 8 and all(gate.num_units == 64 for gate in g.gates())
    assert g.relu_count() <= 512


@pytest.mark.parametrize("n", [1, 2, 5])
def test_shapes_for_any_number_of_objects(n):
    m = tiny(history=2)
    x = rand_x(m, n)
    assert m(x).shape == (6, 2 * n)
    assert m(x[0]).shape == (2 * n,)
    assert m.n_objects_of(x.shape[1]) == n
    lay = m.input_layout(n)
    assert lay["states"][-1] == (2 * n, 4 * n) and lay["actions"][0] == (4 * n, 4 * n + 4)


def test_bad_widths_and_features_are_clear_errors():
    m = tiny()
    with pytest.raises(ShapeError, match=r"h \* \(2N \+ 4\)"):
        m(torch.zeros(2, 7, dtype=torch.float64))
    f = tiny(feature_dim=2)
    with pytest.raises(ShapeError, match="set_features"):
        f(rand_x(f, 2))
    with pytest.raises(ShapeError, match="features"):
        f(rand_x(f, 2), torch.zeros(3, 2))


def test_translation_moves_predictions_along():
    m = tiny(history=2)
    m.set_normalization([1.0, 2.0], [2.0, 0.5], [0.1, 0.0], [0.3, 0.7])
    x = rand_x(m, 3)
    shift = torch.tensor([5.0, -3.0], dtype=torch.float64)
    xs = x + shift.repeat(x.shape[1] // 2)   # positions and push points all alternate x, y
    torch.testing.assert_close(m(xs), m(x) + shift.repeat(3), rtol=1e-10, atol=1e-10)
    # with absolute positions the model may depend on where things are
    a = tiny(absolute=True)
    xa = rand_x(a, 3)
    assert not torch.allclose(a(xa + shift.repeat(xa.shape[1] // 2)), a(xa) + shift.repeat(3))


def test_permutation_equivariance_with_features():
    m = tiny(feature_dim=3)
    n = 4
    feats = torch.randn(n, 3, dtype=torch.float64)
    x = rand_x(m, n)
    perm = torch.tensor([2, 0, 3, 1])
    pos = x[:, :2 * n].reshape(-1, n, 2)[:, perm].reshape(-1, 2 * n)
    xp = torch.cat([pos, x[:, 2 * n:]], 1)
    want = m(x, feats).reshape(-1, n, 2)[:, perm].reshape(-1, 2 * n)
    torch.testing.assert_close(m(xp, feats[perm]), want, rtol=1e-10, atol=1e-10)
    # features matter, and stored features are used when none are passed
    assert not torch.allclose(m(x, feats), m(x, feats.flip(0)))
    m.set_features(feats)
    torch.testing.assert_close(m(x), m(x, feats))
    per_sample = feats.expand(x.shape[0], n, 3)
    torch.testing.assert_close(m(x, per_sample), m(x, feats))


def test_objects_interact_only_through_edges():
    m = tiny()
    x = rand_x(m, 2)
    # moving object 1 changes object 0's prediction (edges are live) ...
    x2 = x.clone()
    x2[:, 2] += 1.0
    assert not torch.allclose(m(x)[:, :2], m(x2)[:, :2])
    # ... and with the edge network's output zeroed it does not
    with torch.no_grad():
        m.edge_mlp[-1].weight.zero_()
        m.edge_mlp[-1].bias.zero_()
    torch.testing.assert_close(m(x)[:, :2], m(x2)[:, :2])


def test_rollout_feeds_predictions_back():
    m = tiny(history=2)
    n, H = 3, 4
    g = torch.Generator().manual_seed(1)
    y_hist = torch.randn(2, 2, 2 * n, generator=g, dtype=torch.float64)
    u_hist = torch.randn(2, 1, 4, generator=g, dtype=torch.float64)
    acts = torch.randn(2, H, 4, generator=g, dtype=torch.float64)
    pred = m.rollout(y_hist, u_hist, acts)
    assert pred.shape == (2, H, 2 * n)
    states, prev_u = y_hist, u_hist
    for k in range(H):
        window_u = torch.cat([prev_u, acts[:, k:k + 1]], 1)
        y = m.step(states, window_u)
        torch.testing.assert_close(pred[:, k], y)
        states, prev_u = torch.cat([states[:, 1:], y[:, None]], 1), window_u[:, 1:]
    with pytest.raises(ShapeError, match="u_hist"):
        m.rollout(y_hist, None, acts)


def test_gated_kinds_act_in_eval_mode_and_train_with_gradients():
    m = tiny(gated=True)
    gates = m.gates()
    assert len(gates) == 4
    gates[0].fix([0, 1], ID)
    gates[0].fix([2], ZERO)
    gates[0].fix(slice(3, None), RELU)
    counts = m.relu_counts()
    assert counts["edge"] == 5 + sum(int((g.eval_kinds() == RELU).sum()) for g in gates[1:2])
    assert m.relu_count() == sum(counts.values())
    assert m.binaries_upper_bound(3) == 6 * counts["edge"] + 3 * (counts["pusher"] + counts["node"])
    m.train()
    x = rand_x(m, 3)
    m(x).sum().backward()
    assert all(g.logits.grad is not None for g in gates[1:])


def test_fit_normalization_and_checkpoint_round_trip(tmp_path):
    m = tiny(history=1, feature_dim=2, absolute=True, gated=True)
    rng = np.random.default_rng(0)
    s = rng.normal(3.0, 2.0, size=(100, 6))
    m.fit_normalization(s, s + rng.normal(0.0, 0.1, size=s.shape))
    assert m.normalization_fitted and abs(float(m.pos_mean[0]) - 3.0) < 0.5
    m.gates()[1].fix([0, 3], ZERO)
    path = save_checkpoint(tmp_path / "gnn.pt", m, meta={"task": "sorting"})
    loaded, meta = load_checkpoint(path)
    assert isinstance(loaded, InteractionGNN) and meta["task"] == "sorting"
    assert loaded.config() == m.config()
    feats = torch.eye(3, 2, dtype=torch.float64)
    x = rand_x(m, 3)
    torch.testing.assert_close(loaded.double()(x, feats), m(x, feats))
    assert loaded.relu_count() == m.relu_count()


def test_sparsify_works_on_the_gnn_unchanged():
    from nn2mip.sparsify import count_relus, sparsify

    torch.manual_seed(0)
    m = InteractionGNN(edge_hidden=[6], pusher_hidden=[6], node_hidden=[6], effect_dim=3, gated=True)
    x = torch.rand(64, m.input_dim(2, 1)) * 2 - 1
    with torch.no_grad():
        y = x[:, :4] + 0.1 * torch.relu(x[:, 4:8] - x[:, :4])  # objects drift towards the push start
    spec = sparsify(m, (x[:48], y[:48]), (x[48:], y[48:]), schedule=[8, 3], epochs_initial=2,
                    epochs_per_round=1, progress=False, batch_size=16)
    assert spec.relu_counts[0] == 18 and spec.relu_counts[-1] <= 3
    small = spec.models[-1]
    assert isinstance(small, InteractionGNN) and count_relus(small) == small.relu_count()
    # the sparsified model still runs on more objects than it was trained on
    assert small(torch.zeros(1, small.input_dim(5, 1))).shape == (1, 10)


def test_rollout_loss_is_the_normalised_multi_step_error():
    from nn2mip.models.gnn import rollout_loss

    m = tiny(history=2)
    m.set_normalization([0.0, 0.0], [1.0, 1.0], [0.0, 0.0], [2.0, 0.5])
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(5, 2 + 3, 6, generator=g, dtype=torch.float64)   # h + r = 5 states, N = 3
    act = torch.randn(5, 4, 4, generator=g, dtype=torch.float64)
    pred = m.rollout(obs[:, :2], act[:, :1], act[:, 1:])
    err = (pred - obs[:, 2:]).reshape(5, 3, 3, 2) / torch.tensor([2.0, 0.5], dtype=torch.float64)
    torch.testing.assert_close(rollout_loss(m, (obs, act)), (err ** 2).mean())
    # as the sparsifier's loss_fn on an iterable of window batches (what examples/sorting.py does)
    from nn2mip.sparsify import sparsify

    torch.manual_seed(0)
    gm = InteractionGNN(edge_hidden=[4], pusher_hidden=[4], node_hidden=[4], effect_dim=2, gated=True)
    batches = [(torch.randn(8, 2, 4), torch.rand(8, 1, 4)) for _ in range(3)]
    spec = sparsify(gm, batches, batches[:1], schedule=[4], epochs_initial=1, epochs_per_round=1,
                    progress=False, loss_fn=rollout_loss)
    assert spec.relu_counts == [12, spec.relu_counts[1]] and spec.relu_counts[1] <= 4
