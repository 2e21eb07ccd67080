from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from nn2mip.errors import PassError, PipelineError, RegistryError
from nn2mip.ir import Graph
from nn2mip.passes import (
    DropZero,
    FoldIdentity,
    IntervalBounds,
    LpBounds,
    StableRelu,
    SymbolicBounds,
    default_passes,
    registry,
)
from nn2mip.pipeline import Pass, PassManager, PassRecord, build_pipeline, random_points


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


def test_pipeline_from_a_string_equals_the_pipeline_from_objects():
    text = "drop_zero,fold_identity(max_growth=2.0), interval_bounds(reset=True),stable_relu,symbolic_bounds"
    objects = [DropZero(), FoldIdentity(max_growth=2.0), IntervalBounds(reset=True), StableRelu(), SymbolicBounds()]
    assert build_pipeline(text) == objects
    assert build_pipeline(text.split(",")) == objects  # a list of names works alike
    from_text, from_objects = PassManager(build_pipeline(text)), PassManager(objects)
    g1, _ = from_text.run(_net())
    g2, _ = from_objects.run(_net())
    assert str(g1) == str(g2) and g1.summary() == g2.summary()
    assert [(r.name, r.changed) for r in from_text.log] == [(r.name, r.changed) for r in from_objects.log]
    assert g1.summary().binaries < _net().summary().binaries  # the passes did something


def test_default_expands_in_place_and_objects_mix_with_names():
    assert build_pipeline("default") == default_passes()
    lp = LpBounds(max_units=5)
    assert build_pipeline(["default", lp, StableRelu]) == default_passes() + [lp, StableRelu()]
    assert build_pipeline("default,lp_bounds(max_units=5, solver='highspy')") == default_passes() + [lp]
    assert build_pipeline([lp])[0] is lp  # objects are used as given
    assert build_pipeline(p for p in ("stable_relu", lp)) == [StableRelu(), lp]  # any iterable


def test_every_registered_pass_is_its_class_name():
    for name, cls in registry.items():
        assert cls.name == name and issubclass(cls, Pass)


def test_unknown_pass_lists_the_registered_ones():
    with pytest.raises(RegistryError) as info:
        build_pipeline("drop_zero,drop_zeros")
    msg = str(info.value)
    assert "unknown pass 'drop_zeros'" in msg
    for name in ("drop_zero", "fold_identity", "interval_bounds", "stable_relu", "symbolic_bounds", "lp_bounds"):
        assert name in msg


@pytest.mark.parametrize("spec, needle", [
    ("interval_bounds(rest=True)", "no option(s) rest; its options: reset"),
    ("stable_relu(x=1)", "its options: none"),
    ("interval_bounds(reset=", "does not parse"),
    ("interval_bounds(True)", "name(key=value"),
    ("lp_bounds(max_units=many)", "option max_units is not a literal"),
    (" , ", "names no pass"),
    ("default(x=1)", "takes no options"),
    (42, "a string of pass names or a list"),
    ([3], "is not a pass"),
])
def test_bad_pipeline_specs_say_what_is_wrong(spec, needle):
    with pytest.raises(PipelineError) as info:
        build_pipeline(spec)
    assert needle in str(info.value)


def test_split_keeps_commas_inside_options():
    assert build_pipeline("lp_bounds(max_units=3, time_limit=1.5),stable_relu") == [
        LpBounds(max_units=3, time_limit=1.5), StableRelu()]
