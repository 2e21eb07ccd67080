import json

import numpy as np
import pytest

from nn2mip.control.mpc import format_summary, run_episode, run_episodes
from nn2mip.control.sampling import CEM, MPPI
from nn2mip.control.toy import point_mass_env, pwa_env


def test_closed_loop_reaches_goal():
    env = point_mass_env(start=[-1.5, 1.5])
    p = MPPI(env.dynamics, horizon=3, state_dim=2, action_dim=2, samples=200, iterations=3)
    ep = run_episode(env, p, goal=[1.0, -1.0], steps=10, seed=0)
    assert ep["metrics"]["success"], ep["metrics"]
    assert ep["steps"][0]["distance"] > ep["steps"][-1]["distance"]
    assert all(r["replanned"] and r["seconds"] > 0 for r in ep["steps"])
    json.dumps(ep)  # the log is JSON-able as is


def test_observations_are_the_states_the_loop_saw():
    env = point_mass_env(start=[-1.5, 1.5])
    p = MPPI(env.dynamics, horizon=3, state_dim=2, action_dim=2, samples=100, iterations=2)
    seen = []
    ep = run_episode(env, p, goal=[1.0, -1.0], steps=6, seed=0, observations=seen)
    assert len(seen) == len(ep["steps"]) + 1
    np.testing.assert_allclose(seen[0], [-1.5, 1.5])
    np.testing.assert_allclose(seen[-1], ep["final_obs"])
    # each is the state after the logged action: a replay of the actions gives the same states
    replay = point_mass_env(start=[-1.5, 1.5])
    replay.reset(seed=0)
    for t, r in enumerate(ep["steps"]):
        np.testing.assert_allclose(seen[t + 1], replay.step(r["action"])[0], atol=1e-9)


def test_replan_every_k_steps_applies_the_plan():
    env = pwa_env(start=[-2.0])
    p = CEM(env.dynamics, horizon=4, state_dim=1, action_dim=1, samples=100, elites=10, iterations=2)
    ep = run_episode(env, p, goal=[1.0], steps=8, replan_every=3, seed=0)
    assert [r["replanned"] for r in ep["steps"]] == [True, False, False] * 2 + [True, False]


class Flaky(MPPI):
    """Raises on chosen calls, like a solver that fails mid-episode."""

    def __init__(self, *a, fail_on=(), **kw):
        super().__init__(*a, **kw)
        self.calls, self.fail_on = 0, set(fail_on)

    def plan(self, history, goal):
        self.calls += 1
        if self.calls in self.fail_on:
            raise RuntimeError("solver crashed (simulated)")
        return super().plan(history, goal)


def test_failures_are_logged_and_the_run_goes_on(tmp_path):
    env = pwa_env(start=[-2.0])
    p = Flaky(env.dynamics, horizon=4, state_dim=1, action_dim=1, samples=50, iterations=2, fail_on={1, 3, 7})
    out = tmp_path / "log.json"
    res = run_episodes(env, p, episodes=2, steps=4, goals=[[1.0], [0.5]], out=out, progress=False)
    steps = res["episodes"][0]["steps"]
    assert steps[0]["fallback"] == "random" and "simulated" in steps[0]["error"]
    assert steps[2]["fallback"] == "shift" and steps[1]["fallback"] is None
    assert res["episodes"][1]["steps"][2]["fallback"] == "shift"  # call 7 = episode 2, step 3
    on_disk = json.loads(out.read_text())
    assert len(on_disk["episodes"]) == 2 and on_disk["summary"]["fallbacks"] == 3
    assert "errors" in format_summary(on_disk["summary"])


class DiesInEpisode2(MPPI):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.calls = 0

    def plan(self, history, goal):
        self.calls += 1
        if self.calls == 5:
            raise KeyboardInterrupt  # not an Exception: the loop must not swallow it
        return super().plan(history, goal)


def test_finished_episodes_survive_an_abort(tmp_path):
    env = pwa_env(start=[-2.0])
    p = DiesInEpisode2(env.dynamics, horizon=3, state_dim=1, action_dim=1, samples=20, iterations=1)
    out = tmp_path / "log.json"
    with pytest.raises(KeyboardInterrupt):
        run_episodes(env, p, episodes=3, steps=3, out=out, progress=False)
    on_disk = json.loads(out.read_text())
    assert len(on_disk["episodes"]) == 1 and on_disk["summary"]["episodes"] == 1


def test_existing_log_needs_force(tmp_path):
    out = tmp_path / "log.json"
    out.write_text("{}")
    env = pwa_env(start=[0.0])
    p = MPPI(env.dynamics, horizon=2, state_dim=1, action_dim=1, samples=10, iterations=1)
    with pytest.raises(FileExistsError, match="force"):
        run_episodes(env, p, episodes=1, steps=1, out=out, progress=False)
    run_episodes(env, p, episodes=1, steps=1, out=out, force=True, progress=False)
    assert len(json.loads(out.read_text())["episodes"]) == 1


def test_history_two_is_padded_and_shifted():
    """A planner with history 2 gets a full window from step 0 on."""
    env = pwa_env(start=[0.0])
    seen = []

    class Spy(MPPI):
        def plan(self, history, goal):
            seen.append((np.array(history[0]).copy(), np.array(history[1]).copy()))
            return np.zeros((self.horizon, 1))

    p = Spy(lambda x: x[:, 1:2] + x[:, 3:4], horizon=2, state_dim=1, action_dim=1, history=2)
    run_episode(env, p, goal=[1.0], steps=3, seed=0)
    assert seen[0][0].shape == (2, 1) and seen[0][1].shape == (1, 1)
    assert seen[0][0].tolist() == [[0.0], [0.0]] and seen[0][1].tolist() == [[0.0]]
    assert seen[2][0][:, 0].tolist() == [0.0, 0.0] and seen[2][1].shape == (1, 1)


def test_fallbacks_are_shown_on_the_console(caplog):
    """A planner failure is never silent: the first of each distinct error says what the loop does."""
    env = pwa_env(start=[-2.0])
    p = Flaky(env.dynamics, horizon=4, state_dim=1, action_dim=1, samples=20, iterations=1, fail_on={1, 2, 3})
    with caplog.at_level("WARNING", logger="nn2mip"):
        res = run_episode(env, p, goal=[1.0], steps=3, seed=0)
    assert [r["fallback"] for r in res["steps"]] == ["random", "shift", "shift"]
    shown = [r.getMessage() for r in caplog.records if r.name == "nn2mip"]
    assert len(shown) == 1 and "a random action" in shown[0] and "simulated" in shown[0]


def test_zero_episodes_are_refused():
    env = pwa_env(start=[0.0])
    p = MPPI(env.dynamics, horizon=2, state_dim=1, action_dim=1, samples=10, iterations=1)
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        run_episodes(env, p, episodes=0, steps=1, progress=False)
