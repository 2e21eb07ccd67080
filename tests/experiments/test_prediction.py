"""Smoke test of examples/prediction_accuracy.py at tiny settings: outputs, sane values, resume."""

import json

import numpy as np
import pytest

from nn2mip.errors import Nn2mipError
from nn2mip.experiments import prediction
from nn2mip.experiments.common import ExperimentError

from .conftest import TINY


def _run(mod, results, work, *extra):
    return mod.main(TINY + ["--tasks", "push_t", "--results", str(results), "--work", str(work), *extra])


def test_prediction_accuracy_writes_sane_results_and_resumes(tmp_path, shared_work, capsys):
    mod = prediction
    assert _run(mod, tmp_path, shared_work) == 0
    js, png = tmp_path / "push_t" / "prediction_quick.json", tmp_path / "push_t" / "prediction_quick.png"
    data = json.loads(js.read_text())
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size < 300_000
    assert data["settings"]["scale"] == "quick" and data["settings"]["transitions"] == 400
    cases = data["cases"]
    assert set(cases) == {"no_motion", "full", "relu12", "relu6"}
    assert cases["full"]["relu_count"] == 32  # 16 + 16 hidden units, all ReLU
    for name in ("relu12", "relu6"):
        assert cases[name]["relu_count"] <= cases[name]["budget"] == int(name[4:])
    for name, e in cases.items():
        p = {k: np.asarray(v) for k, v in e["percentiles_pct"].items()}
        assert p["50"].shape == (4,), name
        assert np.all(np.isfinite(p["50"])) and np.all(p["50"] > 0), name
        assert np.all(p["25"] <= p["50"] + 1e-12) and np.all(p["50"] <= p["75"] + 1e-12), name
    # errors grow along an open-loop rollout of the no-motion baseline
    assert cases["no_motion"]["horizon_step_pct"] > cases["no_motion"]["one_step_pct"]
    stages = sorted(p.name for p in (shared_work / "push_t" / "quick").iterdir())
    assert any(s.startswith("full-") and s.endswith(".pt") for s in stages)
    assert any(s.startswith("spectrum-") and not s.endswith(".json") for s in stages)
    capsys.readouterr()

    # a rerun finds every case and every stage: nothing is trained or evaluated again
    mtime = js.stat().st_mtime_ns
    before = {p: p.stat().st_mtime_ns for p in (shared_work / "push_t" / "quick").rglob("*") if p.is_file()}
    assert _run(mod, tmp_path, shared_work) == 0
    out = capsys.readouterr().out
    assert "training" not in out and "sparsifying" not in out and "collecting" not in out
    assert json.loads(js.read_text())["cases"] == cases
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert js.stat().st_mtime_ns >= mtime


def test_prediction_accuracy_refuses_results_of_other_settings(tmp_path, shared_work):
    mod = prediction
    assert _run(mod, tmp_path, shared_work) == 0
    with pytest.raises(ExperimentError, match="other settings.*--force"):
        _run(mod, tmp_path, shared_work, "--seed", "1")


def _save_tiny_gnn_spectrum(path):
    """A one-model spectrum of a tiny gated InteractionGNN, saved at ``path`` (and returned)."""
    import torch

    from nn2mip.models.gnn import InteractionGNN
    from nn2mip.sparsify import Spectrum

    torch.manual_seed(0)
    gnn = InteractionGNN(edge_hidden=(8,), pusher_hidden=(8,), node_hidden=(8,), effect_dim=4, gated=True).eval()
    spec = Spectrum()
    spec.add(gnn, 10_000, 1.0)
    spec.save(path)
    return spec


def test_prediction_accuracy_adds_a_saved_sorting_gnn_spectrum(tmp_path):
    spec = _save_tiny_gnn_spectrum(tmp_path / "spec")
    mod = prediction
    argv = ["--quick", "--tasks", "sorting", "--sorting-spectrum", str(tmp_path / "spec"), "--horizon", "3",
            "--results", str(tmp_path / "res"), "--no-progress"]
    assert mod.main(argv) == 0
    data = json.loads((tmp_path / "res" / "sorting" / "prediction_quick.json").read_text())
    assert (tmp_path / "res" / "sorting" / "prediction_quick.png").stat().st_size > 0
    assert set(data["cases"]) == {"no_motion", "full"}
    full = data["cases"]["full"]
    assert full["relu_count"] == spec.relu_counts[0] > 0
    assert len(full["percentiles_pct"]["50"]) == 3 and full["one_step_pct"] > 0
    # the untrained GNN's rollout is not the no-motion baseline: the errors are the model's own
    assert full["percentiles_pct"]["50"] != data["cases"]["no_motion"]["percentiles_pct"]["50"]


def test_prediction_accuracy_names_the_fix_for_sorting_without_a_spectrum(tmp_path):
    mod = prediction
    with pytest.raises(SystemExit, match="sorting.py.*--save"):
        mod.main(["--quick", "--tasks", "sorting", "--results", str(tmp_path)])


