"""bench/bab_branching.py: every variant plans every problem in the region, with a certified bound."""

import numpy as np


def test_variants_plan_in_the_region_with_bounds(load_bench, small_sorting_task):
    bench = load_bench("bab_branching")
    task = small_sorting_task(2, problems=2)
    probs = [((y0[None], np.zeros((0, 4))), goal) for y0, goal in task.problems]
    rows = bench.run(task.model, task.setup(), probs, task.region, 2, 2, None, 8, tuple(bench.VARIANTS))
    assert set(rows) == set(bench.VARIANTS)
    for name, rs in rows.items():
        assert len(rs) == 2 and all(r["rounds"] <= 2 and r["region_violation"] <= 1e-6 for r in rs)
        assert all(r["best_bound"] <= r["objective"] + 1e-9 for r in rs)
    # filling the batch bounds more boxes in the same two rounds
    assert sum(r["subdomains"] for r in rows["earliest"]) > sum(r["subdomains"] for r in rows["no_fill"])
