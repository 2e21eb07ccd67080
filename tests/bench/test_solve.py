"""bench/solve.py: the per-cell summary, the root bound, and the references (Gurobi, OMLT, highspy, SCIP)."""

import argparse
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from nn2mip.errors import Nn2mipError

BENCH = Path(__file__).resolve().parents[2] / "bench" / "solve.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_solve", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cell_summary_counts_proofs_within_each_limit(bench):
    rows = [{"status": "optimal", "wall_s": 0.5, "root_gap": 0.1, "gap": 0.0, "binaries": 10},
            {"status": "optimal", "wall_s": 5.0, "root_gap": 0.3, "gap": 0.0, "binaries": 12},
            {"status": "feasible", "wall_s": 60.0, "root_gap": None, "gap": 0.2, "binaries": 14}]
    s = bench.cell_summary(rows)
    assert s["proven_within_1s"] == pytest.approx(1 / 3)
    assert s["proven_within_10s"] == pytest.approx(2 / 3)
    assert s["median_time_to_optimal_s"] is None  # not every problem proven: no median time to optimality
    assert s["median_root_gap"] == pytest.approx(0.2)
    assert s["median_binaries"] == 12


def test_root_bound_is_a_valid_bound_below_the_optimum(bench):
    """The root LP bound of a minimisation lies at or below the proven optimum."""
    import nn2mip

    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2)).double()
    prog = nn2mip.compile(net, horizon=2, state_dim=2, action_dim=1, state_bounds=([-3, -3], [3, 3]),
                          action_bounds=([-1], [1]), initial=[0.5, -0.5])
    prog.minimize_distance([1.0, 1.0], norm="l1")
    root = bench.root_bound(prog, 5.0)
    sol = prog.solve(time_limit=30)
    assert sol.status == "optimal"
    assert root <= sol.objective + 1e-7


# ---------------------------------------------------------------- references: Gurobi, OMLT, highspy
def _dyn(seed=0):
    """A small residual DynamicsMLP with a fitted-looking (non-identity) normalisation."""
    from nn2mip.models.mlp import DynamicsMLP

    torch.manual_seed(seed)
    model = DynamicsMLP(2, 1, hidden=(6, 5)).double().eval()
    model.set_normalization([0.2, -0.1, 0.05], [1.5, 0.8, 0.6], [0.1, -0.2], [0.7, 1.3])
    return model


PROBLEM = (np.array([0.5, -0.5]), np.array([1.2, 0.9]))
BOXES = ((np.array([-3.0, -3.0]), np.array([3.0, 3.0])), (np.array([-1.0]), np.array([1.0])))


def _nn2mip_optimum(bench, model, H, gap=1e-6):
    prog, _ = bench.build(model, PROBLEM, H, BOXES, "bigm", "symbolic", None)
    sol = prog.solve(time_limit=60, gap=gap)
    assert sol.status == "optimal"
    return sol, prog


def test_omlt_network_with_fixed_actions_reproduces_the_torch_rollout(bench):
    """OMLT's chained blocks (the layers, OffsetScaling for the normalisation, the residual) are
    the model: with the actions fixed, the only feasible states are the torch rollout's."""
    pytest.importorskip("omlt", reason="the OMLT reference needs the bench extra (omlt)")
    pytest.importorskip("pyomo", reason="the OMLT reference needs the bench extra (pyomo)")
    model, H = _dyn(), 3
    peer = bench.OmltMpc(model, PROBLEM, H, BOXES, "bigm", gap=1e-6)
    acts = np.array([[0.7], [-0.4], [0.2]])
    for t in range(H):
        peer.model.u[t, 0].fix(float(acts[t, 0]))
    peer.opt.update()  # the persistent solver takes the fixings
    rec = peer.solve(30.0)
    assert rec["status"] == "optimal"
    expect = model.rollout(torch.as_tensor(PROBLEM[0])[None], None, torch.as_tensor(acts)).detach().numpy()
    got = np.array([[peer.model.x[t, i].value for i in range(2)] for t in range(1, H + 1)])
    np.testing.assert_allclose(got, expect, atol=1e-6)
    assert rec["objective"] == pytest.approx(bench.plan_cost(model, PROBLEM, acts), abs=1e-6)