def _trained_stages(shared_work):
    """The TINY chain's data file and spectrum directory, where a TINY run of either script cached them."""
    from nn2mip.experiments.tasks import TaskRun, task_config

    cfg = task_config("push_t", True, transitions=400, hidden=(16, 16), epochs=2, epochs_per_round=1,
                      schedule=(12, 6), horizon=4)
    run = TaskRun(cfg, shared_work / "push_t" / "quick")
    data, spec = run.path("data", ".npz"), run.path("spectrum")
    assert data.exists() and (spec / "spectrum.json").exists(), (data, spec)
    return data, spec


SPECTRUM_TINY = ["--quick", "--horizon", "4", "--epochs-per-round", "1", "--no-progress"]


def test_prediction_accuracy_on_an_existing_spectrum_reproduces_the_chain_that_trained_it(tmp_path, shared_work,
                                                                                           capsys):
    mod = prediction
    assert _run(mod, tmp_path / "trained", shared_work) == 0
    trained = json.loads((tmp_path / "trained" / "push_t" / "prediction_quick.json").read_text())["cases"]
    data, spec = _trained_stages(shared_work)
    capsys.readouterr()
    argv = SPECTRUM_TINY + ["--tasks", "push_t", "--spectrum", str(spec), "--data", str(data), "--name", "given",
                            "--results", str(tmp_path / "given"), "--work", str(tmp_path / "work")]
    assert mod.main(argv) == 0
    assert "training" not in capsys.readouterr().out  # nothing is trained in this mode
    out = tmp_path / "given" / "push_t_given"
    given = json.loads((out / "prediction.json").read_text())
    assert (out / "prediction.png").read_bytes()[:4] == b"\x89PNG"
    assert given["settings"]["scale"] == "spectrum" and given["settings"]["spectrum"] == str(spec)
    assert given["settings"]["schedule"] == [12, 6] and given["settings"]["hidden"] == [16, 16]
    # same models, same (freshly collected, same-seed) test episodes, same data ranges: same numbers
    assert set(given["cases"]) == set(trained)
    for name, e in trained.items():
        assert given["cases"][name]["percentiles_pct"] == e["percentiles_pct"], name
        assert given["cases"][name].get("relu_count") == e.get("relu_count"), name


def test_prediction_accuracy_spectrum_mode_names_what_it_needs(tmp_path, shared_work):
    mod = prediction
    assert _run(mod, tmp_path, shared_work) == 0
    data, spec = _trained_stages(shared_work)
    base = SPECTRUM_TINY + ["--tasks", "push_t", "--spectrum", str(spec), "--results", str(tmp_path)]
    with pytest.raises(SystemExit, match="--spectrum needs --data"):
        mod.main(base)
    with pytest.raises(SystemExit, match="--hidden does not apply with --spectrum"):
        mod.main(base + ["--data", str(data), "--hidden", "8"])
    with pytest.raises(SystemExit, match="one task"):
        mod.main(SPECTRUM_TINY + ["--tasks", "push_t,rope", "--spectrum", str(spec), "--data", str(data)])
    with pytest.raises(Nn2mipError, match="no spectrum"):
        mod.main(SPECTRUM_TINY + ["--tasks", "push_t", "--spectrum", str(tmp_path), "--data", str(data),
                                  "--results", str(tmp_path), "--work", str(tmp_path / "w")])


def test_prediction_accuracy_sorting_per_number_of_objects(tmp_path):
    _save_tiny_gnn_spectrum(tmp_path / "spec")
    mod = prediction
    argv = ["--quick", "--tasks", "sorting", "--sorting-spectrum", str(tmp_path / "spec"), "--horizon", "3",
            "--sorting-n", "2,4", "--name", "multi", "--results", str(tmp_path / "res"), "--no-progress"]
    assert mod.main(argv) == 0
    out = tmp_path / "res" / "sorting_multi"
    data = json.loads((out / "prediction.json").read_text())
    assert (out / "prediction.png").stat().st_size > 0
    assert set(data["cases"]) == {"N2/no_motion", "N2/full", "N4/no_motion", "N4/full"}
    assert data["settings"]["objects"] == [2, 4]
    for n in (2, 4):
        e = data["cases"][f"N{n}/full"]
        assert e["objects"] == n and len(e["percentiles_pct"]["50"]) == 3 and e["one_step_pct"] > 0
    # different episodes (other objects) give other errors
    assert data["cases"]["N2/full"]["percentiles_pct"] != data["cases"]["N4/full"]["percentiles_pct"]
    with pytest.raises(SystemExit, match="no variation with \\[5\\] objects"):
        mod.main(argv[:-7] + ["--sorting-n", "5", "--results", str(tmp_path / "r2")])
