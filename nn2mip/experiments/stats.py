"""Paired statistics of final task errors (the same goals or starts for both sides): bootstrap
intervals of the ratio of means, and the exact sign test with the paired mean difference;
:func:`paired_difference`, the bootstrap interval of a paired mean difference (e.g. of success rates)."""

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


def paired_comparison(mip, mppi) -> dict:
    """Per-episode comparison of final distances on the same seeds (episode k starts alike for both).

    ``mip_closer_episodes`` of ``of``; the mean and s.e.m. of ``mip - mppi`` (negative: the MIP
    ends closer); the two-sided exact sign-test p-value of the closer counts (ties dropped), the
    chance of a split at least this uneven if neither planner were better. The paired s.e.m. is
    the one to read: both planners fail on the same hard starts, which inflates the unpaired s.e.m.
    """
    from math import comb

    a, b = np.asarray(mip, float), np.asarray(mppi, float)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise ValueError(f"paired_comparison needs two equal-length 1-D lists of final distances, got "
                         f"{a.shape} and {b.shape}")
    diff = a - b
    wins, losses = int(np.sum(diff < 0)), int(np.sum(diff > 0))
    m = wins + losses
    k = min(wins, losses)
    p = min(1.0, 2.0 * sum(comb(m, i) for i in range(k + 1)) / 2.0 ** m) if m else 1.0
    return {"mip_closer_episodes": wins, "of": len(diff), "difference_mean": float(diff.mean()),
            "difference_sem": float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else None,
            "sign_test_p": float(p)}


def paired_difference(a, b, boot: int = 2000, seed: int = 0) -> dict:
    """Mean of ``a - b`` over paired samples (e.g. per-goal success, 1 or 0, of two planners on the
    same goals) with a 95% bootstrap interval over the pairs; ``excludes_zero`` when the interval
    lies wholly on one side of 0."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise ValueError(f"paired_difference needs two equal-length 1-D lists, got {a.shape} and {b.shape}")
    d = a - b
    idx = np.random.default_rng(seed).integers(0, len(d), (boot, len(d)))
    means = d[idx].mean(1)
    lo, hi = float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))
    return {"pairs": len(d), "difference": float(d.mean()), "ci95": [lo, hi], "excludes_zero": bool(lo > 0 or hi < 0)}
