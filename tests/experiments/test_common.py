"""nn2mip.experiments.common: the results file's resume and refusal."""

import json

import numpy as np
import pytest

from nn2mip.experiments.common import ExperimentError, ResultsFile


def test_results_file_resumes_and_refuses_other_settings(tmp_path):
    path = tmp_path / "r.json"
    res = ResultsFile(path, {"a": 1})
    res.put("case1", {"err": np.float64(0.5), "steps": np.arange(3), "bad": float("nan")})
    on_disk = json.loads(path.read_text())
    assert on_disk["cases"]["case1"] == {"err": 0.5, "steps": [0, 1, 2], "bad": None}
    again = ResultsFile(path, {"a": 1})
    assert again.done("case1") and not again.done("case2")
    with pytest.raises(ExperimentError, match="differing: a"):
        ResultsFile(path, {"a": 2})
    fresh = ResultsFile(path, {"a": 2}, force=True)
    assert not fresh.done("case1")


def test_save_figure_writes_a_small_palette_png(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from nn2mip.experiments.common import save_figure

    fig, ax = plt.subplots(figsize=(4, 3))
    x = np.linspace(0, 1, 200)
    for k in range(5):
        ax.fill_between(x, x ** (k + 1), alpha=0.3)
        ax.plot(x, x ** (k + 1))
    path = save_figure(fig, tmp_path / "plot.png")
    with Image.open(path) as im:
        assert im.mode == "P"  # palette: at most 256 colours
        assert im.size[0] > 100 and im.size[1] > 100
        rgb = np.asarray(im.convert("RGB"))
    # the plot survived quantisation: it is not blank, and has both light and dark pixels
    assert rgb.min() < 100 and rgb.max() > 200
