"""Paired bootstrap statistics of final task errors (the same goals for both sides)."""

from __future__ import annotations

import numpy as np


def paired(final_distances: dict, ref: str = "mip", other: str = "mppi", boot: int = 2000, seed: int = 0) -> dict:
    """Paired (same goals) comparison of final distances: ``other``'s mean over ``ref``'s with
    a 95% bootstrap interval over goals, and the fraction of goals where ``ref`` ends closer."""
    a, b = np.asarray(final_distances[ref], float), np.asarray(final_distances[other], float)
    k = min(len(a), len(b))
    a, b = a[:k], b[:k]
    idx = np.random.default_rng(seed).integers(0, k, (boot, k))
    ratios = b[idx].mean(1) / a[idx].mean(1)
    return {"goals": k, f"ratio_{other}_over_{ref}": float(b.mean() / a.mean()),
            "ratio_ci95": [float(np.quantile(ratios, 0.025)), float(np.quantile(ratios, 0.975))],
            f"{ref}_closer_fraction": float(np.mean(a < b - 1e-6)), "tie_fraction": float(np.mean(np.abs(a - b) <= 1e-6))}
