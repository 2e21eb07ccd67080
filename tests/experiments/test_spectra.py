"""The open- and closed-loop experiment functions and example scripts on a tiny spectrum."""

import importlib
import json

import numpy as np
import pytest
import torch

from nn2mip.experiments.spectra import load_spectrum, make_env, open_loop, table
from nn2mip.models import mlp
from nn2mip.sparsify import spectrum as spectrum_mod


def _spectrum(tmp_path):
    """Three small residual point-mass models (6, 3 and 0 hidden ReLUs) saved as a spectrum."""
    sp = spectrum_mod.Spectrum()
    for k, width in enumerate((6, 3, 0)):
        torch.manual_seed(k)
        m = mlp.DynamicsMLP(obs_dim=2, action_dim=2, hidden=[width] if width else [], history=1, residual=True,
                            gated=True)
        with torch.no_grad():
            for p in m.parameters():
                p.mul_(0.3)
        sp.add(m.eval(), budget=max(width, 0), val_error=0.1 * k)
    meta = {"task": "toy-point", "obs_dim": 2, "action_dim": 2, "history": 1,
            "data_ranges": {"obs_min": [-2.0, -2.0], "obs_max": [2.0, 2.0]}}
    return sp.save(tmp_path / "spec", meta=meta)


def test_open_loop_mip_is_never_worse(tmp_path):
    entries = load_spectrum(_spectrum(tmp_path))
    assert [e[0] for e in entries] == [6, 3, 0]
    res = open_loop(entries, make_env("toy-point"), ("mip", "mppi", "gd"), horizon=2, goals=2, time_limit=0.05,
                    progress=False)
    rows = res["rows"]
    assert len(rows) == 3 * 3 * 2 and all(r["error"] is None for r in rows)
    for n in (6, 3, 0):
        for k in range(2):
            got = {r["planner"]: r for r in rows if r["relus"] == n and r["problem"] == k}
            if got["mip"]["status"] == "optimal":
                assert got["mip"]["objective"] <= min(got["mppi"]["objective"], got["gd"]["objective"]) + 1e-3
    assert "mip" in table(rows, "objective")


def test_open_loop_records_the_bab_bound_below_the_mip_optimum(tmp_path):
    entries = load_spectrum(_spectrum(tmp_path))[:2]
    res = open_loop(entries, make_env("toy-point"), ("mip", "bab"), horizon=2, goals=2, time_limit=0.3,
                    progress=False)
    rows = res["rows"]
    assert len(rows) == 2 * 2 * 2 and all(r["error"] is None for r in rows)
    for r in rows:
        got = {q["planner"]: q for q in rows if q["relus"] == r["relus"] and q["problem"] == r["problem"]}
        assert got["bab"]["best_bound"] <= got["bab"]["objective"] + 1e-9
        if got["mip"]["status"] == "optimal":
            assert got["bab"]["best_bound"] <= got["mip"]["objective"] + 1e-6


def test_action_region_reaches_every_planner(tmp_path, monkeypatch):
    """open_loop / closed_loop hand ``action_region`` to make_planner for every planner."""
    from nn2mip.experiments import spectra as experiments

    seen, real = [], experiments.make_planner

    def spy(name, *args, action_region=None, **kwargs):  # record the region, build without one
        seen.append((name, action_region))
        return real(name, *args, **kwargs)

    monkeypatch.setattr(experiments, "make_planner", spy)
    entries = load_spectrum(_spectrum(tmp_path))[2:]  # the 0-ReLU model: fast
    region, env = object(), make_env("toy-point")
    open_loop(entries, env, ("mppi",), horizon=1, goals=1, time_limit=0.02, progress=False, action_region=region)
    experiments.closed_loop(entries, env, ("mppi", "gd"), horizon=1, episodes=1, steps=1, time_limit=0.02,
                            progress=False, action_region=region)
    assert seen == [("mppi", region), ("mppi", region), ("gd", region)]


def _run_example(name, argv):
    """The ``main`` of examples/<name>.py (nn2mip.experiments.open_loop / closed_loop) on ``argv``."""
    return importlib.import_module(f"nn2mip.experiments.{name}").main(argv)


def test_examples_quick(tmp_path):
    d = _spectrum(tmp_path)
    out = tmp_path / "ol"
    assert _run_example("open_loop", [str(d), "-o", str(out), "--quick", "--planners", "mip,mppi"]) == 0
    res = json.loads((tmp_path / "ol.json").read_text())
    assert {r["planner"] for r in res["rows"]} == {"mip", "mppi"} and (tmp_path / "ol.png").stat().st_size > 0
    out = tmp_path / "cl"
    assert _run_example("closed_loop", [str(d), "-o", str(out), "--quick", "--planners", "mip,cem"]) == 0
    res = json.loads((tmp_path / "cl.json").read_text())
    assert len(res["rows"]) == 3 * 2 and all(np.isfinite(r["distance_mean"]) for r in res["rows"])
    assert len(res["logs"][0]["episodes"]) == 2
    with pytest.raises(FileExistsError):  # never overwrites without --force
        _run_example("closed_loop", [str(d), "-o", str(out), "--quick"])