@pytest.mark.parametrize("formulation", ["bigm", "partition"])
def test_omlt_optimum_equals_nn2mip_optimum(bench, formulation):
    """The peer solves the same problem: its optimum is nn2mip's, its plan costs what it claims."""
    pytest.importorskip("omlt", reason="the OMLT reference needs the bench extra (omlt)")
    pytest.importorskip("pyomo", reason="the OMLT reference needs the bench extra (pyomo)")
    model, H = _dyn(1), 2
    sol, _ = _nn2mip_optimum(bench, model, H)
    peer = bench.OmltMpc(model, PROBLEM, H, BOXES, formulation, gap=1e-6)
    rec = peer.solve(60.0)
    assert rec["status"] == "optimal"
    assert rec["objective"] == pytest.approx(sol.objective, rel=1e-5, abs=1e-6)
    assert bench.plan_cost(model, PROBLEM, rec["actions"]) == pytest.approx(rec["objective"], abs=1e-5)
    assert peer.root_bound() <= rec["objective"] + 1e-6


def test_highspy_route_solves_nn2mips_model_to_its_optimum(bench):
    model, H = _dyn(2), 2
    sol, prog = _nn2mip_optimum(bench, model, H)
    bench.one_thread_highspy()
    rec = bench.solve_highspy(prog, 60.0, 1e-6)
    assert rec["status"] == "optimal"
    assert rec["objective"] == pytest.approx(sol.objective, rel=1e-5, abs=1e-6)
    assert bench.plan_cost(model, PROBLEM, rec["actions"]) == pytest.approx(rec["objective"], abs=1e-5)
    assert rec["bound"] <= rec["objective"] + 1e-9


@pytest.mark.parametrize("formulation", ["bigm", "ideal"])
def test_scip_route_solves_nn2mips_model_to_its_optimum(bench, formulation):
    """SCIP (PySCIPOpt) on nn2mip's model written to MPS, the ideal formulation's root cuts included:
    the optimum of CBC's independent solve, a plan whose torch rollout costs that much, and a
    proven bound at or below it; a stop at a tiny time limit proves nothing above the optimum."""
    model, H = _dyn(2), 2
    sol, _ = _nn2mip_optimum(bench, model, H)
    prog, _ = bench.build(model, PROBLEM, H, BOXES, formulation, "symbolic", None)
    rec = bench.solve_scip(prog, 60.0, 1e-6)
    assert rec["status"] == "optimal"
    assert rec["objective"] == pytest.approx(sol.objective, rel=1e-5, abs=1e-6)
    assert bench.plan_cost(model, PROBLEM, rec["actions"]) == pytest.approx(rec["objective"], abs=1e-5)
    assert rec["bound"] <= rec["objective"] + 1e-9
    prog, _ = bench.build(model, PROBLEM, H, BOXES, formulation, "symbolic", None)
    quick = bench.solve_scip(prog, 0.01, 1e-6)
    assert quick["status"] in ("optimal", "feasible", "no_solution")
    assert quick["bound"] is None or quick["bound"] <= sol.objective + 1e-6 * (1 + abs(sol.objective))


def test_highspy_route_runs_after_highs_started_with_another_thread_count(tmp_path):
    """HiGHS' scheduler is fixed by a process's first run; the route must still solve after a run
    with the default count (nn2mip's LP bounds make one) instead of failing on threads=1. In a
    child process, so this test's scheduler does not leak into the others."""
    import subprocess
    import sys

    script = tmp_path / "route.py"
    script.write_text(f"""
import importlib.util, sys
import highspy, numpy as np, torch
h = highspy.Highs(); h.setOptionValue("output_flag", False); h.addVar(0.0, 1.0); h.run()
sys.path.insert(0, {str(BENCH.parent)!r})
spec = importlib.util.spec_from_file_location("bench_solve", {str(BENCH)!r})
b = importlib.util.module_from_spec(spec); spec.loader.exec_module(b)
from nn2mip.models.mlp import DynamicsMLP
torch.manual_seed(2)
m = DynamicsMLP(2, 1, hidden=(6, 5)).double().eval()
boxes = ((np.array([-3.0, -3.0]), np.array([3.0, 3.0])), (np.array([-1.0]), np.array([1.0])))
prog, _ = b.build(m, (np.array([0.5, -0.5]), np.array([1.2, 0.9])), 2, boxes, "bigm", "symbolic", None)
print(b.solve_highspy(prog, 60.0, 1e-6)["status"])
""")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "optimal"


def _gurobi_or_skip():
    pytest.importorskip("gurobipy", reason="the Gurobi reference needs gurobipy (the gurobi extra)")


