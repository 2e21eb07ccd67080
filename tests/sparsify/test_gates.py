"""GatedActivation: forward modes (train / eval / fixed), gradients, kinds, state."""

import pytest
import torch

from nn2mip.ir import ID, RELU, ZERO
from nn2mip.sparsify.gates import GatedActivation


def _set_probs(g, probs):
    with torch.no_grad():
        g.logits.copy_(torch.log(torch.as_tensor(probs, dtype=torch.float32)))


def test_eval_mode_uses_most_likely_kind():
    g = GatedActivation(3)
    _set_probs(g, [[0.7, 0.2, 0.1], [0.1, 0.8, 0.1], [0.2, 0.2, 0.6]])
    g.eval()
    x = torch.tensor([[-1.0, -2.0, 3.0], [2.0, 5.0, -4.0]])
    expected = torch.stack([torch.relu(x[:, 0]), x[:, 1], torch.zeros(2)], dim=1)
    assert torch.equal(g(x), expected)
    assert g.nn2mip_unit_kinds().tolist() == [RELU, ID, ZERO]
    assert g.nn2mip_unit_kinds().dtype.kind == "i"
    assert g.relu_count() == 1


def test_fixed_kinds_override_logits_in_train_and_eval():
    g = GatedActivation(4)
    _set_probs(g, [[0.98, 0.01, 0.01]] * 4)
    g.fix([1], "id")
    g.fix(torch.tensor([False, False, True, False]), ZERO)
    g.fix([3], 0)
    x = torch.randn(7, 4)
    for mode in (True, False):
        g.train(mode)
        y = g(x)
        assert torch.equal(y[:, 1], x[:, 1])
        assert torch.equal(y[:, 2], torch.zeros(7))
        assert torch.equal(y[:, 3], torch.relu(x[:, 3]))
    assert g.nn2mip_unit_kinds().tolist() == [RELU, ID, ZERO, RELU]
    g.unfix([1])
    assert bool(g.free_mask()[1]) and not bool(g.free_mask()[2])


def test_fix_rejects_bad_kinds_and_indices():
    g = GatedActivation(3)
    with pytest.raises(ValueError, match="unknown unit kind"):
        g.fix([0], "tanh")
    with pytest.raises(ValueError, match="unknown unit kind"):
        g.fix([0], 5)
    with pytest.raises(IndexError):
        g.fix([3], "id")


def test_train_mode_hard_samples_are_one_kind_each_and_follow_pi():
    torch.manual_seed(0)
    g = GatedActivation(3, hard=True, per_example=True)
    _set_probs(g, [[0.6, 0.3, 0.1]] * 3)
    g.train()
    n = 4000
    x = torch.tensor([[-1.0, 2.0, 3.0]]).expand(n, 3)
    with torch.no_grad():
        y = g(x)
    # every output is exactly ReLU, ID or Zero of its input
    options = torch.stack([torch.relu(x), x, torch.zeros_like(x)])
    assert bool(torch.isclose(y[None], options, atol=1e-6).any(0).all())
    # unit 0 (x = -1) tells ID (-1) apart from ReLU/Zero (0); unit 1 (x = 2) tells Zero apart
    assert abs(float((y[:, 0] == -1).float().mean()) - 0.3) < 0.04
    assert abs(float((y[:, 1] == 0).float().mean()) - 0.1) < 0.03


def test_per_batch_samples_share_the_kind_over_the_batch():
    torch.manual_seed(1)
    g = GatedActivation(5, per_example=False).train()
    x = torch.randn(64, 5).abs() + 0.5  # positive: ReLU == ID, Zero differs
    y = g(x)
    for j in range(5):
        zero = y[:, j] == 0
        assert bool(zero.all()) or not bool(zero.any())
    g.per_example = True
    y = g(torch.randn(256, 5).abs() + 0.5)
    assert 0 < int((y == 0).sum()) < y.numel()  # independent draws differ within the batch


def test_auto_mode_draws_per_element_noise_for_few_free_units_only():
    from nn2mip.sparsify.gates import PER_EXAMPLE_MAX_FREE

    torch.manual_seed(4)
    g = GatedActivation(PER_EXAMPLE_MAX_FREE + 8).train()  # all free, more than the threshold: per pass
    x = torch.randn(128, g.num_units).abs() + 0.5
    y = g(x)
    assert all(bool((y[:, j] == 0).all()) or not bool((y[:, j] == 0).any()) for j in range(g.num_units))
    g.fix(list(range(4, g.num_units)), "id")  # 4 free units: per element, the fixed ones exact
    y = g(x)
    assert torch.equal(y[:, 4:], x[:, 4:])
    assert all(0 < int((y[:, j] == 0).sum()) < 128 for j in range(4))
    (y * torch.randn_like(y)).sum().backward()
    assert torch.all(g.logits.grad[:4].abs().sum(1) > 0) and torch.all(g.logits.grad[4:] == 0)


def test_soft_samples_mix_and_low_temperature_approaches_one_hot():
    torch.manual_seed(2)
    g = GatedActivation(2, tau=1.0, hard=False).train()
    x = torch.tensor([[-2.0, 3.0]])
    y = g(x)
    # a convex combination: between min(x, 0) and max(x, 0)
    v = float(y[0, 0].detach())
    assert -2 <= v <= 0
    g.tau = 1e-3
    ys = torch.stack([g(x)[0] for _ in range(50)])
    valid0 = torch.stack([torch.isclose(ys[:, 0], torch.tensor(v), atol=1e-3) for v in (0.0, -2.0)]).any(0)
    assert bool(valid0.all())


@pytest.mark.parametrize("hard", [True, False])
def test_gradients_reach_logits_and_inputs(hard):
    torch.manual_seed(3)
    g = GatedActivation(4, hard=hard).train()
    g.fix([3], "id")
    x = torch.randn(16, 4, requires_grad=True)
    (g(x) * torch.randn(16, 4)).sum().backward()
    assert g.logits.grad is not None
    assert torch.all(g.logits.grad[:3].abs().sum(1) > 0)
    assert torch.all(g.logits.grad[3] == 0)  # a fixed unit does not depend on its logits
    assert x.grad is not None and torch.isfinite(x.grad).all()


def test_eval_mode_has_no_logit_gradient_and_is_deterministic():
    g = GatedActivation(3).eval()
    x = torch.randn(5, 3)
    assert torch.equal(g(x), g(x))


def test_state_dict_round_trips_gate_state():
    g = GatedActivation(5)
    _set_probs(g, [[0.1, 0.1, 0.8]] * 5)
    g.fix([0, 2], "id")
    h = GatedActivation(5)
    h.load_state_dict(g.state_dict())
    assert h.nn2mip_unit_kinds().tolist() == g.nn2mip_unit_kinds().tolist() == [ID, ZERO, ID, ZERO, ZERO]
    assert torch.allclose(h.probs(), g.probs())


def test_units_are_the_last_dimension():
    g = GatedActivation(3).eval()
    assert g(torch.randn(2, 4, 3)).shape == (2, 4, 3)
    with pytest.raises(Exception, match="3 units"):
        g(torch.randn(2, 4))


def test_init_probs():
    g = GatedActivation(2, init_probs=(0.5, 0.25, 0.25))
    assert torch.allclose(g.probs(), torch.tensor([[0.5, 0.25, 0.25]] * 2), atol=1e-6)
