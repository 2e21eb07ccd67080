import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nn2mip.errors import PassError, ShapeError
from nn2mip.passes import DataBounds, IntervalBounds, StableRelu, default_passes
from nn2mip.pipeline import PassManager

SETTINGS = settings(max_examples=30, deadline=None)


@SETTINGS
@given(data=st.data(), margin=st.sampled_from([0.0, 0.05, 0.5]))
def test_data_bounds_contain_the_data_and_are_marked_unsound(gen, data, margin):
    g = data.draw(gen.ir_graphs())
    IntervalBounds().run(g)
    pts = gen.points(g, n=200, seed=3)
    sound = g.copy()
    g, _ = DataBounds(data=pts, margin=margin).run(g)
    g.lint()
    assert g.meta["unsound_bounds"] is True and "data_bounds" in g.meta["unsound_reason"]
    for n, v in g.evaluate_all(pts).items():
        d = g.node(n)
        assert np.all(v >= d["lb"]) and np.all(v <= d["ub"]), n
        assert np.all(d["lb"] >= sound.node(n)["lb"]) and np.all(d["ub"] <= sound.node(n)["ub"])


def test_data_bounds_are_tighter_than_sound_ones_and_unsound_off_data(gen):
    import torch

    from nn2mip.frontends.torch_sequential import lower
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 32), torch.nn.ReLU(), torch.nn.Linear(32, 32), torch.nn.ReLU(),
                              torch.nn.Linear(32, 2)).double()
    g = lower(net)
    g.set_input_bounds(-1, 1)
    sound, _ = PassManager(default_passes()).run(g.copy())
    data = np.random.default_rng(0).uniform(-0.2, 0.2, (300, 3))  # data in a small part of the box
    pm = PassManager([DataBounds(data=data)] + default_passes(), debug=True)  # checked on the data
    fast, _ = pm.run(g.copy())
    assert fast.summary().binaries < sound.summary().binaries
    np.testing.assert_allclose(fast.evaluate(data), net(torch.tensor(data)).detach().numpy(), atol=1e-9)
    # off the data the MIP's network may differ: that is what "unsound" means
    far = gen.points(g, n=2000, seed=5)
    assert not np.allclose(fast.evaluate(far), net(torch.tensor(far)).detach().numpy(), atol=1e-6)
    # the debug check on random points (not the data) catches it
    broken = g.copy()
    with pytest.raises(PassError, match="stable_relu"):
        PassManager([DataBounds(data=data, max_check_points=0), IntervalBounds(), StableRelu()],
                    debug=True).run(broken)


def test_data_bounds_errors():
    g = _tiny()
    with pytest.raises(ShapeError, match="needs data"):
        DataBounds()
    with pytest.raises(ShapeError, match="columns"):
        DataBounds(data=np.zeros((4, 3))).run(g)
    with pytest.raises(ShapeError, match="outside"):
        DataBounds(data=np.full((4, 2), 5.0)).run(g)


def _tiny():
    from nn2mip.ir import Graph
    g = Graph()
    g.add_input("x", 2, -1, 1)
    g.add_affine("h", {"x": np.ones((2, 2))})
    g.set_outputs("h")
    return g
