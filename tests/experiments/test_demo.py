"""The front door: ``nn2mip demo --quick`` runs the sorting pipeline end to end and reports it."""

import contextlib
import io
import json

import pytest

from nn2mip.cli import main
from nn2mip.experiments.demo import SORTING_FILES, prepare_out
from nn2mip.fileio import FileExistsNoForceError


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One quick demo run shared by the tests below (its stdout, folder and summary)."""
    out = tmp_path_factory.mktemp("demo") / "run"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--quick", "--out", str(out), "--no-progress"])
    assert rc == 0
    return out, buf.getvalue(), json.loads((out / "summary.json").read_text())


def test_quick_demo_writes_every_file_it_names(quick_run):
    out, stdout, summary = quick_run
    for name in SORTING_FILES:
        assert (out / name).exists(), name
    assert (out / "spectrum" / "spectrum.json").exists()
    assert (out / "episodes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "mip_episode.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    # the report names where every file went, and is the same text as report.txt
    for path in summary["files"].values():
        assert str(path) in stdout
    assert (out / "report.txt").read_text().strip() in stdout


def test_quick_demo_model_learned_something(quick_run):
    _, stdout, summary = quick_run
    pred = summary["prediction"]
    assert pred["full"]["step1_mean"] < 0.5 * pred["no motion"]["step1_mean"]
    assert pred["sparse"]["step1_mean"] < pred["no motion"]["step1_mean"]
    assert "better than no motion" in stdout
    assert f"no motion {pred['no motion']['step1_mean']:.1f}" in stdout


def test_quick_demo_planners_move_toward_the_goal(quick_run):
    _, stdout, summary = quick_run
    for planner in ("mip", "mppi"):
        s = summary["control"][planner]
        assert s["episodes"] == summary["config"]["episodes"]
        assert s["final_distance_mean"] < s["initial_distance_mean"], (planner, s)
        assert f"{s['final_distance_mean']:8.1f}" in stdout
    assert "did not move" not in stdout
    v = summary["verdict"]
    assert v["mip_closer_episodes"] + v["mppi_closer_episodes"] <= v["of"]
    assert ("MPPI wins this run" in stdout) == (v["winner"] == "mppi")


def test_quick_demo_summary_holds_the_real_record(quick_run):
    _, stdout, summary = quick_run
    tr = summary["training"]
    assert len(tr["train_loss"]) == len(tr["val_loss"]) == tr["epochs"] == summary["config"]["epochs"]
    assert 1 <= tr["best_epoch"] <= tr["epochs"]
    assert tr["best_val_loss"] == min(tr["val_loss"])
    assert tr["seconds"] > 0
    assert f"best epoch {tr['best_epoch']}" in stdout
    counts = summary["spectrum"]["relu_counts"]
    assert len(counts) == len(summary["config"]["schedule"]) + 1
    assert all(n <= b for n, b in zip(counts[1:], summary["config"]["schedule"]))
    mip = summary["mip"]
    # the passes never add binaries or rows to the naive build
    assert mip["default"]["binaries"] <= mip["naive"]["binaries"]
    assert mip["default"]["rows"] < mip["naive"]["rows"]
    assert f"{mip['naive']['binaries']} binaries / {mip['naive']['rows']} rows naive" in stdout
    assert summary["seconds"]["total"] >= sum(v for k, v in summary["seconds"].items() if k != "total") - 1e-6


def test_a_second_run_into_the_same_folder_needs_force(quick_run, capsys):
    out, _, _ = quick_run
    before = (out / "summary.json").read_bytes()
    assert main(["demo", "--quick", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--force" in err and len(err.splitlines()) == 1
    assert (out / "summary.json").read_bytes() == before


def test_demo_refuses_a_folder_of_user_files(tmp_path, capsys):
    (tmp_path / "full.pt").write_text("the user's own model")
    (tmp_path / "notes.txt").write_text("keep me")
    assert main(["demo", "--quick", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--force" in err and "Traceback" not in err
    assert (tmp_path / "full.pt").read_text() == "the user's own model"


def test_demo_out_that_is_a_file_is_a_clear_error(tmp_path, capsys):
    f = tmp_path / "somefile"
    f.write_text("x")
    assert main(["demo", "--quick", "--out", str(f), "--no-progress", "--force"]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a file, not a folder" in err and "Errno" not in err
    assert f.read_text() == "x"


def test_prepare_out_with_force_keeps_other_files(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsNoForceError):
        prepare_out(tmp_path, force=False, files=SORTING_FILES)
    assert prepare_out(tmp_path, force=True, files=SORTING_FILES) == tmp_path
    assert (tmp_path / "notes.txt").read_text() == "keep me"
    new = tmp_path / "a" / "b"
    assert prepare_out(new, force=False, files=SORTING_FILES) == new and new.is_dir()
    assert prepare_out(new, force=False, files=SORTING_FILES) == new  # an empty folder is fine


def test_quick_push_demo_runs_both_planners_and_records_them(tmp_path):
    """``nn2mip demo push --quick``: the pushing pipeline end to end, both planners in the summary."""
    out = tmp_path / "push"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "push", "--quick", "--out", str(out), "--no-progress"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["control"]) == {"mip", "mppi"}
    counts = summary["spectrum"]["relu_counts"]
    assert counts == sorted(counts, reverse=True) and len(counts) >= 2  # full model first, then sparser
    naive, passed = summary["compiled"]["naive"], summary["compiled"]["default"]
    assert passed["binaries"] <= naive["binaries"] and passed["rows"] <= naive["rows"]  # passes only remove
    assert "about even" in buf.getvalue()  # the honest verdict for pushing