@pytest.mark.parametrize("formulation", ["bigm", "gurobi-max"])
def test_gurobi_reference_agrees_with_cbc(bench, formulation):
    _gurobi_or_skip()
    model, H = _dyn(3), 2
    sol, _ = _nn2mip_optimum(bench, model, H)
    prog, _ = bench.build(model, PROBLEM, H, BOXES, formulation, "symbolic", None, solver="gurobi")
    rec = bench.solve_one(prog, "gurobi", 60.0, 1e-6)
    assert rec["status"] == "optimal"
    assert rec["objective"] == pytest.approx(sol.objective, rel=1e-5, abs=1e-6)
    assert bench.plan_cost(model, PROBLEM, rec["actions"]) == pytest.approx(rec["objective"], abs=1e-5)


def test_gurobi_too_large_for_the_licence_is_a_row_not_a_failure(bench):
    _gurobi_or_skip()
    from nn2mip.models.mlp import DynamicsMLP
    from nn2mip.solvers import gurobi

    if not gurobi.size_limited():
        pytest.skip("this Gurobi licence is not size-limited: no model is too large for it")
    torch.manual_seed(0)
    model = DynamicsMLP(2, 1, hidden=(64, 64)).double().eval()
    prog, _ = bench.build(model, PROBLEM, 12, BOXES, "bigm", "symbolic", None, solver="gurobi")
    assert prog.model.num_cols > gurobi.RESTRICTED_LIMITS["variables"]
    rec = bench.solve_one(prog, "gurobi", 5.0)
    assert rec["status"] == "too_large" and rec["note"] == "too large for the licence"
    assert rec["objective"] is None and rec["wall_s"] is None


def test_configs_product_drops_pairs_a_formulation_refuses(bench):
    args = argparse.Namespace(configs=None, formulations="bigm,sos1,gurobi-max", bounds="symbolic,lp",
                              solvers="cbc,gurobi,omlt-highs")
    cells = bench.parse_configs(args)
    assert ("gurobi-max", "symbolic", "cbc") not in cells  # Gurobi's max_ rows: gurobi only
    assert ("gurobi-max", "lp", "gurobi") in cells and ("sos1", "symbolic", "cbc") in cells
    assert [c for c in cells if c[2] == "omlt-highs"] == [("bigm", "interval", "omlt-highs")]  # once, own bounds
    args.configs = "cbc:sos1,omlt-highs:partition,gurobi:bigm:lp"
    assert bench.parse_configs(args) == [("sos1", "symbolic", "cbc"), ("partition", "interval", "omlt-highs"),
                                         ("bigm", "lp", "gurobi")]
    for bad in ("cbc", "cplex:bigm", "omlt-highs:sos1", "cbc:gurobi-max"):
        args.configs = bad
        with pytest.raises((SystemExit, Nn2mipError)):
            bench.parse_configs(args)


def test_check_problem_counts_disagreements_and_false_bounds(bench):
    row = lambda st, obj, bound, cost: ({}, {"status": st, "objective": obj, "bound": bound, "plan_cost": cost})  # noqa: E731
    ok = [row("optimal", 100.0, 99.995, 100.0), row("optimal", 100.005, 100.0, 100.005), row("feasible", 101, 90, 101)]
    assert bench.check_problem(ok, 1e-4) == (100.0, 0, 0)
    off = ok + [row("optimal", 100.5, 100.5, 100.5)]  # a claimed optimum 0.5 % above another: both wrong-footed
    assert bench.check_problem(off, 1e-4) == (100.0, 1, 1)  # and its bound lies above a plan of cost 100
    stopped = ok + [row("no_solution", None, 100.2, None)]  # no plan, but a "proven" bound above one
    assert bench.check_problem(stopped, 1e-4) == (100.0, 0, 1)


def test_ratio_counts_censored_pairs(bench):
    """An unproven solve enters with the time it ran, and the pair is counted as censored."""
    num, den = [(1.0, True), (10.0, False), (4.0, True)], [(2.0, True), (5.0, True), (10.0, False)]
    r = bench._ratio(num, den, {0, 1, 2})
    assert r["problems"] == 3 and r["censored"] == 2
    assert r["numerator_unproven"] == 1 and r["denominator_unproven"] == 1
    assert r["geomean"] == pytest.approx((0.5 * 2.0 * 0.4) ** (1 / 3))
    assert bench._ratio(num, den, {1})["median"] == pytest.approx(2.0)
    assert bench._ratio(num, den, set()) is None
    none = bench._ratio([(10.0, False)], [(10.0, False)], {0})  # two unproven solves: no ratio
    assert none["problems"] == 0 and none["both_unproven"] == 1 and none["geomean"] is None


