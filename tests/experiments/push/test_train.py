"""nn2mip.experiments.push.train: stage 2: polishing a spectrum, the object frame, an independent training seed."""


import numpy as np

from nn2mip.experiments.push.cli import config_from_args, parser
from nn2mip.experiments.push.compare import fingerprint
from nn2mip.experiments.push.config import Config
from nn2mip.experiments.push.train import stage_polish, stage_spectrum


def test_stage_polish_trains_the_sparse_models_on_and_keeps_their_units(tmp_path):
    import torch

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.experiments.spectra import load_spectrum
    from nn2mip.sparsify.gates import gates_of

    rng = np.random.default_rng(0)
    obs = np.cumsum(rng.normal(size=(40, 6, 8)), axis=1)
    actions = rng.uniform(0, 500, size=(40, 5, 4))
    save_dataset(tmp_path / "d.npz", obs, actions, {"task": "push_t"})
    ds = load_dataset(tmp_path / "d.npz")
    cfg = Config(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1)
    stage_spectrum(cfg, tmp_path / "src", ds)
    index = stage_polish(cfg, tmp_path / "dst", ds, tmp_path / "src" / "spectrum", epochs=2)
    src, dst = load_spectrum(tmp_path / "src" / "spectrum"), load_spectrum(tmp_path / "dst" / "spectrum")
    assert [n for n, _, _ in dst] == [n for n, _, _ in src] and index["relu_counts"] == [n for n, _, _ in src]
    (_, full0, _), (_, sp0, _) = src
    (_, full1, _), (_, sp1, _) = dst
    assert all(torch.equal(a, b) for a, b in zip(full0.state_dict().values(), full1.state_dict().values()))
    assert not all(torch.equal(a, b) for a, b in zip(sp0.state_dict().values(), sp1.state_dict().values()))
    kinds = [g.eval_kinds().tolist() for _, g in gates_of(sp0)]
    kinds1 = [g.eval_kinds().tolist() for _, g in gates_of(sp1)]
    assert kinds == kinds1  # same ReLUs: the MIP keeps its size
    rounds = index["meta"]["rounds"]
    assert rounds[0]["val_error_before"] == rounds[0]["val_error_after"]  # the full model is not trained
    assert np.isfinite(rounds[1]["val_error_after"])


def test_object_frame_spectrum_models_read_the_object_frame(tmp_path):
    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.envs import make
    from nn2mip.experiments.spectra import load_spectrum

    rng = np.random.default_rng(0)
    obs = 250 + np.cumsum(rng.normal(size=(30, 6, 8)), axis=1)
    save_dataset(tmp_path / "d.npz", obs, rng.uniform(0, 500, size=(30, 5, 4)), {"task": "push_t"})
    cfg = Config(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1, frame="object")
    stage_spectrum(cfg, tmp_path / "run", load_dataset(tmp_path / "d.npz"))
    P = make("push_t").object_frame_map(1)
    for _, model, _ in load_spectrum(tmp_path / "run" / "spectrum"):
        np.testing.assert_allclose(model.input_map.numpy(), P, atol=1e-7)


def test_train_seed_trains_an_independent_model_on_the_same_data_and_keeps_the_goals(tmp_path):
    import torch

    from nn2mip.data import load_dataset, save_dataset
    from nn2mip.experiments.spectra import load_spectrum

    rng = np.random.default_rng(2)
    save_dataset(tmp_path / "d.npz", np.cumsum(rng.normal(size=(30, 4, 8)), axis=1),
                 rng.uniform(0, 500, size=(30, 3, 4)), {"task": "push_t"})
    ds = load_dataset(tmp_path / "d.npz")
    small = dict(hidden=(8, 8), rollout=2, schedule=(6,), epochs_initial=1, epochs_per_round=1)
    for name, seed in (("a", None), ("b", 0), ("c", 3)):
        stage_spectrum(Config(train_seed=seed, **small), tmp_path / name, ds)
    full = {name: load_spectrum(tmp_path / name / "spectrum")[0][1].state_dict() for name in "abc"}
    assert all(torch.equal(full["a"][k], full["b"][k]) for k in full["a"])  # None: the run's seed, 0
    assert not all(torch.equal(full["a"][k], full["c"][k]) for k in full["a"])
    c = config_from_args(parser().parse_args(["--train-seed", "3"]))
    assert c.train_seed == 3 and c.seed == 0
    assert fingerprint(c, 24, ("mip",), True) == fingerprint(Config(), 24, ("mip",), True)  # same goals
