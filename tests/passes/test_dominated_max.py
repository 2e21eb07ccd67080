"""The dominated-element pass: max-window elements that can never be the max are dropped, a
window left with one element needs no binary, and the optimum does not move."""

from __future__ import annotations

import mip
import numpy as np
import pytest
import scipy.sparse as sp

from nn2mip.emit import EmitRecord, emit
from nn2mip.ir import Graph
from nn2mip.passes import DominatedMax, IntervalBounds
from nn2mip.pipeline import PassManager, random_points


def _graph(shift=(0.0, 5.0, 0.0, 0.5, 3.0, 3.2)):
    """Six shifted copies of four inputs in [0, 1]; windows {0,1} (1 dominates 0), {2,3} (overlap),
    {4,5} (overlap), {1} and {0, 2}."""
    g = Graph("dom")
    g.add_input("x", 4, 0.0, 1.0)
    W = sp.csr_array(np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1],
                               [1, -1, 0, 0], [0, 0, -1, 1]], float))
    g.add_affine("a", {"x": W}, np.asarray(shift))
    g.add_max("m", "a", [[0, 1], [2, 3], [4, 5], [1], [0, 2]])
    g.add_affine("y", {"m": np.array([[1.0, -2.0, 1.5, 0.5, -1.0]])})
    g.set_outputs("y")
    IntervalBounds().run(g)
    return g


def _multi_elements(g, n):
    lens = np.diff(g.node(n)["ptr"])
    return int(lens[lens >= 2].sum())


def _optimum(g, sense=mip.MAXIMIZE):
    m = mip.Model(sense=sense, solver_name=mip.CBC)
    m.verbose = 0
    lb, ub = g.input_bounds()
    xs = [m.add_var(lb=lb[i], ub=ub[i]) for i in range(g.input_size)]
    rec = EmitRecord()
    out = emit(g, m, [np.array(xs, dtype=object)], record=rec)
    m.objective = mip.xsum(o for o in out) + 0
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    return m.objective_value, rec.n_binaries, np.array([v.x for v in xs])


def test_dominated_elements_are_dropped_and_the_optimum_stays():
    g = _graph()
    assert _multi_elements(g, "m") == 8
    before, bins_naive, _ = _optimum(g.copy())
    X = random_points(g, n=4000, seed=0)
    h, changed = DominatedMax().run(g.copy())
    assert changed
    h.lint(require_bounds=True)
    # {0,1} keeps 1 only; {2,3}, {4,5} and {0,2} keep both: 6 elements with binaries
    assert h.node("m")["idx"].tolist() == [1, 2, 3, 4, 5, 1, 0, 2]
    assert _multi_elements(h, "m") == 6
    np.testing.assert_allclose(h.evaluate(X), g.evaluate(X), atol=1e-12)
    after, bins, _ = _optimum(h)
    assert bins == 6 and bins_naive == 6  # emission applies the same rule
    assert after == pytest.approx(before, abs=1e-7)
    assert after >= g.evaluate(X).max() - 1e-9  # no sample beats the optimum
    assert h.summary().max_binaries == 6


def test_a_max_node_left_with_single_elements_becomes_an_affine_selection():
    g = Graph("sel")
    g.add_input("x", 2, 0.0, 1.0)
    g.add_affine("a", {"x": np.array([[1.0, 0], [0, 1], [1, 1]])}, [0.0, 2.0, 5.0])
    g.add_max("m", "a", [[0, 1], [1, 2], [2]])
    g.set_outputs("m")
    IntervalBounds().run(g)
    X = random_points(g, n=500, seed=1)
    h, _ = PassManager([DominatedMax()]).run(g.copy())
    assert h.op("m") == "affine" and sp.issparse(h.weight("a", "m"))
    assert h.summary().binaries == 0
    np.testing.assert_allclose(h.evaluate(X), g.evaluate(X), atol=1e-12)
    _, bins, _ = _optimum(h)
    assert bins == 0


def test_unbounded_candidates_are_refused_by_emission():
    g = Graph("inf")
    g.add_input("x", 2)  # no bounds
    g.add_max("m", "x", [[0, 1]])
    g.set_outputs("m")
    from nn2mip.emit import check_emittable
    from nn2mip.errors import MissingBoundsError

    with pytest.raises(MissingBoundsError, match="max windows"):
        check_emittable(g)
    m = mip.Model(solver_name=mip.CBC)
    with pytest.raises(MissingBoundsError, match="max window 0"):
        emit(g, m, [np.array([m.add_var(lb=-mip.INF), m.add_var(lb=-mip.INF)], dtype=object)])
