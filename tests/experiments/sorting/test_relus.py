"""examples/sorting_relus.py: the per-model sorting table pairs the same episodes across files."""

import json

import pytest

from nn2mip.experiments.sorting import relus


@pytest.fixture(scope="module")
def mod():
    return relus


def control_file(path, relus, finals, seed=0):
    """A minimal sorting_control results file: finals[var][planner] = [(distance, success), ...]."""
    cases = {f"control/{v}/{p}/{k}": {"final": {"distance": d, "success": s}}
             for v, per in finals.items() for p, eps in per.items() for k, (d, s) in enumerate(eps)}
    data = {"settings": {"control": {"seed": seed}}, "control_model": {"relu_count": relus}, "cases": cases,
            "control_summary": {v: {} for v in finals}}
    path.write_text(json.dumps(data))
    return str(path)


def test_the_table_uses_only_the_episodes_every_file_has(mod, tmp_path):
    a = control_file(tmp_path / "a.json", 8, {"2x1": {"mip": [(10, True), (20, False), (90, False)],
                                                      "mppi": [(30, False), (40, False), (99, False)]}})
    b = control_file(tmp_path / "b.json", 32, {"2x1": {"mip": [(50, False), (60, True)],
                                                       "mppi": [(5, True), (15, True)]},
                                               "2x2": {"mip": [(1, True)], "mppi": [(2, True)]}})
    out = tmp_path / "relus"
    assert mod.main([a, b, "-o", str(out)]) == 0
    res = json.loads(out.with_suffix(".json").read_text())["table"]
    rows = {(r["variation"], r["relus"]): r for r in res["rows"]}
    assert set(rows) == {("2x1", 8), ("2x1", 32), ("2x2", 32)}  # 2x2 only from the file that ran it
    r8 = rows[("2x1", 8)]
    assert r8["episodes"] == 2  # episode 2 exists only in file a
    assert r8["mip"]["final_distance_mean"] == pytest.approx(15.0)
    assert r8["mppi"]["final_distance_mean"] == pytest.approx(35.0)
    assert r8["mip"]["success_rate"] == pytest.approx(0.5)
    assert rows[("2x1", 32)]["mppi"]["success_rate"] == 1.0
    assert out.with_suffix(".png").stat().st_size > 0


def test_bad_inputs_are_named(mod, tmp_path):
    a = control_file(tmp_path / "a.json", 8, {"2x1": {"mip": [(1, True)], "mppi": [(2, True)]}})
    b = control_file(tmp_path / "b.json", 16, {"2x1": {"mip": [(1, True)], "mppi": [(2, True)]}}, seed=7)
    with pytest.raises(SystemExit, match="different seeds"):
        mod.main([a, b, "-o", str(tmp_path / "x")])
    junk = tmp_path / "junk.json"
    junk.write_text("{}")
    with pytest.raises(SystemExit, match="not a sorting_control.py results file"):
        mod.main([str(junk), "-o", str(tmp_path / "y")])
    assert mod.main([a, "-o", str(tmp_path / "z")]) == 0
    c = control_file(tmp_path / "c.json", 16, {"2x1": {"mip": [(1, True)], "mppi": [(2, True)]}})
    with pytest.raises(SystemExit, match="other settings"):  # another file list into the same output
        mod.main([a, c, "-o", str(tmp_path / "z")])
    assert mod.main([a, c, "-o", str(tmp_path / "z"), "--force"]) == 0