def test_references_pick_the_best_open_source_cell_and_compare_on_gurobis_problems(bench):
    def cell(solver, form, times):
        return {"model": "m", "horizon": 2, "formulation": form, "bounds": "symbolic", "solver": solver,
                "rows": [{"status": "optimal" if t is not None else "feasible", "wall_s": t if t is not None else 10.0,
                          "cpu_s": t if t is not None else 10.0, "gap": 0.0 if t is not None else 0.1}
                         for t in times]}
    result = {"models": {"m": {}}, "cells": [cell("cbc", "bigm", [1.0, 2.0, None]), cell("cbc", "sos1", [0.5, None, None]),
                                            cell("highspy", "bigm", [3.0, 3.0, 3.0]),
                                            cell("gurobi", "bigm", [0.5, 1.0, None]),
                                            cell("omlt-highs", "bigm", [6.0, None, 6.0])]}
    (e,) = bench.references(result, 10.0)
    assert e["best_open_source"] == "bigm/symbolic/highspy"  # the most proofs wins over speed
    assert e["gurobi_proven"] == 2
    assert e["best_open_source_over_gurobi"]["median"] == pytest.approx((6.0 + 3.0) / 2)  # problems 0 and 1 only
    assert e["nn2mip_highspy_over_omlt_highs"]["geomean"] == pytest.approx((0.5 * 0.3 * 0.5) ** (1 / 3))
    assert e["proven"]["bigm/symbolic/omlt-highs"] == 2
    assert e["median_final_gap"]["sos1/symbolic/cbc"] == pytest.approx(0.1)  # two of three unproven


@pytest.mark.slow
def test_references_end_to_end_on_a_trained_push_model(bench, tmp_path):
    """The bench's own run: Gurobi and OMLT cells next to nn2mip's, every optimum agreeing."""
    pytest.importorskip("omlt", reason="the OMLT reference needs the bench extra (omlt)")
    _gurobi_or_skip()
    out = tmp_path / "refs.json"
    result = bench.main(["--models", "push24", "--horizons", "1", "--problems", "2", "--cap", "10",
                         "--train-epochs", "2", "--transitions", "600",
                         "--configs", "cbc:bigm,highspy:bigm,gurobi:bigm,omlt-highs:bigm", "-o", str(out),
                         "--plot", str(tmp_path / "refs.png")])
    assert out.exists() and (tmp_path / "refs.png").exists()
    assert sum(p["disagreements"] + p["bound_violations"] + p["plan_mismatches"] for p in result["problems"]) == 0
    (ref,) = result["references"]
    assert ref["proven"]["bigm/symbolic/gurobi"] == 2 and "best_open_source_over_gurobi" in ref
    assert "nn2mip_highspy_over_omlt_highs" in ref


def test_merge_joins_runs_over_horizons_and_recomputes_the_references(bench, tmp_path):
    def run(H, gur, mine):
        cells = [{"model": "m", "horizon": H, "formulation": "bigm", "bounds": "symbolic", "solver": s,
                  "rows": [{"status": "optimal", "wall_s": t, "cpu_s": t / 2}]} for s, t in (("gurobi", gur), ("cbc", mine))]
        return {"models": {"m": {"relus": 4}}, "configs": ["bigm/symbolic/cbc", "bigm/symbolic/gurobi"],
                "settings": {"cap": 10.0, "problems": 1, "horizons": str(H)}, "machine": {}, "seconds": 1.0,
                "cells": cells, "problems": [{"disagreements": 0, "bound_violations": 0, "plan_mismatches": 0}]}
    paths = []
    for H, gur, mine in ((1, 1.0, 3.0), (5, 2.0, 1.0)):
        paths.append(tmp_path / f"h{H}.json")
        paths[-1].write_text(json.dumps(run(H, gur, mine)))
    out = tmp_path / "merged.json"
    result = bench.main(["--merge", *map(str, paths), "-o", str(out), "--plot", str(tmp_path / "merged.png")])
    assert [e["horizon"] for e in result["references"]] == [1, 5]
    assert [e["best_open_source_over_gurobi"]["geomean"] for e in result["references"]] == pytest.approx([3.0, 0.5])
    assert result["settings"]["horizons"] == "1,5" and json.loads(out.read_text())["seconds"] == 2.0
    other = run(2, 1.0, 1.0)
    other["settings"]["cap"] = 20.0
    paths[1].write_text(json.dumps(other))
    with pytest.raises(SystemExit):  # times under another cap do not mix
        bench.main(["--merge", *map(str, paths)])


