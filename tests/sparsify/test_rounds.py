"""Rounds: ranking, budgets, the spectrum, compiling its models, save/load."""

import numpy as np
import pytest
import torch
from torch import nn

import nn2mip
from nn2mip.ir import ID, RELU, ZERO
from nn2mip.sparsify import GatedActivation, SparseMLP, SparsifyError, Spectrum, fix_round, sparsify
from nn2mip.sparsify.rounds import freeze_kinds


def _data(n=256, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g) * 2 - 1
    Y = torch.relu(X[:, :1] + X[:, 1:]) - 0.5 * torch.relu(X[:, :1] - X[:, 1:]) + 0.3 * X[:, :1]
    return X, Y


@pytest.fixture(scope="module")
def small_spectrum():
    torch.manual_seed(0)
    net = SparseMLP(2, 1, [16, 16])
    return sparsify(net, _data(), _data(64, 1), schedule=[12, 6, 3, 1, 0], epochs_initial=15, epochs_search=5,
                    epochs_per_round=5, epochs_polish=2, lr=3e-3, batch_size=64, progress=False)


def test_fix_round_ranks_by_max_pi_id_zero():
    g = GatedActivation(5)
    probs = torch.tensor([[0.9, 0.05, 0.05],   # most ReLU-like: kept
                          [0.1, 0.8, 0.1],     # -> ID
                          [0.1, 0.1, 0.8],     # -> Zero
                          [0.5, 0.3, 0.2],     # kept
                          [0.2, 0.35, 0.45]])  # -> Zero (pi3 > pi2)
    with torch.no_grad():
        g.logits.copy_(torch.log(probs))
    net = nn.Sequential(nn.Linear(2, 5), g)
    info = fix_round(net, 2)
    assert info == {"fixed_id": 1, "fixed_zero": 2, "free": 2}
    assert g.fixed.tolist() == [-1, ID, ZERO, -1, ZERO]
    # a second round only considers the units still free
    fix_round(net, 1)
    assert g.fixed.tolist() == [-1, ID, ZERO, ID, ZERO]


def test_spectrum_budgets_are_never_exceeded(small_spectrum):
    spec = small_spectrum
    assert spec.budgets == [32, 12, 6, 3, 1, 0]
    assert spec.relu_counts[0] == 32
    for b, n, m in zip(spec.budgets, spec.relu_counts, spec.models):
        assert n <= b
        assert not m.training
        # every unit of a saved model is fixed: train mode computes the same function
        assert all(bool((g.fixed >= 0).all()) for g in m.gates)
        m2 = freeze_kinds(m).train()
        x = torch.randn(10, 2)
        assert torch.equal(m(x), m2(x))
    assert len(spec.val_errors) == len(spec) and all(np.isfinite(spec.val_errors))


def test_spectrum_indexing_by_relu_budget(small_spectrum):
    spec = small_spectrum
    assert spec[6] is spec.models[2]
    assert spec[0] is spec.models[-1]
    m = spec[100]  # no budget 100: the model with most ReLUs that fit
    assert nn2mip.sparsify.count_relus(m) <= 100
    with pytest.raises(KeyError):
        Spectrum()[3]


@pytest.mark.parametrize("k", [6, 3, 1, 0])
def test_compiled_binaries_equal_the_remaining_unstable_relus(small_spectrum, k):
    model = small_spectrum[k]
    bounds = (np.full(2, -1.0), np.full(2, 1.0))
    g = nn2mip.lower(model, input_bounds=bounds)
    naive = nn2mip.lower(model, input_bounds=bounds, passes=None)
    kinds = np.concatenate([gt.nn2mip_unit_kinds() for gt in model.gates])
    # before stable-unit removal every eval-mode ReLU is in the IR
    assert naive.summary().relu == int((kinds == RELU).sum()) <= k
    assert g.summary().binaries == g.summary().unstable_relu == naive.summary().unstable_relu
    assert g.summary().binaries <= k
    # the IR computes the torch model's function
    x = np.random.default_rng(0).uniform(-1, 1, size=(200, 2))
    with torch.no_grad():
        y = model(torch.as_tensor(x, dtype=torch.float32)).numpy()
    assert np.allclose(g.evaluate(x), y, atol=1e-5)


def test_save_load_round_trip(small_spectrum, tmp_path):
    spec = small_spectrum
    spec.save(tmp_path / "spec")
    with pytest.raises(FileExistsError):
        spec.save(tmp_path / "spec")
    spec.save(tmp_path / "spec", force=True)
    back = Spectrum.load(tmp_path / "spec")
    assert back.relu_counts == spec.relu_counts and back.budgets == spec.budgets
    assert np.allclose(back.val_errors, spec.val_errors)
    x = torch.randn(20, 2)
    for a, b in zip(spec.models, back.models):
        assert type(b) is SparseMLP
        assert torch.equal(a(x), b(x))
        assert [g.nn2mip_unit_kinds().tolist() for g in a.gates] == [g.nn2mip_unit_kinds().tolist() for g in b.gates]
    with pytest.raises(nn2mip.ModelFileError, match="spectrum"):
        Spectrum.load(tmp_path)


