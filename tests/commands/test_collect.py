"""``nn2mip collect``: writes the dataset, refuses to overwrite without --force."""

import numpy as np

from nn2mip.cli import main
from nn2mip.data import load_dataset


def test_cli_collect_writes_and_refuses_overwrite(tmp_path, capsys):
    out = tmp_path / "sort.npz"
    args = ["collect", "sorting", "--transitions", "6", "--episode-length", "3", "-o", str(out),
            "--workers", "1", "--no-progress", "--n-per-color", "2", "--seed", "4"]
    assert main(args) == 0
    ds = load_dataset(out, task="sorting")
    assert ds.obs.shape == (2, 4, 8) and ds.meta["seed"] == 4 and ds.meta["n_objects"] == 4
    assert "wrote" in capsys.readouterr().out
    before = out.read_bytes()
    assert main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(args[:-1] + ["5", "--force"]) == 0
    assert load_dataset(out).meta["seed"] == 5 and not np.array_equal(load_dataset(out).obs, ds.obs)


def test_cli_collect_errors_are_one_line(tmp_path, capsys):
    assert main(["collect", "nope", "-o", str(tmp_path / "x.npz")]) == 2
    assert "unknown task 'nope'" in capsys.readouterr().err
    assert main(["collect", "sorting", "--quick", "--env", "n_colors=7", "-o", str(tmp_path / "x.npz")]) == 2
    assert "n_colors must be 2 or 3" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_cli_collect_pwa_delegates_to_the_pwa_generator(tmp_path, capsys):
    from nn2mip.envs import pwa

    out = tmp_path / "pwa.npz"
    assert main(["collect", "pwa", "--transitions", "50", "--env", "function=pwa2", "-o", str(out)]) == 0
    with np.load(out) as f:
        X, Y = f["X"], f["Y"]
    assert X.shape == (50, 2) and np.allclose(Y[:, 0], pwa.get_function("pwa2")(X), atol=1e-5)
    assert main(["collect", "pwa", "--env", "function=nope", "-o", str(tmp_path / "p2.npz")]) == 2
    assert "unknown PWA function" in capsys.readouterr().err