# ---------------------------------------------------------------- horizon bounds and the warm CBC route
@pytest.mark.parametrize("bounds", ["step-lp", "horizon-lp", "horizon-milp"])
def test_lp_bound_settings_keep_the_optimum_and_count_their_seconds(bench, bounds):
    """step-lp / horizon-lp build with compile's bound_budget: the optimum is nn2mip's without LP
    bounds, the root bound is no weaker, and the LP seconds are part of the row."""
    model = _dyn(1)
    ref, ref_prog = _nn2mip_optimum(bench, model, 3)
    args = argparse.Namespace(cap=60.0, gap=1e-6)
    rec = bench.solve_config(model, PROBLEM, 3, BOXES, None, ("bigm", bounds, "cbc"), args)
    assert rec["status"] == "optimal"
    assert rec["objective"] == pytest.approx(ref.objective, rel=1e-5, abs=1e-6)
    assert rec["bounds_s"] > 0
    assert rec["root"] >= bench.root_bound(ref_prog, 5.0) - 1e-6


def test_milp_setting_reports_its_mips_and_root_gap_ratios(bench):
    """horizon-milp builds with bound_method="milp": its row carries the MIPs' report and the big-M
    spread; root_gap_ratios compares root gaps against plain big-M, exactly where the optimum is
    known and as a bracket (best plan, best bound) where it is not."""
    model = _dyn(1)
    args = argparse.Namespace(cap=60.0, gap=1e-6)
    rec = bench.solve_config(model, PROBLEM, 2, BOXES, None, ("bigm", "horizon-milp", "cbc"), args)
    assert rec["bound_report"]["method"] == "milp" and rec["bound_report"]["mips"] >= 0
    assert rec["bigm_spread"] >= 0
    row = lambda root, **kw: {"status": "feasible", "objective": 10.0, "bound": 8.0, "root": root,  # noqa: E731
                              "binaries": 4, "gap": 0.2, "bigm_spread": kw.get("spread", 4.0)}
    result = {"models": {"m": {}}, "problems": [{"model": "m", "horizon": 2, "optimum": 10.0},
                                                {"model": "m", "horizon": 2, "optimum": None}],
              "cells": [{"model": "m", "horizon": 2, "formulation": "bigm", "bounds": "symbolic", "solver": "cbc",
                         "rows": [row(4.0), row(4.0)]},
                        {"model": "m", "horizon": 2, "formulation": "bigm", "bounds": "horizon-milp", "solver": "cbc",
                         "rows": [row(7.0, spread=3.0), row(7.0, spread=3.0)]}]}
    out = {e["config"]: e for e in bench.root_gap_ratios(result)}["bigm/horizon-milp/cbc"]
    assert out["root_gap_ratio_vs_bigm"] == pytest.approx(2.0)  # (10 - 4) / (10 - 7)
    assert out["ratio_bracket_without_optimum"] == pytest.approx([2.0, 4.0])  # opt = 10 (plan), 8 (bound)
    assert out["median_bigm_spread_shrink"] == pytest.approx(0.25)


