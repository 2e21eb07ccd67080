from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from nn2mip.errors import PassError
from nn2mip.ir import Graph
from nn2mip.passes import default_passes
from nn2mip.pipeline import Pass, PassManager, PassRecord, random_points


def _net(lo=-1.0, hi=1.0):
    rng = np.random.default_rng(0)
    g = Graph()
    g.add_input("x", 3, lo, hi)
    g.add_affine("h", {"x": rng.normal(size=(8, 3))}, rng.normal(size=8))
    g.add_activation("a", "h", [0, 1, 2, 0, 0, 1, 2, 0])
    g.add_affine("y", {"a": rng.normal(size=(2, 8))})
    g.set_outputs("y")
    return g


@dataclass
class NudgeBias(Pass):
    """A deliberately broken pass: changes the function."""

    name: ClassVar[str] = "nudge_bias"

    def run(self, graph):
        graph.node("y")["bias"] = graph.node("y")["bias"] + 1e-3
        return graph, False


@dataclass
class BreakShapes(Pass):
    """A deliberately broken pass: leaves a bias of the wrong size."""

    name: ClassVar[str] = "break_shapes"

    def run(self, graph):
        graph.node("y")["bias"] = np.zeros(5)
        return graph, True


@dataclass
class CountDown(Pass):
    """Reports a change ``n`` times, then none: the manager must stop after that."""

    name: ClassVar[str] = "count_down"
    n: int = 3
    calls: int = 0

    def run(self, graph):
        self.calls += 1
        return graph, self.calls <= self.n


def test_fixpoint_second_run_reports_no_change():
    g, changed = PassManager(default_passes()).run(_net())
    assert changed
    g2, changed2 = PassManager(default_passes()).run(g)
    assert not changed2


def test_manager_runs_until_no_pass_changes_and_respects_max_iterations():
    p = CountDown(n=3)
    pm = PassManager([p])
    pm.run(_net())
    assert p.calls == 4 and [r.changed for r in pm.log] == [True, True, True, False]
    p = CountDown(n=100)
    PassManager([p], max_iterations=5).run(_net())
    assert p.calls == 5


def test_debug_catches_a_pass_that_changes_the_function():
    with pytest.raises(PassError, match="nudge_bias"):
        PassManager(default_passes() + [NudgeBias()], debug=True).run(_net())
    PassManager(default_passes() + [NudgeBias()], debug=False).run(_net())  # not checked: no error


def test_debug_catches_a_pass_that_breaks_the_graph():
    with pytest.raises(PassError, match="break_shapes.*bias"):
        PassManager([BreakShapes()], debug=True).run(_net())


def test_debug_points_stay_inside_the_input_bounds():
    g = _net(lo=np.array([0.5, -2.0, 3.0]), hi=np.array([0.6, -1.0, 3.0]))
    pts = random_points(g, n=500)
    lb, ub = g.input_bounds()
    assert np.all(pts >= lb) and np.all(pts <= ub)
    gi = Graph()
    gi.add_input("x", 2, [-np.inf, 1.0], [0.0, np.inf])  # half-infinite sides
    gi.add_affine("y", {"x": np.eye(2)})
    gi.set_outputs("y")
    pts = random_points(gi, n=200)
    assert np.all(np.isfinite(pts)) and np.all(pts[:, 0] <= 0) and np.all(pts[:, 1] >= 1)


def test_record_keeps_the_ir_before_and_after_each_pass():
    pm = PassManager(default_passes(), record=True)
    g, _ = pm.run(_net())
    assert pm.initial_ir.startswith("Graph") and "act(h)" in pm.initial_ir
    assert all(isinstance(r, PassRecord) for r in pm.log)
    assert [r.name for r in pm.log[:4]] == ["drop_zero", "fold_identity", "interval_bounds", "stable_relu"]
    assert pm.log[-1].ir == str(g)
    text = pm.format_log()
    assert "before passes" in text and "drop_zero" in text and "binaries" in text
    assert text.count("Graph 'net'") == 1 + sum(r.changed for r in pm.log)
    assert "Graph" not in pm.format_log(ir=False)
    assert PassManager(default_passes()).run(_net())[0].summary() == g.summary()


def test_log_without_record_keeps_summaries_only():
    pm = PassManager(default_passes())
    pm.run(_net())
    assert pm.log and all(r.ir is None for r in pm.log)
    assert pm.log[-1].summary.zero == 0
