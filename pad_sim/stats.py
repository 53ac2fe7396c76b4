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
- :func:`paired_bootstrap_means`: the resampled means of paired differences over seed pairs and
  episodes (each episode weighted, e.g. by its frames), for non-inferiority tests and intervals.
- :func:`spearman_permutation_test`: Spearman's rho of two rankings and its exact one-sided
  permutation p-value (every permutation, for up to 9 items).

Pure functions over arrays (numpy and scipy; no torch).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

__all__ = ["discordant", "hierarchical_bootstrap_ci", "holm", "mcnemar_detectable_difference",
           "mcnemar_exact", "paired_bootstrap_means", "spearman_permutation_test"]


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


def paired_bootstrap_means(
    diffs_by_pair: Sequence[Sequence[float] | np.ndarray],
    weights_by_pair: Sequence[Sequence[float] | np.ndarray] | None = None, *,
    n_boot: int = 10_000, seed: int = 0,
) -> tuple[float, np.ndarray]:
    """``(estimate, resampled estimates (n_boot,))`` of the weighted mean of paired differences
    pooled over seed pairs: ``diffs_by_pair[k]`` holds one difference per episode of seed pair
    ``k`` (planner A's seed k minus planner B's seed k, episode by episode), ``weights_by_pair``
    its weights (an episode's frames, so the estimate is the mean over frames; default 1). Each
    resample draws the seed pairs with replacement, then each drawn pair's episodes with
    replacement (keeping an episode's weight and pairing), and pools what it drew. A generator
    seeded with ``seed``: the same numbers every time."""
    diffs = [np.asarray(d, dtype=np.float64) for d in diffs_by_pair]
    weights = ([np.ones_like(d) for d in diffs] if weights_by_pair is None
               else [np.asarray(w, dtype=np.float64) for w in weights_by_pair])
    if not diffs or len(weights) != len(diffs) or any(
            d.ndim != 1 or not len(d) or d.shape != w.shape or not np.isfinite(d).all()
            or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0
            for d, w in zip(diffs, weights, strict=True)):
        raise ValueError("paired_bootstrap_means: need at least one seed pair, each a non-empty "
                         "1-D array of finite differences with as many finite weights >= 0 "
                         "(not all 0)")
    if n_boot < 1:
        raise ValueError(f"paired_bootstrap_means: n_boot must be >= 1, got {n_boot}")
    estimate = float(sum((d * w).sum() for d, w in zip(diffs, weights, strict=True))
                     / sum(w.sum() for w in weights))
    rng = np.random.default_rng(seed)
    k = len(diffs)
    pairs = rng.integers(0, k, size=(n_boot, k))
    num = np.zeros(n_boot)
    den = np.zeros(n_boot)
    for j in range(k):  # every draw of pair j resamples its episodes afresh
        d, w = diffs[j], weights[j]
        times = (pairs == j).sum(1)  # how often each resample drew pair j
        for r in range(1, int(times.max(initial=0)) + 1):
            rows = np.nonzero(times >= r)[0]
            idx = rng.integers(0, len(d), size=(len(rows), len(d)))
            num[rows] += (d[idx] * w[idx]).sum(1)
            den[rows] += w[idx].sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        boots = np.where(den > 0, num / np.where(den > 0, den, 1.0), estimate)
    return estimate, boots


def spearman_permutation_test(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray
                              ) -> tuple[float, float]:
    """``(rho, p)``: Spearman's rank correlation of ``x`` and ``y`` (average ranks for ties) and
    the exact one-sided p-value for agreement: the share of all ``n!`` orderings of ``y``'s ranks
    whose rho is at least the observed one (the observed ordering counts, so p >= 1 / n!).
    For 3 - 9 items."""
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.ndim != 1 or a.shape != b.shape or not 3 <= len(a) <= 9 or not (
            np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError(f"spearman_permutation_test: need two equal 1-D arrays of 3 - 9 finite "
                         f"values, got {a.shape} and {b.shape}")
    ra, rb = stats.rankdata(a), stats.rankdata(b)
    if ra.std() == 0 or rb.std() == 0:
        raise ValueError("spearman_permutation_test: a ranking with every value tied has no rho")

    def rho(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
        c1, c2 = r1 - r1.mean(), r2 - r2.mean(-1, keepdims=True)
        return (c2 @ c1) / np.sqrt((c1 @ c1) * (c2 * c2).sum(-1))

    from itertools import permutations
    perms = rb[np.array(list(permutations(range(len(rb)))))]
    observed = float(rho(ra, rb[None])[0])
    every = rho(ra, perms)
    return observed, float(np.mean(every >= observed - 1e-12))
