"""bench/bab_alpha.py: its config syntax, the comparison against the CROWN run, and one quick run
(the measurements themselves are the benchmark)."""

import json

import pytest


@pytest.fixture(scope="module")
def bench(load_bench):
    return load_bench("bab_alpha")


def test_config_syntax(bench):
    assert bench.parse_config("0") == {"alpha_iters": 0, "alpha_root_iters": 0, "alpha_rounds": None}
    assert bench.parse_config("10@2") == {"alpha_iters": 10, "alpha_root_iters": 10, "alpha_rounds": 2}
    assert bench.parse_config("50+0") == {"alpha_iters": 0, "alpha_root_iters": 50, "alpha_rounds": None}


def test_compare_reports_ratios_to_the_crown_run(bench):
    def run(bound, gap, n):
        return {"best_bound": bound, "gap_rel": gap, "subdomains": n, "objective": 10.0}

    rows = [{"problem": k, "root": {"0": {"bound": 2.0, "seconds": 0.1}, "5": {"bound": 3.0, "seconds": 0.2}},
             "search": {"0": run(4.0, 0.6, 100), "5": run(5.0 + k, 0.5, 50)}} for k in range(2)]
    out = bench.compare(rows, ["0", "5"])
    assert out["5"]["bound_ratio_median"] == pytest.approx((1.25 + 1.5) / 2)
    assert out["5"]["subdomains_ratio_median"] == pytest.approx(0.5)
    assert out["5"]["bound_higher_share"] == 1.0
    assert out["root"]["5"]["ratio_to_crown_median"] == pytest.approx(1.5)


def test_quick_run_on_the_random_768_relu_model(bench, tmp_path, capsys):
    out = tmp_path / "a.json"
    assert bench.main(["--quick", "--cases", "full768", "--configs", "0,5+0", "--root-iters", "0,5",
                       "--budget", "0.5", "-o", str(out)]) == 0
    res = json.loads(out.read_text())
    (row,) = res["rows"]
    assert row["root"]["5"]["bound"] >= row["root"]["0"]["bound"]
    for c in ("0", "5+0"):
        st = row["search"][c]
        assert st["best_bound"] <= st["objective"] + 1e-9
    assert "full768_H1" in res["summary"]["by_case"]
