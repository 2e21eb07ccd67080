"""The sweep runner: same results on every backend, resume without recomputation, errors recorded."""

import json
import os

import numpy as np
import pytest

from nn2mip.experiments.sweep import SweepError, case_key, grid, load_results, run_sweep


def noisy_sum(case):
    """A seeded computation whose result depends on the case only."""
    if case.get("fail"):
        raise ValueError(f"case {case['i']} fails on purpose")
    rng = np.random.default_rng([case["seed"], case["i"]])
    if "marker_dir" in case:  # one file per call, to count calls across processes
        with open(os.path.join(case["marker_dir"], f"{case_key(case)}-{os.getpid()}-{rng.integers(1 << 30)}"), "w"):
            pass
    return {"value": float(rng.normal(size=100).sum()), "i": case["i"]}


def test_case_key_is_stable_and_order_free():
    assert case_key({"a": 1, "b": [1, 2]}) == case_key({"b": [1, 2], "a": 1})
    assert case_key({"a": 1}) != case_key({"a": 2})
    assert case_key({"a": 1}) == "015abd7f5cc57a2d"  # sha256('{"a":1}')[:16]: must never change
    with pytest.raises(SweepError, match="JSON-able"):
        case_key({"a": object()})


def test_grid_is_the_product():
    cases = grid(model=["m1", "m2"], planner=["mip", "mppi"], seed=[0, 1, 2])
    assert len(cases) == 12 and cases[0] == {"model": "m1", "planner": "mip", "seed": 0}
    assert cases[-1] == {"model": "m2", "planner": "mppi", "seed": 2}
    with pytest.raises(SweepError, match="list of values"):
        grid(seed=3)


def test_process_and_serial_give_identical_results_and_resume(tmp_path):
    markers = tmp_path / "markers"
    markers.mkdir()
    cases = grid(i=list(range(5)), seed=[0, 1], marker_dir=[str(markers)])
    serial = run_sweep(noisy_sum, cases, tmp_path / "serial", backend="serial", progress=False)
    for p in markers.iterdir():
        p.unlink()
    run_sweep(noisy_sum, cases[:3], tmp_path / "proc", backend="process", workers=2, progress=False)
    assert len(os.listdir(markers)) == 3
    proc = run_sweep(noisy_sum, cases, tmp_path / "proc", backend="process", workers=2, progress=False)
    assert len(os.listdir(markers)) == 10  # the resumed run computed only the 7 missing cases
    assert [r["status"] for r in proc] == ["ok"] * 10
    assert [r["result"] for r in serial] == [r["result"] for r in proc]
    assert [r["case"] for r in proc] == cases  # the order of the cases, not of completion
    assert len({r["result"]["value"] for r in proc}) == 10  # the cases really differ
    on_disk = load_results(tmp_path / "proc")
    assert {k: v["result"] for k, v in on_disk.items()} == {r["key"]: r["result"] for r in proc}


def test_resume_skips_finished_cases(tmp_path):
    calls = []

    def counted(case):
        calls.append(case["i"])
        return noisy_sum(case)

    cases = grid(i=list(range(6)), seed=[3])
    first = run_sweep(counted, cases[:4], tmp_path, backend="serial", progress=False)
    assert sorted(calls) == [0, 1, 2, 3]
    calls.clear()
    # an interrupted write leaves at most a stray temp file, which must not count as finished
    (tmp_path / f".{case_key(cases[4])}.json.tmp").write_text("{")
    again = run_sweep(counted, cases, tmp_path, backend="serial", progress=False)
    assert sorted(calls) == [4, 5]
    assert [r["result"] for r in again[:4]] == [r["result"] for r in first]


