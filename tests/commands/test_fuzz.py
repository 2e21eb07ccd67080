"""Every subcommand against bad input: missing, empty, truncated and random files, malicious
pickles, NaN/inf values, wrong shapes, zero and negative counts and limits, an existing output.

Each bad run must exit with code 2 and one line on stderr naming the problem (no traceback),
change no file of the user's (hashes of the whole folder before and after: nothing created,
nothing modified), run no pickled payload (it would create a marker file) and leave no
process behind. An output in a folder that does not exist yet succeeds, and the new folder
is announced. Most runs are in-process (``nn2mip.cli.main``); a few are real subprocesses.
The demo command is covered by tests/test_demo.py.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from nn2mip import cli
from nn2mip.checkpoint import save_checkpoint
from nn2mip.data import save_dataset
from nn2mip.models.mlp import DynamicsMLP

N, M = 2, 1
MARKER = "PAYLOAD_RAN"


class Payload:
    """Unpickling this creates the marker file (what a malicious checkpoint would do)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _dataset_arrays(seed=0, episodes=4, steps=6):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(episodes, steps + 1, N)).astype(np.float32)
    actions = rng.uniform(-1, 1, size=(episodes, steps, M)).astype(np.float32)
    return obs, actions


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """The files a user might hand the CLI, good and bad, built once."""
    d = tmp_path_factory.mktemp("fuzz_src")
    marker = d.parent / MARKER  # payloads point outside the copied folder: any run shows up here
    torch.manual_seed(0)
    model = DynamicsMLP(obs_dim=N, action_dim=M, hidden=(4,), history=1)
    meta = {"obs_dim": N, "action_dim": M, "history": 1, "action_low": [-1.0], "action_high": [1.0],
            "data_ranges": {"obs_min": [-2.0, -2.0], "obs_max": [2.0, 2.0]}}
    save_checkpoint(d / "model.pt", model, meta=meta)
    obs, actions = _dataset_arrays()
    save_dataset(d / "data.npz", obs, actions, {"task": "toy"})
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(40, 2))
    np.savez(d / "xy.npz", X=X, Y=np.abs(X).sum(1, keepdims=True))
    # damaged and foreign files
    (d / "empty.pt").write_bytes(b"")
    (d / "empty.npz").write_bytes(b"")
    (d / "random.pt").write_bytes(np.random.default_rng(2).bytes(4096))
    (d / "random.npz").write_bytes(np.random.default_rng(3).bytes(4096))
    (d / "trunc.pt").write_bytes((d / "model.pt").read_bytes()[:700])
    (d / "trunc.npz").write_bytes((d / "data.npz").read_bytes()[:300])
    torch.save({"state_dict": Payload(marker)}, d / "evil_torch.pt")
    (d / "evil_pickle.pt").write_bytes(pickle.dumps(Payload(marker)))
    (d / "evil_pickle.npz").write_bytes(pickle.dumps(Payload(marker)))
    np.savez(d / "evil_object.npz", obs=np.array([Payload(marker)], dtype=object))  # a pickled member
    # values the arrays may not hold
    bad_obs = obs.copy()
    bad_obs[0, 1, 0] = np.nan
    np.savez(d / "nan_data.npz", obs=bad_obs, actions=actions, meta=np.array('{"task": "toy"}'))
    np.savez(d / "flat_data.npz", obs=obs[0], actions=actions[0], meta=np.array('{"task": "toy"}'))
    np.savez(d / "short_data.npz", obs=obs[:, :3], actions=actions, meta=np.array('{"task": "toy"}'))
    np.savez(d / "nan_xy.npz", X=np.full((10, 2), np.nan), Y=np.zeros((10, 1)))
    np.savez(d / "mismatch_xy.npz", X=X, Y=np.zeros((7, 1)))
    np.save(d / "bounds_3x2.npy", np.zeros((3, 2)))
    # outputs that exist already
    for name in ("exists.mps", "exists.pt", "exists.json", "exists.npz"):
        (d / name).write_text("the user's own file\n")
    (d / "spec").mkdir()
    (d / "spec" / "spectrum.json").write_text("{}\n")
    # a 2-input, 3-class classifier for verify, and its inputs good and bad
    clf = torch.nn.Sequential(torch.nn.Linear(2, 4), torch.nn.ReLU(), torch.nn.Linear(4, 3)).eval()
    torch.export.save(torch.export.export(clf, (torch.zeros(1, 2),)), d / "clf.pt2")
    np.save(d / "x2.npy", np.array([[0.3, -0.5], [0.1, 0.2]]))
    np.save(d / "x2_nan.npy", np.array([[0.3, np.nan]]))
    np.save(d / "x3.npy", np.zeros(3))
    (d / "verified").mkdir()
    (d / "verified" / "verify.json").write_text("{}\n")
    return d, marker


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir")
            for p in sorted(root.rglob("*"))}


