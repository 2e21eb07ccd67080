"""examples/qualitative.py (paper Fig. 5): a tiny run of every task writes the figure, the GIF
and a log whose actions replayed in the simulator give its distances; a rerun resumes."""

import json

import numpy as np
import pytest
from PIL import Image

from nn2mip.experiments import qualitative


def _replay(task, log):
    """The distances after each logged action, replayed in a fresh env from the logged seed."""
    from nn2mip.envs import make
    from nn2mip.envs.sorting import SortingEnv

    s = log["settings"]
    env = SortingEnv(n_colors=s["objects"][0], n_per_color=s["objects"][1]) if task == "sorting" else make(task)
    obs, _ = env.reset(seed=s["seed"])
    goal = env.sample_goal(np.random.default_rng([s["seed"], 7919]))  # run_episode's goal stream
    out = [env.metrics(obs, goal)["distance"]]
    for r in log["steps"]:
        obs, *_ = env.step(np.asarray(r["action"], float))
        out.append(env.metrics(obs, goal)["distance"])
    return out


def _gif_seconds(path):
    gif = Image.open(path)
    total = 0
    for k in range(gif.n_frames):
        gif.seek(k)
        total += gif.info["duration"]
    return total / 1000


def test_quick_run_of_every_task_writes_figures_and_a_faithful_log(tmp_path, capsys, monkeypatch):
    mod = qualitative
    argv = ["--quick", "--work", str(tmp_path / "work"), "--results", str(tmp_path / "res"), "--no-progress"]
    assert mod.main(argv) == 0
    res = tmp_path / "res"
    for task in ("push_t", "rope", "sorting"):
        log = json.loads((res / f"{task}_quick.json").read_text())
        n = len(log["steps"])
        assert 1 <= n <= 2 and log["settings"]["steps"] == 2, task
        assert len(log["distances"]) == n + 1
        assert log["distances"][0] == pytest.approx(log["initial"]["distance"])
        assert log["distances"][-1] == pytest.approx(log["final"]["distance"])
        # the frames shown: the first and the last of the episode
        assert log["shown_frames"][0] == 0 and log["shown_frames"][-1] == n
        assert log["errors"] == 0 and all("seconds" in r for r in log["steps"]), task  # every step planned
        src = [r["plan_source"] for r in log["steps"]]  # CBC's incumbent or the warm start, per push
        assert set(src) <= {"solver", "warm_start"} and log["solver_plan_fraction"] == src.count("solver") / n
        np.testing.assert_allclose(_replay(task, log), log["distances"], rtol=1e-6, atol=1e-6, err_msg=task)
        assert Image.open(res / f"{task}_quick.png").size[0] > 500
        # the start and one frame per push, 0.5 s each (Pillow merges equal frames, adding their durations)
        assert _gif_seconds(res / f"{task}_quick.gif") == pytest.approx(0.5 * (n + 1))
    assert json.loads((res / "sorting_quick.json").read_text())["settings"]["objects"] == [2, 1]

    # a rerun skips finished tasks; --force redoes one
    capsys.readouterr()
    monkeypatch.setattr(mod, "CASES", {t: (lambda a: pytest.fail("a finished task was rerun")) for t in mod.CASES})
    assert mod.main(argv) == 0
    assert capsys.readouterr().out.count("skipped") == 3
    with pytest.raises(SystemExit, match="unknown task"):
        mod.main(argv + ["--tasks", "cartpole"])
