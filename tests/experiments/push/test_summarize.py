"""nn2mip.experiments.push.summarize: add_paired and summarize_levers: paired ratios with intervals, per run and across runs."""

import json

from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.records import jsonable
from nn2mip.experiments.push.summarize import add_paired, summarize_levers
from nn2mip.experiments.stats import paired


def test_paired_ratio_interval_and_targets():
    fd = {"mip": [10.0, 20.0, 30.0, 40.0], "mppi": [20.0, 40.0, 60.0, 80.0]}
    p = paired(fd, "mip", "mppi", boot=200)
    assert p["ratio_mppi_over_mip"] == 2.0 and p["ratio_ci95"] == [2.0, 2.0] and p["mip_closer_fraction"] == 1.0
    result = {"config": {"horizon": 2, "time_limit": 1.0}, "models": {
        "24": {"summary": {"mip": {"distance_mean": 25.0}, "mppi": {"distance_mean": 50.0}},
               "final_distances": fd, "ratio_mppi_over_mip": 2.0,
               "mip_steps": {"steps": 8, "optimal_fraction": 0.25, "step_seconds_median": 0.9}},
        "35": {"summary": {"mip": {"distance_mean": 30.0}, "mppi": {"distance_mean": 33.0}},
               "final_distances": {"mip": [30.0], "mppi": [33.0]}, "ratio_mppi_over_mip": 1.1,
               "mip_steps": {"steps": 8, "optimal_fraction": 0.0, "step_seconds_median": 1.0}}}}
    t = add_paired(result)["targets"]
    assert t["best_model_relus"] == 24 and t["two_x_met"] and t["mip_optimal_fraction_le24"] == 0.25
    assert set(t["mip_step_seconds_median_le24"]) == {"24"}


def test_summarize_levers_tabulates_paired_ratios_of_several_runs(tmp_path):
    def run(name, mip, mppi, horizon, **extra):
        p = tmp_path / name / "comparison.json"
        p.parent.mkdir()
        p.write_text(json.dumps({"config": {**jsonable(vars(Config(horizon=horizon)))}, **extra, "models": {
            "24": {"final_distances": {"mip": mip, "mppi": mppi}, "mip_steps": {"optimal_fraction": 0.5}},
            "18": {"final_distances": {"mppi": mppi}}}}))  # no MIP here: no row
        return p

    paths = [run("a", [10.0, 20.0], [20.0, 40.0], 2), run("b", [10.0, 30.0], [10.0, 30.0], 3, data={
        "transitions": 125880, "aggregation_rounds": 2}, spectrum={"polished_from": "runs/x/spectrum",
                                                                   "ensemble": ["s1", "s2"]})]
    res = summarize_levers(paths, tmp_path / "out")
    assert [(r["run"], r["relus"], r["horizon"]) for r in res["rows"]] == [("a", 24, 2), ("b", 24, 3)]
    assert [(r["aggregation_rounds"], r["polished"], r["ensemble"]) for r in res["rows"]] == [(0, False, 1),
                                                                                              (2, True, 3)]
    assert res["rows"][0]["ratio_mppi_over_mip"] == 2.0 and res["rows"][1]["ratio_mppi_over_mip"] == 1.0
    assert res["rows"][0]["mip_optimal_fraction"] == 0.5
    assert (tmp_path / "out" / "levers.png").stat().st_size > 0
    assert json.loads((tmp_path / "out" / "levers.json").read_text())["rows"] == res["rows"]