def _children() -> set[int]:
    """Live (non-zombie) processes whose parent is this one, except multiprocessing's resource
    tracker (one per interpreter once a process is spawned; it exits with the interpreter)."""
    me, out = str(os.getpid()), set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[1] == me and fields[0] != "Z":
            try:
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            except OSError:
                continue
            if b"multiprocessing.resource_tracker" not in cmdline:
                out.add(int(entry))
    return out


@pytest.fixture
def ws(source, tmp_path, monkeypatch):
    """A fresh copy of the source files as the working folder."""
    src, marker = source
    work = tmp_path / "ws"
    shutil.copytree(src, work)
    monkeypatch.chdir(work)
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # cli.main rewrites sys.argv
    if marker.exists():
        marker.unlink()
    return work, marker


def run_cli(argv, capsys) -> tuple[int, str, str]:
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's usage errors
        rc = exc.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def assert_refused(rc, err, pattern):
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("\r")]
    assert rc == 2, err
    assert "Traceback" not in err, err
    for advice in ("allow_pickle", "weights_only=False", "weights_only` set to `False", "add_safe_globals"):
        assert advice not in err, err  # never advise loading unsafely
    errors = [ln for ln in lines if "error:" in ln]
    assert len(errors) == 1 and errors[0] == lines[-1], err
    assert re.search(pattern, errors[0], re.IGNORECASE), f"{pattern!r} not in {errors[0]!r}"


MODEL_FILES = {
    "missing": ("nothing.pt", r"no such file"),
    "empty": ("empty.pt", r"not a model file"),
    "truncated": ("trunc.pt", r"not a model file"),
    "random": ("random.pt", r"not a model file"),
    "malicious_torch": ("evil_torch.pt", r"loads safely.*unsupported global.*open"),
    "malicious_pickle": ("evil_pickle.pt", r"plain pickle"),
    "dataset_as_model": ("data.npz", r"numpy archive"),
}
DATA_FILES = {
    "missing": ("nothing.npz", r"no such"),
    "empty": ("empty.npz", r"empty \(0 bytes\)"),
    "truncated": ("trunc.npz", r"not a complete \.npz"),
    "random": ("random.npz", r"not a complete \.npz"),
    "malicious_pickle": ("evil_pickle.npz", r"not a complete \.npz"),
    "malicious_object_array": ("evil_object.npz", r"pickled python objects"),
    "model_as_data": ("model.pt", r"zip archive but not a .*not numpy arrays"),
}


def _model_commands(path):
    return {
        "export": ["export", path, "--horizon", 2, "-o", "out.mps"],
        "inspect": ["inspect", path],
        "control": ["control", "push_t", "--model", path, "-o", "out.json", "--no-progress"],
        "sparsify_start": ["sparsify", "data.npz", "--model", path, "-o", "spec_new", "--quick", "--no-progress"],
        "verify": ["verify", path, "--input", "x2.npy", "--epsilon", 0.1],
    }


def _data_commands(path):
    return {
        "train": ["train", path, "-o", "out.pt", "--quick", "--no-progress"],
        "sparsify": ["sparsify", path, "-o", "spec_new", "--quick", "--no-progress"],
    }


