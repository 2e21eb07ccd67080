"""A planner in a worker process: a crash is a PlanningError, the MPC run goes on.

Each worker start spawns a Python that imports torch (seconds), so the crash test is
marked slow; the quick test checks one isolated MIP plan against the in-process one."""

import numpy as np
import pytest

from nn2mip.control import PlanningError
from nn2mip.control.factory import make_planner
from nn2mip.control.isolated import IsolatedPlanner
from nn2mip.control.mpc import run_episode
from nn2mip.control.toy import CrashingPlanner, pwa_env, pwa_model

HIST = (np.array([[0.0]]), np.zeros((0, 1)))


@pytest.mark.slow
def test_mpc_survives_a_crashing_planner_and_the_worker_restarts():
    env = pwa_env(start=[0.0])
    p = IsolatedPlanner(CrashingPlanner, crash_on=(2,))
    try:
        # calls: 1 ok, 2 SIGSEGV -> fallback, restart: 1 ok, 2 SIGSEGV again
        ep = run_episode(env, p, goal=[0.5], steps=4, seed=0)
        assert [r["fallback"] for r in ep["steps"]] == [None, "shift", None, "shift"]
        assert "SIGSEGV" in ep["steps"][1]["error"] and p.restarts == 2
        assert p.plan(HIST, [0.0]).shape == (2, 1)
    finally:
        p.close()


def test_isolated_mip_planner_matches_in_process():
    setup = {"state_dim": 1, "action_dim": 1, "history": 1, "action_low": np.array([-1.0]),
             "action_high": np.array([1.0]), "action_values": None, "state_bounds": (np.array([-3.0]), np.array([3.0]))}
    local = make_planner("mip", pwa_model(), setup, horizon=3, gap=0.0, time_limit=10.0)
    iso = IsolatedPlanner(make_planner, "mip", pwa_model(), setup, horizon=3, gap=0.0, time_limit=10.0)
    try:
        a = local.plan(HIST, [1.7])
        b = iso.plan(HIST, [1.7])
        assert iso.last_stats["status"] == "optimal" and iso.last_stats["isolated"]
        assert iso.last_stats["objective"] == pytest.approx(local.last_stats["objective"], abs=1e-6)
        np.testing.assert_allclose(a, b, atol=1e-6)
        with pytest.raises(PlanningError, match="NaN"):
            iso.plan((np.array([[np.nan]]), np.zeros((0, 1))), [0.0])
    finally:
        iso.close()
