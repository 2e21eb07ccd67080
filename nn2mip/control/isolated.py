"""Run a planner in a long-lived child process, so a solver crash cannot kill the MPC run.

CBC has crashed here with SIGSEGV inside a heuristic (docs/design.md §5). ``Program.solve(
isolate=True)`` spawns a process per solve (about 2 s each here: too slow for 1 s steps);
:class:`IsolatedPlanner` instead builds the planner once inside one spawned worker and
sends it each ``plan`` request. If the worker dies, or does not answer within
``timeout`` seconds, the call raises :class:`PlanningError` naming the exit code (the MPC
loop logs it and falls back to the shifted previous plan) and the next call starts a
fresh worker (which recompiles; the warm start is lost).
"""

from __future__ import annotations

import multiprocessing as mp
import signal

import numpy as np

from nn2mip.control.base import PlanningError

_ATTRS = ("name", "horizon", "state_dim", "action_dim", "history", "action_low", "action_high",
          "action_values", "cost")


def _worker(conn, factory, args, kwargs):
    try:
        import torch
        torch.set_num_threads(1)
        planner = factory(*args, **kwargs)
        conn.send(("ready", {k: getattr(planner, k) for k in _ATTRS}))
    except BaseException as exc:  # report the build error to the parent
        conn.send(("error", type(exc).__name__, str(exc)))
        return
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg[0] == "stop":
            return
        try:
            if msg[0] == "reset":
                planner.reset()
                conn.send(("ok", None, {}))
            else:
                plan = planner.plan(msg[1], msg[2])
                conn.send(("ok", plan, dict(planner.last_stats)))
        except Exception as exc:
            conn.send(("error", type(exc).__name__, str(exc), dict(planner.last_stats or {})))


class IsolatedPlanner:
    """``factory(*args, **kwargs)`` (picklable; e.g. :func:`nn2mip.control.factory.make_planner`)
    builds the planner in a spawned worker; this object has the planner interface.

    ``timeout``: seconds to wait for one plan (default 60); ``build_timeout`` for the build.
    Call :meth:`close` when done (also on garbage collection).
    """

    def __init__(self, factory, *args, timeout: float = 60.0, build_timeout: float = 300.0, **kwargs):
        self._spec = (factory, args, kwargs)
        self.timeout, self.build_timeout = float(timeout), float(build_timeout)
        self._proc = None
        self.restarts = 0
        self.last_stats: dict = {}
        self._start()

    def _start(self):
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, *self._spec), daemon=True)
        proc.start()
        child.close()
        self._conn, self._proc = parent, proc
        if not parent.poll(self.build_timeout):
            self._kill()
            raise PlanningError(f"the planner worker did not start within {self.build_timeout:.0f} s")
        try:
            msg = parent.recv()
        except EOFError:
            code = proc.join(1) or proc.exitcode
            raise PlanningError(f"the planner worker died while building the planner (exit code {code})") from None
        if msg[0] == "error":
            self._kill()
            raise PlanningError(f"building the planner in the worker failed: {msg[1]}: {msg[2]}")
        for k, v in msg[1].items():
            setattr(self, k, v)

    @property
    def pid(self) -> int | None:
        """The worker's process id (None between a crash and the next call's restart)."""
        return None if self._proc is None else self._proc.pid

    def _kill(self):
        if self._proc is not None and self._proc.is_alive():
            self._proc.kill()
        if self._proc is not None:
            self._proc.join(5)

    def _died(self, what: str):
        self._kill()
        code = self._proc.exitcode
        why = f"exit code {code}"
        if code is not None and code < 0:
            try:
                why += f" ({signal.Signals(-code).name})"
            except ValueError:
                pass
        self._proc = None
        self.restarts += 1
        return PlanningError(f"the planner worker {what} ({why}); a fresh worker starts on the next call")

    def _call(self, msg, timeout):
        if self._proc is None:
            self._start()
        try:
            self._conn.send(msg)
            if not self._conn.poll(timeout):
                raise self._died(f"did not answer within {timeout:.0f} s and was killed")
            reply = self._conn.recv()
        except (EOFError, BrokenPipeError, ConnectionResetError, OSError):
            raise self._died("died") from None
        if reply[0] == "error":
            self.last_stats = reply[3] if len(reply) > 3 else {}
            raise PlanningError(f"{reply[1]}: {reply[2]}")
        return reply

    def plan(self, history, goal) -> np.ndarray:
        """Plan in the worker; see :meth:`nn2mip.control.base.Planner.plan`."""
        _, plan, stats = self._call(("plan", history, goal), self.timeout)
        self.last_stats = {**stats, "isolated": True, "restarts": self.restarts}
        return plan

    def reset(self) -> None:
        """Reset the worker's planner (forget its warm start)."""
        self.last_stats = {}
        if self._proc is not None:
            self._call(("reset",), self.timeout)

    def close(self) -> None:
        """Stop the worker."""
        if self._proc is not None:
            try:
                self._conn.send(("stop",))
                self._proc.join(5)
            except (OSError, BrokenPipeError):
                pass
            self._kill()
            self._proc = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