BAD_FILE_CASES = ([pytest.param(argv, pattern, id=f"{cmd}-{kind}")
                   for kind, (path, pattern) in MODEL_FILES.items() for cmd, argv in _model_commands(path).items()]
                  + [pytest.param(argv, pattern, id=f"{cmd}-{kind}")
                     for kind, (path, pattern) in DATA_FILES.items() for cmd, argv in _data_commands(path).items()])

VALUE_CASES = [
    # NaN / inf values
    ("export-goal-nan", ["export", "model.pt", "--horizon", 2, "--goal", "nan,0", "-o", "o.mps"], r"--goal.*nan"),
    ("export-goal-inf", ["export", "model.pt", "--horizon", 2, "--goal", "inf,0", "-o", "o.mps"], r"--goal.*inf"),
    ("export-goal-neg-inf", ["export", "model.pt", "--horizon", 2, "--goal=-inf,0", "-o", "o.mps"], r"--goal.*inf"),
    ("export-initial-nan", ["export", "model.pt", "--horizon", 2, "--initial", "0,nan", "-o", "o.mps"],
     r"--initial.*nan"),
    ("export-bounds-nan", ["export", "model.pt", "--horizon", 2, "--state-bounds", "nan,1", "-o", "o.mps"],
     r"--state-bounds.*nan"),
    ("export-action-values-inf", ["export", "model.pt", "--horizon", 2, "--action-values", "0,inf", "-o", "o.mps"],
     r"--action-values.*inf"),
    ("inspect-bounds-nan", ["inspect", "model.pt", "--input-bounds", "nan,1"], r"NaN is not a bound"),
    ("control-time-limit-inf", ["control", "toy-pwa", "--time-limit", "inf", "-o", "o.json"], r"--time-limit.*finite"),
    ("control-terminal-weight-nan", ["control", "toy-pwa", "--terminal-weight", "nan", "-o", "o.json"],
     r"--terminal-weight.*finite"),
    ("control-gap-nan", ["control", "toy-pwa", "--gap", "nan", "-o", "o.json"], r"--gap.*finite"),
    ("train-lr-nan", ["train", "data.npz", "--lr", "nan", "-o", "o.pt"], r"--lr.*finite"),
    ("train-data-nan", ["train", "nan_data.npz", "-o", "o.pt", "--quick"], r"contains NaN"),
    ("sparsify-tau-inf", ["sparsify", "xy.npz", "--tau", "inf", "-o", "sp"], r"--tau.*finite"),
    ("sparsify-data-nan", ["sparsify", "nan_xy.npz", "-o", "sp", "--quick"], r"contains NaN"),
    ("sparsify-trajectories-nan", ["sparsify", "nan_data.npz", "-o", "sp", "--quick"], r"contains NaN"),
    # wrong shapes
    ("export-goal-shape", ["export", "model.pt", "--horizon", 2, "--goal", "1,2,3", "-o", "o.mps"], r"goal.*shape"),
    ("export-initial-shape", ["export", "model.pt", "--horizon", 2, "--initial", "1,2,3", "-o", "o.mps"],
     r"shape"),
    ("export-bounds-shape", ["export", "model.pt", "--horizon", 2, "--state-bounds", "1,2,3", "-o", "o.mps"],
     r"--state-bounds.*shape"),
    ("export-bounds-npy-shape", ["export", "model.pt", "--horizon", 2, "--state-bounds", "bounds_3x2.npy",
                                 "-o", "o.mps"], r"--state-bounds.*shape"),
    ("export-bounds-reversed", ["export", "model.pt", "--horizon", 2, "--state-bounds", "1,-1", "-o", "o.mps"],
     r"above upper"),
    ("export-dims-mismatch", ["export", "model.pt", "--horizon", 2, "--state-dim", 5, "-o", "o.mps"], r"inputs"),
    ("inspect-bounds-npy-shape", ["inspect", "model.pt", "--input-bounds", "bounds_3x2.npy"], r"shape"),
    ("control-model-for-another-task", ["control", "push_t", "--model", "model.pt", "-o", "o.json"],
     r"obs_dim=2.*push_t"),
    ("train-flat-arrays", ["train", "flat_data.npz", "-o", "o.pt", "--quick"], r"obs must be"),
    ("train-episode-mismatch", ["train", "short_data.npz", "-o", "o.pt", "--quick"], r"disagree"),
    ("sparsify-xy-mismatch", ["sparsify", "mismatch_xy.npz", "-o", "sp", "--quick"], r"same N"),
    # zero / negative counts and limits
    ("control-episodes-0", ["control", "toy-pwa", "--episodes", 0, "-o", "o.json"], r"--episodes.*at least 1"),
    ("control-steps-0", ["control", "toy-pwa", "--steps", 0, "-o", "o.json"], r"--steps.*at least 1"),
    ("control-horizon-neg", ["control", "toy-pwa", "--horizon", -3, "-o", "o.json"], r"--horizon.*at least 1"),
    ("control-time-limit-neg", ["control", "toy-pwa", "--time-limit", -1, "-o", "o.json"], r"--time-limit.*above 0"),
    ("control-time-limit-0", ["control", "toy-pwa", "--time-limit", 0, "-o", "o.json"], r"--time-limit.*above 0"),
    ("control-replan-0", ["control", "toy-pwa", "--replan-every", 0, "-o", "o.json"], r"--replan-every"),
    ("export-horizon-0", ["export", "model.pt", "--horizon", 0, "-o", "o.mps"], r"--horizon.*at least 1"),
    ("export-horizon-neg", ["export", "model.pt", "--horizon", -1, "-o", "o.mps"], r"--horizon.*at least 1"),
    ("export-max-size-neg", ["export", "model.pt", "--horizon", 2, "--max-size", -5, "-o", "o.mps"],
     r"--max-size.*at least 0"),
    ("export-too-large", ["export", "model.pt", "--horizon", 100000, "-o", "o.mps"], r"too large.*--max-size"),
    ("train-epochs-0", ["train", "data.npz", "--epochs", 0, "-o", "o.pt"], r"--epochs.*at least 1"),
    ("train-batch-0", ["train", "data.npz", "--batch-size", 0, "-o", "o.pt"], r"--batch-size.*at least 1"),
    ("train-patience-neg", ["train", "data.npz", "--patience", -2, "-o", "o.pt"], r"--patience.*at least 1"),
    ("sparsify-rounds-0", ["sparsify", "xy.npz", "--epochs-per-round", 0, "-o", "sp"], r"--epochs-per-round"),
    ("sparsify-retries-neg", ["sparsify", "xy.npz", "--retries", -1, "-o", "sp"], r"--retries.*at least 0"),
    ("collect-transitions-0", ["collect", "pwa", "-n", 0, "-o", "o.npz"], r"--transitions.*at least 1"),
    ("collect-workers-0", ["collect", "push_t", "--workers", 0, "-o", "o.npz"], r"--workers.*at least 1"),
    ("collect-episode-length-neg", ["collect", "push_t", "--episode-length", -4, "-o", "o.npz"],
     r"--episode-length.*at least 1"),
    # an existing output, no --force
    ("export-exists", ["export", "model.pt", "--horizon", 2, "-o", "exists.mps"], r"exists.*--force"),
    ("train-exists", ["train", "data.npz", "-o", "exists.pt", "--quick"], r"exists.*--force"),
    ("sparsify-exists", ["sparsify", "xy.npz", "-o", "spec", "--quick"], r"exists.*--force"),
    ("control-exists", ["control", "toy-pwa", "-o", "exists.json"], r"exists.*--force"),
    ("collect-exists", ["collect", "pwa", "-n", 20, "-o", "exists.npz"], r"exists.*--force"),
    ("collect-task-exists", ["collect", "push_t", "-n", 10, "-o", "exists.npz", "--no-progress"],
     r"exists.*--force"),
    # outputs that cannot be
    ("export-output-is-folder", ["export", "model.pt", "--horizon", 2, "-o", "spec"], r"directory"),
    ("export-output-under-a-file", ["export", "model.pt", "--horizon", 2, "-o", "exists.mps/o.mps"],
     r"is a file"),
    ("export-output-format", ["export", "model.pt", "--horizon", 2, "-o", "o.txt"], r"format"),
    # verify: the query, the inputs, the output folder
    ("verify-epsilon-0", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0], r"--epsilon.*above 0"),
    ("verify-epsilon-neg", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon=-0.1"], r"--epsilon.*above 0"),
    ("verify-epsilon-nan", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", "nan"], r"--epsilon.*finite"),
    ("verify-norm-l2", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--norm", "l2"],
     r"norm 'l2' is not supported"),
    ("verify-input-nan", ["verify", "clf.pt2", "--input", "x2_nan.npy", "--epsilon", 0.1], r"non-finite.*nan"),
    ("verify-input-shape", ["verify", "clf.pt2", "--input", "x3.npy", "--epsilon", 0.1], r"shape \(3,\).*2 numbers"),
    ("verify-input-missing", ["verify", "clf.pt2", "--input", "nothing.npy", "--epsilon", 0.1], r"no such"),
    ("verify-input-not-npy", ["verify", "clf.pt2", "--input", "model.pt", "--epsilon", 0.1], r"--input"),
    ("verify-input-pickle", ["verify", "clf.pt2", "--input", "evil_pickle.npz", "--epsilon", 0.1], r"--input"),
    ("verify-label-range", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--label", 7],
     r"label 7 is not a class"),
    ("verify-label-not-int", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--label", "0.5"],
     r"--label.*class indices"),
    ("verify-label-count", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--label", "0,1,2"],
     r"3 labels for 2 inputs"),
    ("verify-target-is-label", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--label", 1,
                                "--target", 1], r"target 1 is the label itself"),
    ("verify-clip-reversed", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--clip", "1,0"],
     r"above upper|not a range"),
    ("verify-input-outside-clip", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--clip", "0,1"],
     r"outside the clip range"),
    ("verify-time-limit-0", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--time-limit", 0],
     r"--time-limit.*above 0"),
    ("verify-out-exists", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--out", "verified"],
     r"exists.*--force"),
    ("verify-out-is-a-file", ["verify", "clf.pt2", "--input", "x2.npy", "--epsilon", 0.1, "--out", "exists.json"],
     r"is a file"),
]