def test_failing_case_is_recorded_and_others_finish(tmp_path):
    # one case raises, one kills its worker process (like a solver's segfault)
    cases = [{"i": 0, "seed": 0}, {"i": 1, "seed": 0, "fail": True}, {"i": 2, "seed": 0},
             {"i": 3, "seed": 0, "crash": True}, {"i": 4, "seed": 0}]
    recs = run_sweep(crash_or_sum, cases, tmp_path, backend="process", workers=2, progress=False)
    assert [r["status"] for r in recs] == ["ok", "error", "ok", "error", "ok"]
    assert "WorkerCrash" in recs[3]["error"]
    assert "ValueError: case 1 fails on purpose" in recs[1]["error"]
    assert "Traceback" in recs[1]["traceback"]
    stored = json.loads((tmp_path / f"{recs[1]['key']}.json").read_text())
    assert stored["status"] == "error" and stored["case"] == cases[1]
    # errors are retried on the next run unless retry_errors=False
    calls = []

    def counted(case):
        calls.append(case["i"])
        return noisy_sum({k: v for k, v in case.items() if k != "crash"})

    run_sweep(counted, cases, tmp_path, backend="serial", progress=False, retry_errors=False)
    assert calls == []
    run_sweep(counted, cases, tmp_path, backend="serial", progress=False)
    assert calls == [1, 3]


def crash_or_sum(case):
    if case.get("crash"):
        os._exit(3)  # a hard death, like a solver's segfault
    return noisy_sum(case)


def test_unknown_backend_and_missing_ray(tmp_path):
    with pytest.raises(SweepError, match="unknown sweep backend"):
        run_sweep(noisy_sum, [], tmp_path, backend="dask")
    try:
        import ray  # noqa: F401
    except ImportError:
        with pytest.raises(SweepError, match=r"\.\[scale\]"):
            run_sweep(noisy_sum, [{"i": 0, "seed": 0}], tmp_path, backend="ray", progress=False)


def test_a_record_of_another_case_under_the_key_is_not_reused(tmp_path):
    case = {"i": 0, "seed": 0}
    key = case_key(case)
    (tmp_path / f"{key}.json").write_text(json.dumps({"key": key, "case": {"i": 9}, "status": "ok", "result": 1}))
    recs = run_sweep(noisy_sum, [case], tmp_path, backend="serial", progress=False)
    assert recs[0]["case"] == case and recs[0]["result"] == noisy_sum(case)


def torch_case(case):
    """A seeded torch computation (its float sum depends on the thread count) plus noisy_sum."""
    import torch

    g = torch.Generator().manual_seed(1000 * case["seed"] + case["i"])
    x, w = torch.randn(512, 64, generator=g), torch.randn(64, 64, generator=g)
    return {"torch_value": float((x @ w).relu().sum()), "threads": torch.get_num_threads(), **noisy_sum(case)}


@pytest.mark.slow  # starting a local Ray cluster took 15-100 s on the shared 2-core machine
def test_ray_gives_the_process_pools_results_and_resumes(tmp_path):
    pytest.importorskip("ray", reason="Ray is not installed (the 'scale' extra: pip install -e '.[scale]'), "
                                      "so the ray backend is not tested here")
    markers = tmp_path / "markers"
    markers.mkdir()
    cases = grid(i=list(range(4)), seed=[0, 1], marker_dir=[str(markers)])
    proc = run_sweep(torch_case, cases, tmp_path / "proc", backend="process", workers=2, progress=False)
    assert [r["status"] for r in proc] == ["ok"] * 8
    # a ray run that finds 3 finished cases (e.g. of an interrupted run) computes only the other 5
    (tmp_path / "ray").mkdir()
    for r in proc[:3]:
        (tmp_path / "ray" / f"{r['key']}.json").write_text((tmp_path / "proc" / f"{r['key']}.json").read_text())
    for p in markers.iterdir():
        p.unlink()
    ray_recs = run_sweep(torch_case, cases, tmp_path / "ray", backend="ray", workers=2, progress=False)
    assert [r["status"] for r in ray_recs] == ["ok"] * 8, [r["error"] for r in ray_recs]
    assert len(os.listdir(markers)) == 5
    assert [r["result"] for r in ray_recs] == [r["result"] for r in proc]  # bit for bit
    assert {r["result"]["threads"] for r in ray_recs} == {1}
    import ray

    assert not ray.is_initialized()  # the local cluster it started is shut down
