"""Dataset schema round trips and the trajectory-window helpers."""

import numpy as np
import pytest

from nn2mip.data import (
    Dataset,
    DatasetError,
    data_ranges,
    load_dataset,
    make_windows,
    save_dataset,
    window_count,
)


def _dataset(E=3, T=6, d=2, a=1, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(E, T + 1, d)).astype(np.float32)
    act = rng.normal(size=(E, T, a)).astype(np.float32)
    return Dataset(obs, act, {"task": "toy"})


def test_save_load_round_trip(tmp_path):
    ds = _dataset()
    path = save_dataset(tmp_path / "d.npz", ds.obs, ds.actions, {"task": "toy", "seed": 3})
    back = load_dataset(path, task="toy")
    np.testing.assert_array_equal(back.obs, ds.obs)
    np.testing.assert_array_equal(back.actions, ds.actions)
    assert back.meta["obs_dim"] == 2 and back.meta["action_dim"] == 1 and back.meta["seed"] == 3
    with pytest.raises(DatasetError, match="task 'toy', not 'push_t'"):
        load_dataset(path, task="push_t")
    with pytest.raises(FileExistsError):
        save_dataset(path, ds.obs, ds.actions, {"task": "toy"})


def test_bad_shapes_are_explained(tmp_path):
    ds = _dataset()
    with pytest.raises(DatasetError, match="one more observation than actions"):
        save_dataset(tmp_path / "bad.npz", ds.obs[:, :-1], ds.actions, {})


@pytest.mark.parametrize("length", [1, 2, 4, 7])
def test_windows_match_direct_slicing(length):
    ds = _dataset(E=3, T=6)
    obs, act = make_windows(ds, length)
    per_ep = ds.obs.shape[1] - length + 1
    assert obs.shape == (3 * per_ep, length, 2)
    assert act.shape == (3 * per_ep, length - 1, 1)
    assert window_count(ds, length) == obs.shape[0]
    for e in range(3):
        for s in range(per_ep):
            i = e * per_ep + s
            np.testing.assert_array_equal(obs[i], ds.obs[e, s:s + length])
            np.testing.assert_array_equal(act[i], ds.actions[e, s:s + length - 1])


def test_windows_longer_than_episodes_are_refused():
    ds = _dataset(T=3)
    assert window_count(ds, 5) == 0
    with pytest.raises(DatasetError, match="fewer than the window of 5"):
        make_windows(ds, 5)


def test_split_is_by_episode():
    ds = _dataset(E=10)
    tr, va = ds.split(0.2, seed=1)
    assert tr.episodes == 8 and va.episodes == 2
    rows = {ds.obs[e].tobytes() for e in range(10)}
    assert {tr.obs[e].tobytes() for e in range(8)} | {va.obs[e].tobytes() for e in range(2)} == rows


def test_data_ranges_per_dimension():
    ds = _dataset()
    r = data_ranges(ds)
    np.testing.assert_allclose(r["obs_min"], ds.obs.min(axis=(0, 1)))
    np.testing.assert_allclose(r["action_max"], ds.actions.max(axis=(0, 1)))
    assert all(isinstance(v, float) for v in r["obs_max"])


@pytest.mark.parametrize("content,match", [
    (b"", r"empty \(0 bytes\)"),
    (b"\x93NUMPY random bytes" * 20, r"not a complete \.npz"),
    ("truncated", r"not a complete \.npz"),
    ("object_array", r"pickled Python objects"),
    ("no_obs", r"has no obs, actions array"),
])
def test_damaged_and_foreign_dataset_files_are_one_clear_line(tmp_path, content, match):
    from nn2mip.data import DatasetError, load_dataset, save_dataset

    path = tmp_path / "d.npz"
    if content == "truncated":
        save_dataset(tmp_path / "good.npz", np.zeros((2, 3, 1)), np.zeros((2, 2, 1)), {"task": "t"})
        path.write_bytes((tmp_path / "good.npz").read_bytes()[:200])
    elif content == "object_array":
        np.savez(path, obs=np.array([{"a": 1}], dtype=object))
    elif content == "no_obs":
        np.savez(path, meta=np.array("{}"))
    else:
        path.write_bytes(content)
    with pytest.raises(DatasetError, match=match) as info:
        load_dataset(path)
    text = str(info.value)
    assert "\n" not in text and "allow_pickle" not in text and str(path) in text