def _assert_untouched(work, marker, before):
    assert not marker.exists(), "a pickled payload ran"
    assert _snapshot(work) == before, "a file of the user's was created, changed or removed"


@pytest.mark.parametrize("argv,pattern", BAD_FILE_CASES)
def test_bad_input_files_are_refused_in_one_line(ws, capsys, argv, pattern):
    work, marker = ws
    before, procs = _snapshot(work), _children()
    rc, _out, err = run_cli(argv, capsys)
    assert_refused(rc, err, pattern)
    _assert_untouched(work, marker, before)
    assert _children() <= procs


@pytest.mark.parametrize("argv,pattern", [pytest.param(a, p, id=i) for i, a, p in VALUE_CASES])
def test_bad_values_counts_and_outputs_are_refused_in_one_line(ws, capsys, argv, pattern):
    work, marker = ws
    before, procs = _snapshot(work), _children()
    rc, _out, err = run_cli(argv, capsys)
    assert_refused(rc, err, pattern)
    _assert_untouched(work, marker, before)
    assert _children() <= procs


def _created(work, before):
    return sorted(set(_snapshot(work)) - set(before))


@pytest.mark.parametrize("argv,made", [
    pytest.param(["export", "model.pt", "--horizon", 2, "--state-bounds", "-2,2", "--goal", "-1,0.5",
                  "-o", "new/sub/plan.mps"], "new/sub/plan.mps", id="export"),
    pytest.param(["collect", "pwa", "-n", 20, "-o", "new/sub/pwa.npz"], "new/sub/pwa.npz", id="collect"),
    pytest.param(["train", "data.npz", "--epochs", 1, "--hidden", 4, "--rollout", 2, "--horizon", 2,
                  "-o", "new/sub/m.pt", "--no-progress"], "new/sub/m.pt", id="train"),
    pytest.param(["control", "toy-pwa", "--planner", "random", "--episodes", 1, "--steps", 2, "--time-limit", 0.05,
                  "-o", "new/sub/log.json", "--no-progress"], "new/sub/log.json", id="control"),
])
def test_output_in_a_new_folder_is_created_and_announced(ws, capsys, argv, made):
    work, marker = ws
    before = _snapshot(work)
    rc, _out, err = run_cli(argv, capsys)
    assert rc == 0, err
    assert (work / made).is_file()
    assert "created folder new/sub" in err
    assert set(_created(work, before)) == {"new", "new/sub", made}
    assert all(_snapshot(work)[k] == v for k, v in before.items())  # the user's files are as they were
    mode = (work / made).stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask, oct(mode)  # a plain file's mode, not a temporary file's 0600


