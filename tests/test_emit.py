"""emit(): big-M rows, binaries only for unstable ReLUs, constants, errors."""

import mip
import numpy as np
import pytest

import nn2mip
from nn2mip.emit import EmitRecord, emit
from nn2mip.errors import MissingBoundsError, ShapeError
from nn2mip.ir import ID, RELU, ZERO, Graph
from nn2mip.solvers import make_model

TOL = {"integer_tol": 1e-9, "infeas_tol": 1e-9}


def one_layer(W, b, kinds, lb=-1.0, ub=1.0, bounds=True):
    g = Graph("one")
    g.add_input("x", W.shape[1], lb, ub)
    g.add_affine("lin", {"x": W}, b)
    g.add_activation("act", "lin", kinds)
    g.set_outputs(["act"])
    if bounds:
        from nn2mip.passes import IntervalBounds
        IntervalBounds().run(g)
    return g


def solve_fixed(g, x):
    m = make_model("cbc")
    xs = [m.add_var(lb=float(v), ub=float(v)) for v in x]
    rec = EmitRecord()
    out = emit(g, m, [np.array(xs, dtype=object)], prefix="p_", record=rec)
    for k, v in TOL.items():
        setattr(m, k, v)
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    return np.array([e.x if not isinstance(e, float) else e for e in out]), m, rec


def test_big_m_exact_on_grid():
    rng = np.random.default_rng(0)
    W, b = rng.normal(size=(6, 3)), rng.normal(size=6) * 0.2
    g = one_layer(W, b, "relu")
    for x in rng.uniform(-1, 1, (10, 3)):
        y, m, rec = solve_fixed(g, x)
        np.testing.assert_allclose(y, np.maximum(W @ x + b, 0), atol=1e-8)
    # one binary per unstable unit; pre-activation bounds straddle zero
    pre_lb, pre_ub = g.node("lin")["lb"], g.node("lin")["ub"]
    assert rec.n_binaries == int(((pre_lb < 0) & (pre_ub > 0)).sum()) == m.num_int


def test_stable_relu_units_get_no_binary_even_without_the_pass():
    """A RELU-kind unit whose bounds show it stable is emitted as ID / zero, no binary."""
    W = np.eye(3)
    b = np.array([5.0, -5.0, 0.0])  # unit 0 always active, unit 1 always off, unit 2 unstable
    g = one_layer(W, b, [RELU, RELU, RELU])
    y, m, rec = solve_fixed(g, [0.5, 0.5, -0.5])
    np.testing.assert_allclose(y, [5.5, 0.0, 0.0], atol=1e-9)
    assert m.num_int == rec.n_binaries == 1


def test_zero_and_id_units_and_constants():
    W = np.array([[1.0, 2.0], [3.0, -1.0], [0.0, 0.0]])
    g = one_layer(W, np.array([0.1, 0.2, 0.7]), [ID, ZERO, RELU])
    m = make_model("cbc")
    out = emit(g, m, [np.array([0.5, 2.0], dtype=object)])  # float inputs: everything is constant
    assert m.num_cols == 0 and m.num_rows == 0
    np.testing.assert_allclose([float(e) for e in out], [0.1 + 0.5 + 4.0, 0.0, 0.7])


def test_linexpr_inputs_are_accepted():
    g = one_layer(np.array([[1.0, -1.0]]), np.zeros(1), "relu", lb=-2, ub=2)
    m = make_model("cbc")
    a = m.add_var(lb=0.3, ub=0.3)
    out = emit(g, m, [np.array([a + 1.0, 2 * a], dtype=object)])
    m.infeas_tol = 1e-9
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    assert abs(out[0].x - max(1.3 - 0.6, 0.0)) < 1e-8


def test_missing_bounds_error_names_the_node():
    g = one_layer(np.ones((2, 2)), np.zeros(2), "relu", lb=-np.inf, ub=np.inf)
    m = make_model("cbc")
    xs = np.array([m.add_var(lb=-mip.INF) for _ in range(2)], dtype=object)
    with pytest.raises(MissingBoundsError, match="'act'") as exc:
        emit(g, m, [xs])
    assert "input_bounds" in str(exc.value)
    assert "units [0, 1]" in str(exc.value)


def test_compile_without_bounds_is_missing_bounds_error():
    from torch import nn
    net = nn.Sequential(nn.Linear(2, 3), nn.ReLU(), nn.Linear(3, 1))
    with pytest.raises(MissingBoundsError, match="relu"):
        nn2mip.compile(net)


def test_wrong_number_of_inputs_is_shape_error():
    g = one_layer(np.ones((2, 2)), np.zeros(2), "relu")
    with pytest.raises(ShapeError):
        emit(g, make_model("cbc"), [np.zeros(3, dtype=object)])
    with pytest.raises(ShapeError):
        emit(g, make_model("cbc"), [np.zeros(2, dtype=object), np.zeros(2, dtype=object)])


def test_skip_edge_sharing_a_variable_is_merged():
    """An ID unit aliasing its parent's variable and a skip from the same parent: one column."""
    g = Graph("skip")
    g.add_input("x", 2, -1, 1)
    g.add_affine("h", {"x": np.array([[1.0, 1.0], [1.0, -1.0]])}, np.zeros(2))
    g.add_activation("a", "h", [ID, ID])
    g.add_affine("y", {"a": np.array([[1.0, 2.0]]), "h": np.array([[3.0, -1.0]])}, np.array([0.5]))
    g.set_outputs(["y"])
    from nn2mip.passes import IntervalBounds
    IntervalBounds().run(g)
    y, m, _ = solve_fixed(g, [0.2, 0.7])
    np.testing.assert_allclose(y, g.evaluate(np.array([0.2, 0.7])), atol=1e-9)


