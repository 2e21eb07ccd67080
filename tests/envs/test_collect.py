"""Random-data collection: schema, metadata, determinism and worker-count independence."""

import numpy as np
import pytest

from nn2mip.data import load_dataset
from nn2mip.envs.collect import collect, collect_to_file


def test_collect_schema_and_metadata(tmp_path):
    ds = collect("push_t", transitions=25, episode_length=5, seed=3, progress=False)
    assert ds.obs.shape == (5, 6, 8) and ds.actions.shape == (5, 5, 4)
    assert ds.obs.dtype == np.float32 and ds.actions.dtype == np.float32
    m = ds.meta
    assert m["task"] == "push_t" and m["seed"] == 3 and m["transitions"] == 25 and m["episode_length"] == 5
    assert m["action_low"] == [0.0] * 4 and m["action_high"] == [500.0] * 4 and m["discrete_actions"] is None
    assert len(m["obs_names"]) == 8 and m["env_kwargs"]["workspace"] == 500.0
    assert np.all(ds.actions >= 0) and np.all(ds.actions <= 500)
    # consecutive observations of an episode chain: most random pushes move the T
    assert (np.abs(np.diff(ds.obs, axis=1)).max(-1) > 0.5).mean() > 0.6
    path = tmp_path / "pt.npz"
    collect_to_file(path, "pushing", transitions=10, episode_length=5, seed=3, progress=False)
    back = load_dataset(path, task="push_t")
    assert np.array_equal(back.obs, ds.obs[:2]) and back.meta["version"] == 1
    with pytest.raises(FileExistsError, match="--force"):
        collect_to_file(path, "push_t", transitions=10, episode_length=5, progress=False)


def test_transitions_round_up_to_whole_episodes():
    ds = collect("push_t", transitions=7, episode_length=3, progress=False)
    assert ds.transitions == 9 and ds.meta["transitions"] == 9


def test_same_data_for_any_worker_count_and_seed_matters():
    a = collect("push_t", transitions=24, episode_length=3, seed=1, workers=1, progress=False)
    b = collect("push_t", transitions=24, episode_length=3, seed=1, workers=2, progress=False)
    c = collect("push_t", transitions=24, episode_length=3, seed=2, workers=1, progress=False)
    assert np.array_equal(a.obs, b.obs) and np.array_equal(a.actions, b.actions)
    assert not np.allclose(a.obs, c.obs)
    # any episode alone is reproducible too: the first 2 episodes of a bigger collection
    d = collect("push_t", transitions=6, episode_length=3, seed=1, progress=False)
    assert np.array_equal(d.obs, a.obs[:2])


def test_spawned_workers_give_the_same_data():
    # spawn is what runs once torch is imported (fork would be unsafe then)
    a = collect("sorting", transitions=8, episode_length=2, seed=5, workers=1, progress=False)
    b = collect("sorting", transitions=8, episode_length=2, seed=5, workers=2, start_method="spawn", progress=False)
    assert np.array_equal(a.obs, b.obs) and np.array_equal(a.actions, b.actions)


def test_sorting_metadata_and_cartpole_discrete_values():
    s = collect("sorting", transitions=4, episode_length=2, n_colors=3, n_per_color=2, progress=False)
    assert s.obs.shape == (2, 3, 12)
    assert s.meta["n_objects"] == 6 and s.meta["colors"] == [0, 0, 1, 1, 2, 2] and s.meta["n_colors"] == 3
    assert s.meta["env_kwargs"]["n_per_color"] == 2
    c = collect("cartpole", transitions=40, episode_length=20, progress=False)
    assert c.meta["discrete_actions"] == [0.0, 1.0] and c.actions.shape == (2, 20, 1)
    assert set(np.unique(c.actions)) == {0.0, 1.0}


def test_bad_arguments_fail_before_collecting():
    with pytest.raises(ValueError, match="workers"):
        collect("push_t", transitions=4, workers=0, progress=False)
    with pytest.raises(TypeError, match="no parameter"):
        collect("push_t", transitions=4, n_colours=2, progress=False)
