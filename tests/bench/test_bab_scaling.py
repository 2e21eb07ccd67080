"""bench/bab_scaling.py: a --quick sweep on random tiny models writes the summary, the rows and the
figure, and every bound in them is below every plan's cost (its own and the other planner's)."""

import json

import numpy as np
import pytest
import torch

TOL = 1e-6


def below(bound, cost):
    """``bound <= cost`` up to the float32 rounding of the torch model's cost."""
    return bound <= cost + TOL * (1.0 + abs(cost))


@pytest.fixture(scope="module")
def bench(load_bench):
    return load_bench("bab_scaling")


@pytest.fixture(scope="module")
def quick_run(bench, tmp_path_factory):
    prefix = tmp_path_factory.mktemp("scaling") / "scaling"
    assert bench.main(["--quick", "--output", str(prefix)]) == 0
    return prefix, json.loads(prefix.with_suffix(".json").read_text())


def test_random_models_lower_exactly_and_count_their_relus(bench):
    """The --quick models: the IR graph they lower to computes the torch forward pass."""
    for hidden in bench.QUICK_HIDDEN:
        model, meta = bench.bab.random_model(hidden, seed=1)
        assert model.relu_count() == sum(hidden) and (meta["obs_dim"], meta["action_dim"]) == (8, 4)
        x = np.random.default_rng(0).uniform(0, 512, size=(20, 12))
        with torch.no_grad():
            y = model(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
        g = model.nn2mip_lower()
        assert np.allclose(np.stack([g.evaluate(xi) for xi in x]), y, rtol=1e-4, atol=1e-3)


def test_quick_run_writes_summary_rows_and_figure(quick_run):
    prefix, out = quick_run
    assert prefix.with_suffix(".png").stat().st_size > 1000
    rows, summary = out["rows"], out["summary"]
    assert len(rows) == 2 * 2 * 1  # two models, horizons 1 and 2, one problem
    assert sorted({r["relus"] for r in rows}) == [3, 8]
    assert [m["relus"] for m in summary["models"]] == [3, 8]
    for m in summary["models"]:
        w = m["relaxation_width_h1"]  # sound bounds contain every sampled next state
        assert w["forward_width"] >= w["sampled_width"] * (1 - 1e-6) and w["crown_width"] >= w["sampled_width"] * (1 - 1e-6)
        assert sorted(m["horizons"]) == ["1", "2"]
        for h in m["horizons"].values():
            assert h["problems"] == 1 and h["mip_built"] == 1
            for key in ("bab_ratio_median", "bab_certified_gap_median", "mip_ratio_median", "mip_found",
                        "mip_certified_gap_median", "mip_size", "mppi_cost_median"):
                assert key in h
            assert h["mip_size"]["vars"] > 0 and h["mip_size"]["binaries"] > 0
    for r in rows:
        assert set(r) >= {"model", "relus", "horizon", "problem", "budget_s", "bab", "mppi", "mip"}
        assert r["bab"]["ratio"] == pytest.approx(r["bab"]["cost"] / r["mppi"]["cost"])
        assert r["mip"]["built"] and r["mip"]["found"] == (r["mip"]["plan_source"] == "solver")
        assert r["mip"]["ratio"] == pytest.approx(r["mip"]["cost"] / r["mppi"]["cost"])


def test_every_bound_is_below_every_plan(quick_run):
    """BaB's certified bound <= its plan's cost and CBC's bound <= the MIP's plan's, and each
    planner's bound is below the other's plan too (independent checks of the certificates); where
    CBC proves its optimum, neither BaB's nor MPPI's plan is cheaper."""
    rows = quick_run[1]["rows"]
    # these MIPs have 3-16 binaries: CBC bounds them within the budget, bar a badly loaded machine
    assert any(r["mip"]["best_bound"] is not None for r in rows)
    for r in rows:
        b, m, mppi = r["bab"], r["mip"], r["mppi"]
        assert below(b["best_bound"], b["cost"]) and below(b["best_bound"], m["cost"])
        assert below(b["best_bound"], mppi["cost"])
        assert b["certified_gap"] == pytest.approx((b["cost"] - b["best_bound"]) / b["cost"])
        if m["best_bound"] is None:  # no bound from CBC: no certified gap either
            assert m["certified_gap"] is None and m["status"] != "optimal"
            continue
        assert below(m["best_bound"], m["cost"]) and below(m["best_bound"], b["cost"])
        assert below(m["best_bound"], mppi["cost"])
        assert 0.0 <= m["certified_gap"] <= 1.0
        assert m["certified_gap"] == pytest.approx(max((m["cost"] - m["best_bound"]) / m["cost"], 0.0), abs=1e-6)
        if m["status"] == "optimal":
            assert below(m["cost"], b["cost"]) and below(m["cost"], mppi["cost"])


def test_certified_gap_rounding_and_missing_bounds(bench):
    assert bench.certified_gap(10.0, 9.0) == pytest.approx(0.1)
    assert bench.certified_gap(10.0, None) is None and bench.certified_gap(10.0, float("-inf")) is None
    assert bench.certified_gap(1000.0, 1000.0 + 1e-4) == 0.0  # float32 rounding at a proven optimum
    assert bench.certified_gap(10.0, 10.5) == pytest.approx(-0.05)  # a wrong bound stays visible


def test_models_or_quick_required(bench):
    with pytest.raises(SystemExit):
        bench.main([])
