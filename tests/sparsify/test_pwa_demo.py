"""The PWA recovery example (quick form): a 2-ReLU model that recovers a PWA function."""

import json

import pytest

from nn2mip.sparsify import pwa_demo


def _check_outputs(summary, out):
    assert (out / "results.json").exists() and (out / "regions.png").stat().st_size > 10_000
    on_disk = json.loads((out / "results.json").read_text())
    assert set(on_disk["functions"]) == set(summary["functions"])
    for r in summary["functions"].values():
        for key in ("ours", "baseline"):
            a = r[key]
            assert a["binaries"] <= 2
            assert a["ir_vs_torch_max_diff"] < 1e-4  # the compiled IR computes the torch model
            assert a["spectrum"][-1]["relus"] <= 2


def test_quick_pwa_recovers_a_function_with_two_relus(tmp_path):
    out = tmp_path / "pwa"
    summary = pwa_demo.run(quick=True, out_dir=out, functions=("pwa2",), progress=False)
    _check_outputs(summary, out)
    a = summary["functions"]["pwa2"]["ours"]
    assert a["grid_rmse_pct_of_range"] < 2.0
    assert a["region_agreement"] is not None and a["region_agreement"] > 0.9
    assert "Piecewise" in a["piecewise"]
    with pytest.raises(FileExistsError):
        pwa_demo.run(quick=True, out_dir=out, functions=("pwa2",), progress=False)


@pytest.mark.slow
def test_full_pwa_meets_the_targets(tmp_path):
    summary = pwa_demo.run(quick=False, out_dir=tmp_path, progress=False)
    _check_outputs(summary, tmp_path)
    for r in summary["functions"].values():
        assert r["ours"]["grid_rmse_pct_of_range"] <= 1.0
        assert r["ours"]["region_agreement"] >= 0.98
        assert r["baseline"]["grid_rmse_pct_of_range"] > 2 * r["ours"]["grid_rmse_pct_of_range"]
