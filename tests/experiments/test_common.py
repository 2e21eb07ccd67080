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