def test_per_model_checkpoint_meta_survives_load_and_resave(small_spectrum, tmp_path):
    spec = small_spectrum
    spec.save(tmp_path / "a", meta_fn=lambda m: {"width": 7})
    back = Spectrum.load(tmp_path / "a")
    assert len(back.model_meta) == len(back.models)
    assert all(m["width"] == 7 and m["relu_count"] == n for m, n in zip(back.model_meta, back.relu_counts))
    back.save(tmp_path / "b")  # no meta_fn: the loaded per-model meta is kept
    again = Spectrum.load(tmp_path / "b")
    assert [m["width"] for m in again.model_meta] == [7] * len(again)


def test_compact_keeps_the_function():
    torch.manual_seed(0)
    m = SparseMLP(2, 1, [6, 5])
    m.gates[0].fix([0, 2, 3], "zero")
    m.gates[1].fix(slice(None), "zero")
    m.gates[1].fix([4], "id")
    c = m.compact()
    assert c.config()["hidden"] == [3, 1]
    x = torch.randn(9, 2)
    assert torch.allclose(m.eval()(x), c.eval()(x), atol=1e-6)


class TwoBranch(nn.Module):
    """Not a Sequential: the sparsifier must still handle it (e.g. a GNN's MLPs)."""

    def __init__(self):
        super().__init__()
        self.a = nn.Linear(2, 8)
        self.ga = GatedActivation(8)
        self.b = nn.Linear(2, 8)
        self.gb = GatedActivation(8)
        self.out = nn.Linear(16, 1)

    def forward(self, x):
        return self.out(torch.cat([self.ga(self.a(x)), self.gb(self.b(x))], -1))


def test_any_module_with_gates_and_a_custom_loss_over_batches():
    torch.manual_seed(0)
    X, Y = _data(128)
    batches = [(X[i:i + 32], Y[i:i + 32]) for i in range(0, 128, 32)]
    calls = []

    def loss_fn(model, batch):
        calls.append(model.training)
        x, y = batch
        return ((model(x) - y) ** 2).mean()

    spec = sparsify(TwoBranch(), batches, batches[:1], schedule=[5, 2], epochs_initial=2, epochs_search=1,
                    epochs_per_round=1, loss_fn=loss_fn, progress=False)
    assert spec.relu_counts[0] == 16 and spec.relu_counts[1] <= 5 and spec.relu_counts[2] <= 2
    assert True in calls and False in calls  # trained and validated through the hook


def test_retries_redo_a_round_and_keep_the_best_attempt():
    torch.manual_seed(0)
    X, Y = _data(128)
    # retry_ratio=0 and retry_floor=0: every round counts as a failure, so all attempts run
    spec = sparsify(SparseMLP(2, 1, [8, 8]), (X, Y), (X, Y), schedule=[4, 2], epochs_initial=3, epochs_search=2,
                    epochs_per_round=2, retries=2, retry_ratio=0.0, retry_floor=0.0, batch_size=64, progress=False)
    for k, info in enumerate(spec.meta["rounds"]):
        assert len(info["attempt_errors"]) == 3
        assert spec.val_errors[k + 1] == min(info["attempt_errors"])
        assert spec.relu_counts[k + 1] <= spec.budgets[k + 1]
    # without a jump nothing is redone
    spec = sparsify(SparseMLP(2, 1, [8, 8]), (X, Y), (X, Y), schedule=[4, 2], epochs_initial=3, epochs_search=2,
                    epochs_per_round=2, retries=2, retry_ratio=1e9, batch_size=64, progress=False)
    assert all(len(info["attempt_errors"]) == 1 for info in spec.meta["rounds"])


def test_schedule_and_model_errors():
    X, Y = _data(32)
    with pytest.raises(SparsifyError, match="decreasing"):
        sparsify(SparseMLP(2, 1, [8]), (X, Y), (X, Y), schedule=[4, 6], progress=False)
    with pytest.raises(SparsifyError, match="below"):
        sparsify(SparseMLP(2, 1, [8]), (X, Y), (X, Y), schedule=[8], progress=False)
    with pytest.raises(SparsifyError, match="GatedActivation"):
        sparsify(nn.Sequential(nn.Linear(2, 1)), (X, Y), (X, Y), schedule=[1], progress=False)


def test_count_relus_of_a_plain_relu_dynamics_mlp():
    from nn2mip.models.mlp import DynamicsMLP
    from nn2mip.sparsify import count_relus

    model = DynamicsMLP(3, 1, hidden=[5, 7])
    assert count_relus(model) == 12
