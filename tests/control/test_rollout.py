import numpy as np
import torch

from nn2mip.control.rollout import evaluate, predict, rollout


def test_rollout_history_window_order():
    """History 2: input = (y_{t-1}, y_t, u_{t-1}, u_t); check against a hand-written loop."""
    torch.manual_seed(0)
    s, a, h = 2, 1, 2
    net = torch.nn.Sequential(torch.nn.Linear(h * (s + a), 5), torch.nn.ReLU(), torch.nn.Linear(5, s)).double()
    ys = np.array([[0.1, 0.2], [0.3, -0.1]])
    us = np.array([[0.5]])
    plan = np.array([[0.2], [-0.4], [0.9]])
    out = predict(net, ys, us, plan)
    y_win, u_prev = list(ys), us[0]
    expected = [ys[-1]]
    for u in plan:
        x = np.concatenate([y_win[-2], y_win[-1], u_prev, u])
        y = net(torch.tensor(x[None])).detach().numpy()[0]
        expected.append(y)
        y_win.append(y)
        u_prev = u
    np.testing.assert_allclose(out, np.array(expected), atol=1e-12)


def test_rollout_batched_and_differentiable():
    net = torch.nn.Sequential(torch.nn.Linear(2, 3), torch.nn.ReLU(), torch.nn.Linear(3, 1)).double()
    acts = torch.zeros(4, 3, 1, dtype=torch.float64, requires_grad=True)
    out = rollout(net, np.array([[0.5]]), np.zeros((0, 1)), acts)
    assert out.shape == (4, 4, 1)
    out.sum().backward()
    assert acts.grad is not None and acts.grad.shape == acts.shape


def test_evaluate_one_per_plan():
    from nn2mip.control.costs import Cost
    from nn2mip.control.toy import point_mass_model

    net = point_mass_model()
    plans = np.array([np.ones((2, 2)), -np.ones((2, 2))])
    c = evaluate(net, np.array([[0.0, 0.0]]), np.zeros((0, 2)), plans, Cost("l1"), [1.0, 1.0])
    # +1: states (0.5,0.5),(1,1) -> cost 1 + 0; -1: (-.5,-.5),(-1,-1) -> 3 + 4
    np.testing.assert_allclose(c, [1.0, 7.0], atol=1e-12)