@pytest.mark.slow
def test_sparsify_into_a_new_folder_is_announced(ws, capsys):
    work, _ = ws
    rc, _out, err = run_cli(["sparsify", "xy.npz", "--hidden", "4,4", "--schedule", "3", "--quick",
                             "-o", "new/spec", "--no-progress"], capsys)
    assert rc == 0, err
    assert "created folder new/spec" in err and (work / "new/spec/spectrum.json").is_file()


def test_negative_bounds_parse_as_option_values(ws, capsys):
    """``--state-bounds -1,1`` (a space, not ``=``) is a value, not an unknown option."""
    work, _ = ws
    rc, out, err = run_cli(["export", "model.pt", "--horizon", 2, "--state-bounds", "-1,1", "--action-bounds",
                            "-0.5,0.5", "--goal", "-1,-1e-1", "-o", "neg.mps"], capsys)
    assert rc == 0, err
    assert (work / "neg.mps").is_file() and "wrote neg.mps" in out


SUBPROCESS_CASES = [  # each start imports torch: a few seconds, so two in the quick suite
    pytest.param(["control", "push_t", "--model", "evil_torch.pt", "-o", "o.json"], r"loads safely", id="control"),
    pytest.param(["train", "trunc.npz", "-o", "o.pt"], r"not a complete \.npz", id="train"),
    pytest.param(["export", "random.pt", "--horizon", 2, "-o", "o.mps"], r"not a model file", id="export",
                 marks=pytest.mark.slow),
    pytest.param(["sparsify", "empty.npz", "-o", "sp"], r"empty", id="sparsify", marks=pytest.mark.slow),
    pytest.param(["control", "toy-pwa", "--episodes", 0, "-o", "o.json"], r"--episodes", id="usage",
                 marks=pytest.mark.slow),
]


@pytest.mark.parametrize("argv,pattern", SUBPROCESS_CASES)
def test_real_processes_exit_2_with_one_line(ws, argv, pattern):
    work, marker = ws
    before = _snapshot(work)
    env = dict(os.environ, PYTHONPATH=str(Path(cli.__file__).resolve().parents[1]))
    proc = subprocess.run([sys.executable, "-m", "nn2mip.cli", *map(str, argv)], cwd=work, env=env,
                          capture_output=True, text=True, timeout=300)
    assert_refused(proc.returncode, proc.stderr, pattern)
    _assert_untouched(work, marker, before)


@pytest.mark.slow
def test_mip_worker_process_is_gone_after_the_run(ws, capsys):
    """The MIP planner's worker process (spawned by default) ends with the command."""
    work, _ = ws
    procs = _children()
    rc, _out, err = run_cli(["control", "toy-pwa", "--planner", "mip", "--episodes", 1, "--steps", 1,
                             "--horizon", 2, "-o", "log.json", "--no-progress"], capsys)
    assert rc == 0, err
    assert _children() <= procs