def test_rescore_takes_optima_from_another_run_of_the_same_problems(bench, tmp_path):
    row = lambda root, status="feasible", obj=10.0: {"status": status, "objective": obj, "bound": 8.0,  # noqa: E731
                                                     "root": root, "binaries": 4, "gap": 0.2, "wall_s": 20.0}
    cell = lambda f, b, s, rows: {"model": "m", "horizon": 2, "formulation": f, "bounds": b, "solver": s,  # noqa: E731
                                  "rows": rows}
    run = {"models": {"m": {}}, "problems": [{"model": "m", "horizon": 2, "problem": 0, "optimum": None,
                                              "disagreements": 0}],
           "cells": [cell("bigm", "symbolic", "cbc", [row(4.0)]), cell("bigm", "horizon-milp", "cbc", [row(7.0)])]}
    ref = {"models": {"m": {}}, "cells": [cell("bigm", "symbolic", "gurobi", [row(4.0, "optimal", 9.0)])]}
    paths = [tmp_path / "run.json", tmp_path / "ref.json"]
    for p, r in zip(paths, (run, ref)):
        p.write_text(json.dumps(r))
    out = bench.main(["--rescore", str(paths[0]), "--optima-from", str(paths[1]), "-o", str(tmp_path / "out.json")])
    assert out["problems"][0]["optimum"] == 9.0
    ratio = {e["config"]: e for e in out["root_gap_ratios"]}["bigm/horizon-milp/cbc"]["root_gap_ratio_vs_bigm"]
    assert ratio == pytest.approx(2.5)  # (9 - 4) / (9 - 7)
    ref["cells"][0]["rows"][0]["root"] = 5.0  # another model or problem: refused
    paths[1].write_text(json.dumps(ref))
    with pytest.raises(SystemExit):
        bench.main(["--rescore", str(paths[0]), "--optima-from", str(paths[1])])


def test_cbc_warm_starts_from_mppi_and_reaches_the_same_optimum(bench):
    model = _dyn(2)
    ref, _ = _nn2mip_optimum(bench, model, 2)
    args = argparse.Namespace(cap=60.0, gap=1e-6)
    rec = bench.solve_config(model, PROBLEM, 2, BOXES, None, ("bigm", "horizon-lp", "cbc-warm"), args)
    assert rec["status"] == "optimal"
    assert rec["objective"] == pytest.approx(ref.objective, rel=1e-5, abs=1e-6)
    assert rec["warm_s"] > 0 and rec["bounds_s"] >= rec["warm_s"]  # the MPPI plan's seconds count
    assert ("bigm", "horizon-lp", "cbc-warm") in bench.parse_configs(argparse.Namespace(
        configs="cbc-warm:bigm:horizon-lp", bounds="symbolic", formulations="bigm", solvers="cbc"))


def test_sorting_build_holds_pushes_to_the_region_and_stays_exact(bench, small_sorting_task):
    """build() with the GNN's lowering options and the push region: the solve is optimal, its
    objective the torch cost of its plan, the root bound below it, and the region binds (the
    optimum is no better than the unrestricted one)."""
    import numpy as np

    from nn2mip.control.costs import Cost
    from nn2mip.control.rollout import evaluate, predict

    task = small_sorting_task(2)
    problem = task.problems[1]
    boxes = (task.state_bounds, task.action_bounds)
    prog, _ = bench.build(task.model, problem, 2, boxes, "bigm", "symbolic", None, {"n_objects": 2}, task.region)
    root = bench.root_bound(prog, 5.0)
    rec = bench.solve_one(prog, "cbc", 60.0, threads=1)
    assert rec["status"] == "optimal" and rec["binaries"] >= 2 * 2  # the selectors at least
    assert root <= rec["objective"] + 1e-7
    plan = np.asarray(prog.solve(solver="cbc", time_limit=60).actions, float).reshape(2, 4)
    y0, goal = problem
    hist = (y0[None], np.zeros((0, 4)))
    assert evaluate(task.model, *hist, plan[None], Cost("l1"), goal)[0] == pytest.approx(rec["objective"], abs=1e-6)
    assert np.max(task.region.violation(predict(task.model, *hist, plan)[:-1], plan)) <= 1e-5
    free, _ = bench.build(task.model, problem, 2, boxes, "bigm", "symbolic", None, {"n_objects": 2})
    assert bench.solve_one(free, "cbc", 60.0)["objective"] <= rec["objective"] + 1e-6


def test_unknown_model_name_is_refused(bench):
    with pytest.raises(SystemExit, match="unknown model 'push99'"):
        bench.main(["--models", "push99", "--horizons", "1", "--problems", "1"])


@pytest.mark.slow
def test_quick_run_of_the_sorting_model(bench, tmp_path, monkeypatch):
    """The whole sort3 path at --quick size (a minute: trains the quick GNN under tmp_path)."""
    monkeypatch.chdir(tmp_path)
    res = bench.main(["--quick", "--models", "sort3", "--formulations", "bigm", "--bounds", "symbolic"])
    assert res["models"]["sort3"]["n_objects"] == 3 and res["models"]["sort3"]["relus"] <= 8
    assert {c["horizon"] for c in res["cells"]} == {1, 2}
    assert all(not c["errors"] for c in res["cells"])
    assert sum(p["disagreements"] for p in res["problems"]) == 0