def test_rows_and_nonzeros_of_a_dense_layer():
    rng = np.random.default_rng(1)
    W = rng.normal(size=(16, 8))
    g = one_layer(W, np.zeros(16), "relu")
    m = make_model("cbc")
    rec = EmitRecord()
    emit(g, m, [np.array(_model_vars(m, 8), dtype=object)], record=rec)
    # 16 affine rows of 8+1 nonzeros, 3 rows of 3/2/2 nonzeros per unstable unit
    u = rec.n_binaries
    assert m.num_rows == 16 + 3 * u
    assert m.num_nz == 16 * 9 + u * (3 + 2 + 2)


def _model_vars(m, n):
    return [m.add_var(lb=-1, ub=1) for _ in range(n)]


def test_cbc_fast_rows_equal_the_api_rows():
    """CBC takes rows through its C API in bulk, HiGHS through LinExpr: same model, same values."""
    rng = np.random.default_rng(2)
    W = rng.normal(size=(12, 5))
    g = one_layer(W, rng.normal(size=12) * 0.1, "relu")
    x = rng.uniform(-1, 1, 5)
    results = []
    for solver in ("cbc", "highs"):
        m = make_model(solver)
        xs = np.array([m.add_var(lb=float(v), ub=float(v)) for v in x], dtype=object)
        out = emit(g, m, [xs])
        m.infeas_tol = m.integer_tol = 1e-9
        assert m.optimize() == mip.OptimizationStatus.OPTIMAL
        results.append((m.num_rows, m.num_cols, m.num_int, m.num_nz, [e.x for e in out],
                        [c.name for c in m.constrs][:3]))
    (r0, c0, i0, n0, y0, names0), (r1, c1, i1, n1, y1, names1) = results
    assert (r0, c0, i0, n0) == (r1, c1, i1, n1)
    assert names0 == names1
    np.testing.assert_allclose(y0, y1, atol=1e-8)
    np.testing.assert_allclose(y0, np.maximum(W @ x + g.node("lin")["bias"], 0), atol=1e-8)


# ReLU pre-activation bounds (lb, ub), one case per unit, and whether the unit needs a binary
# (lb < 0 < ub) -- the one definition (nn2mip.ir.binary_relus) every count must follow
INF = np.inf
EMITTABLE_CASES = [((-1.0, 1.0), 1), ((0.5, 2.0), 0), ((-2.0, -0.5), 0), ((0.0, INF), 0), ((-INF, 0.0), 0),
                   ((0.5, INF), 0), ((-INF, -1.0), 0), ((0.0, 0.0), 0), ((-3.0, 0.25), 1)]
UNBOUNDED_CASES = [((-1.0, INF), 1), ((-INF, 1.0), 1), ((-INF, INF), 1), ((np.nan, 1.0), 1)]


def every_case_graph(cases, extra_kinds=("id", "zero")):
    """One act layer whose ReLU units have the pre-activation bounds of ``cases``, plus ID and
    ZERO units with infinite bounds (never a binary)."""
    n = len(cases) + len(extra_kinds)
    g = Graph("cases")
    g.add_input("x", 1, -1.0, 1.0)
    g.add_affine("h", {"x": np.ones((n, 1))}, np.zeros(n))
    lb = [c[0][0] for c in cases] + [-INF] * len(extra_kinds)
    ub = [c[0][1] for c in cases] + [INF] * len(extra_kinds)
    g.node("h")["lb"], g.node("h")["ub"] = np.array(lb), np.array(ub)
    g.add_activation("act", "h", ["relu"] * len(cases) + list(extra_kinds))
    g.set_outputs(["act"])
    return g


def test_summary_gnn_table_and_emission_agree_on_every_relu_case():
    from nn2mip.emit import check_emittable
    from nn2mip.frontends.gnn import instance_binaries

    g = every_case_graph(EMITTABLE_CASES)
    want = sum(c[1] for c in EMITTABLE_CASES)
    s = g.summary()
    assert (s.binaries, s.unstable_relu, s.unbounded_relu) == (want, want, 0)
    assert sum(instance_binaries(g).values()) == want
    check_emittable(g)
    g.lint(require_bounds=True)  # a ReLU stable on one side may keep an infinite other bound
    m = make_model("cbc")
    rec = EmitRecord()
    emit(g, m, [np.array([m.add_var(lb=-1.0, ub=1.0)], dtype=object)], record=rec)
    assert rec.n_binaries == m.num_int == want
    assert [int(j) for j in rec.binaries["act"][0]] == [i for i, c in enumerate(EMITTABLE_CASES) if c[1]]

    # a ReLU that may take both signs with an infinite (or unknown) bound needs a binary that
    # big-M cannot write: counted as unbounded, and every check refuses it naming node and units
    g = every_case_graph(EMITTABLE_CASES + UNBOUNDED_CASES)
    bad = list(range(len(EMITTABLE_CASES), len(EMITTABLE_CASES) + len(UNBOUNDED_CASES)))
    s = g.summary()
    assert (s.binaries, s.unstable_relu, s.unbounded_relu) == (want + len(bad), want, len(bad))
    assert sum(instance_binaries(g).values()) == want + len(bad)
    for check in (check_emittable,
                  lambda g: emit(g, (m := make_model("cbc")), [np.array([m.add_var(lb=-1.0, ub=1.0)], dtype=object)])):
        with pytest.raises(MissingBoundsError, match=r"node 'act'.*units \[" + ", ".join(map(str, bad)) + r"\]"):
            check(g)
    with pytest.raises(MissingBoundsError, match="input_bounds"):
        check_emittable(g)
    with pytest.raises(nn2mip.errors.IRLintError, match="infinite pre-activation"):
        g.lint(require_bounds=True)
