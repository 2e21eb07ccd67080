"""``nn2mip collect`` under signals: Ctrl-C / SIGTERM stop every worker promptly and leave the
previous output file as it was; killing the parent leaves no orphaned workers."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="tracks processes through /proc")


def _stat(pid: int):
    """(state, ppid, start time) of a process, or None when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[1]), int(fields[19])


def _alive(proc) -> bool:
    pid, start = proc
    st = _stat(pid)
    return st is not None and st[2] == start and st[0] not in ("Z", "X")  # a zombie has exited


def _descendants(root: int) -> set:
    """{(pid, start time)} of every live process below ``root``."""
    children = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None and st[0] not in ("Z", "X"):
                children.setdefault(st[1], []).append((int(entry.name), st[2]))
    out, todo = set(), [root]
    while todo:
        for child in children.get(todo.pop(), []):
            out.add(child)
            todo.append(child[0])
    return out


def _wait_gone(procs, seconds: float) -> set:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        left = {p for p in procs if _alive(p)}
        if not left:
            return left
        time.sleep(0.05)
    return {p for p in procs if _alive(p)}


@pytest.mark.parametrize("how", ["ctrl-c", "sigint", "sigterm", "sigkill"])
def test_signals_stop_every_worker_and_keep_the_previous_file(tmp_path, how):
    out = tmp_path / "sorting.npz"
    previous = os.urandom(4096)
    out.write_bytes(previous)
    cmd = [sys.executable, "-m", "nn2mip.cli", "collect", "sorting", "--transitions", "100000000",
           "--workers", "2", "-o", str(out), "--force", "--no-progress"]
    # a session of its own: "ctrl-c" signals the whole process group, as a terminal does
    parent = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = set()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and parent.poll() is None:
            seen |= _descendants(parent.pid)
            workers = [p for p in seen if _alive(p)]
            if len(workers) >= 2:
                break
            time.sleep(0.1)
        assert parent.poll() is None, parent.communicate()[1]
        assert len([p for p in seen if _alive(p)]) >= 2, "the worker processes never started"
        time.sleep(1.0)  # the workers are in their episodes now
        seen |= _descendants(parent.pid)
        if how == "ctrl-c":
            os.killpg(parent.pid, signal.SIGINT)
        else:
            os.kill(parent.pid, {"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sigkill": signal.SIGKILL}[how])
        t0 = time.monotonic()
        _, err = parent.communicate(timeout=10)
        left = _wait_gone(seen, (5 if how == "sigkill" else 10) - (time.monotonic() - t0))
        assert not left, f"still running {time.monotonic() - t0:.1f} s after {how}: {sorted(left)}"
    finally:
        for proc in seen:  # a failed run must not leave workers at full CPU
            if _alive(proc):
                os.kill(proc[0], signal.SIGKILL)
        if parent.poll() is None:
            parent.kill()
        parent.wait()
    assert out.read_bytes() == previous
    assert not [p for p in tmp_path.iterdir() if p.name != out.name], "a temporary file was left behind"
    if how == "sigkill":
        assert parent.returncode == -signal.SIGKILL
        return
    name = "SIGTERM" if how == "sigterm" else "SIGINT"
    assert parent.returncode == 128 + getattr(signal, name), err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"interrupted by {name}" in lines[0] and "is unchanged" in lines[0], err
