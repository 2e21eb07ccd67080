"""highspy_threads_option: the thread count HiGHS' process-wide scheduler accepts."""

import subprocess
import sys


def test_threads_option_follows_the_process_scheduler():
    """In a fresh process: one thread is accepted first; once the scheduler runs another count,
    asking for one thread yields {} (run in a child: the scheduler state is process-wide)."""
    code = (
        "import highspy\n"
        "from nn2mip.solvers.highs import highspy_threads_option\n"
        "assert highspy_threads_option(2) == {'threads': 2}\n"
        "assert highspy_threads_option(1) == {}\n"
        "assert highspy_threads_option(2) == {'threads': 2}\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
