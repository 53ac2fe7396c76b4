"""Statistics of comparisons between planners: exact paired tests, multiplicity, seed intervals.

- :func:`discordant`: the two discordant counts of paired binary outcomes (episode by episode).
- :func:`mcnemar_exact`: the exact (binomial) McNemar test on them, two-sided: under the null,
  each discordant pair goes either way with probability 1/2 (``scipy.stats.binomtest``).
- :func:`holm`: Holm's step-down adjustment of a family of p-values (controls the family-wise
  error rate at any dependence between the tests).
- :func:`hierarchical_bootstrap_ci`: an interval for a mean over training seeds *and* episodes:
  resample the seeds, then the episodes within each drawn seed. The width includes the spread
  between training runs, which an episode-only bootstrap leaves out.
- :func:`mcnemar_detectable_difference`: the smallest difference in rates that the exact test
  detects with the given power, for a number of paired episodes and a discordance rate. This is
  what a design can tell apart.

Pure functions over arrays (numpy and scipy; no torch).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

__all__ = ["discordant", "hierarchical_bootstrap_ci", "holm", "mcnemar_detectable_difference",
           "mcnemar_exact"]


def discordant(a: Sequence[bool] | np.ndarray, b: Sequence[bool] | np.ndarray
               ) -> tuple[int, int]:
    """``(a only, b only)``: how many pairs have the event in ``a`` but not ``b``, and in ``b``
    but not ``a`` (two bool arrays over the same episodes, in the same order)."""
    x, y = np.asarray(a), np.asarray(b)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"discordant: need two equal 1-D outcome arrays, got {x.shape} and "
                         f"{y.shape}")
    if x.dtype != bool or y.dtype != bool:
        raise ValueError(f"discordant: outcomes must be bool, got {x.dtype} and {y.dtype}")
    return int((x & ~y).sum()), int((~x & y).sum())


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value of the discordant counts (1.0 with none)."""
    for v in (a_only, b_only):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ValueError(f"mcnemar_exact: counts must be ints >= 0, got {a_only!r}, "
                             f"{b_only!r}")
    n = int(a_only) + int(b_only)
    if n == 0:
        return 1.0
    return float(stats.binomtest(int(a_only), n, 0.5, alternative="two-sided").pvalue)


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm-adjusted p-values, in the input order: the k-th smallest of m is multiplied by
    ``m - k + 1``, made non-decreasing along that order, and capped at 1. Reject a hypothesis
    when its adjusted p is at most the family's alpha."""
    p = np.asarray(pvalues, dtype=np.float64)
    if p.ndim != 1 or not np.all((p >= 0) & (p <= 1)):
        raise ValueError(f"holm: p-values must be a 1-D array in [0, 1], got {pvalues!r}")
    m = len(p)
    order = np.argsort(p, kind="stable")
    scaled = np.maximum.accumulate(p[order] * (m - np.arange(m)))
    out = np.empty(m)
    out[order] = np.minimum(scaled, 1.0)
    return out


def hierarchical_bootstrap_ci(
    values_by_seed: Sequence[Sequence[float] | np.ndarray], *, level: float = 0.95,
    n_boot: int = 2000, seed: int = 0,
) -> tuple[float, float, float]:
    """``(mean, low, high)``: the mean over training seeds of each seed's mean over its episodes,
    and its percentile interval at ``level``. Each resample draws the seeds with replacement,
    then each drawn seed's episodes with replacement (a generator seeded with ``seed``: the same
    numbers every time). With one training seed it is the episode bootstrap of that seed."""
    groups = [np.asarray(v, dtype=np.float64) for v in values_by_seed]
    if not groups or any(g.ndim != 1 or not len(g) or not np.isfinite(g).all()
                         for g in groups):
        raise ValueError("hierarchical_bootstrap_ci: need at least one seed, each a non-empty "
                         "1-D array of finite values")
    if not 0 < level < 1:
        raise ValueError(f"hierarchical_bootstrap_ci: level must be in (0, 1), got {level}")
    mean = float(np.mean([g.mean() for g in groups]))
    rng = np.random.default_rng(seed)
    k = len(groups)
    boots = np.empty(n_boot)
    for i in range(n_boot):
        drawn = rng.integers(0, k, size=k)
        boots[i] = np.mean([groups[j][rng.integers(0, len(groups[j]), len(groups[j]))].mean()
                            for j in drawn])
    a = (1 - level) / 2
    lo, hi = np.quantile(boots, [a, 1 - a])
    return mean, float(min(lo, mean)), float(max(hi, mean))


def mcnemar_detectable_difference(n_pairs: int, discordance: float, *, alpha: float = 0.05,
                                  power: float = 0.8) -> float:
    """The smallest difference in event rates between two planners on ``n_pairs`` paired
    episodes that the two-sided exact McNemar test at ``alpha`` finds with probability at least
    ``power``. ``discordance`` is the share of episodes where exactly one of them has the event.
    With D = discordance x n discordant pairs, of which a share q goes one way, the difference
    is (2q - 1) D / n. The answer is the least such difference over q in 1/200 steps. Returns
    ``nan`` when even q = 1 falls short (too few pairs or too little discordance)."""
    if n_pairs < 1 or not 0 < discordance <= 1 or not 0 < alpha < 1 or not 0 < power < 1:
        raise ValueError(f"mcnemar_detectable_difference: bad design n_pairs={n_pairs}, "
                         f"discordance={discordance}, alpha={alpha}, power={power}")
    d = max(1, round(discordance * n_pairs))
    # the counts k of one side that reject: p(k) <= alpha
    reject = np.array([mcnemar_exact(k, d - k) <= alpha for k in range(d + 1)])
    for q in np.arange(0.5, 1.0 + 1e-9, 0.005):
        if float(stats.binom.pmf(np.arange(d + 1), d, q)[reject].sum()) >= power:
            return float((2 * q - 1) * d / n_pairs)
    return math.nan
