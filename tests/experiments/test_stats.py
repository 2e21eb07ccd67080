"""nn2mip.experiments.stats: the paired sign test of final distances."""

import numpy as np
import pytest

from nn2mip.experiments.stats import paired_comparison


def test_paired_comparison_counts_sem_and_sign_test():
    pc = paired_comparison
    # diffs -1, -1, -1, +5, 0 (a tie): 3 MIP wins, 1 loss; sign test over 4 untied: 2 (1 + 4) / 16
    r = pc([1.0, 2.0, 3.0, 10.0, 7.0], [2.0, 3.0, 4.0, 5.0, 7.0])
    assert r["mip_closer_episodes"] == 3 and r["of"] == 5
    assert r["difference_mean"] == pytest.approx(0.4)
    assert r["difference_sem"] == pytest.approx(np.std([-1, -1, -1, 5, 0], ddof=1) / np.sqrt(5))
    assert r["sign_test_p"] == pytest.approx(10 / 16)
    # ten wins of ten: 2 / 2^10; an even split: 1
    assert pc(np.zeros(10), np.ones(10))["sign_test_p"] == pytest.approx(2 / 1024)
    assert pc([0.0, 1.0], [1.0, 0.0])["sign_test_p"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="equal-length"):
        pc([1.0, 2.0], [1.0])
