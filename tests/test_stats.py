"""Known answers for the comparison statistics (pad_sim.stats) and the benchmark's bootstrap
level (issue 30 item 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pad_sim.bench.metrics import bootstrap_ci
from pad_sim.stats import (
    discordant,
    hierarchical_bootstrap_ci,
    holm,
    mcnemar_detectable_difference,
    mcnemar_exact,
    paired_bootstrap_means,
    spearman_permutation_test,
)


def test_mcnemar_exact_known_values():
    # 4 against 0 discordant episodes: 2 * 0.5**4 (the closed-loop claim issue 30 quotes)
    assert mcnemar_exact(4, 0) == pytest.approx(0.125)
    assert mcnemar_exact(0, 4) == pytest.approx(0.125)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    # 10 against 2: 2 * P(X <= 2 | n=12, 1/2) = 2 * (1 + 12 + 66) / 4096
    assert mcnemar_exact(10, 2) == pytest.approx(2 * 79 / 4096)
    with pytest.raises(ValueError, match="ints >= 0"):
        mcnemar_exact(-1, 2)
    with pytest.raises(ValueError, match="ints >= 0"):
        mcnemar_exact(1.5, 2)


def test_discordant_counts_pairs_episode_by_episode():
    a = np.array([1, 1, 0, 0, 1, 0], dtype=bool)
    b = np.array([1, 0, 1, 0, 0, 0], dtype=bool)
    assert discordant(a, b) == (2, 1)
    with pytest.raises(ValueError, match="equal 1-D"):
        discordant(a, b[:3])
    with pytest.raises(ValueError, match="bool"):
        discordant(a.astype(int), b)


def test_holm_known_example():
    # sorted 0.005, 0.01, 0.03, 0.04 -> x4, x3, x2, x1 = 0.02, 0.03, 0.06, 0.04 -> monotone
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(holm([0.5, 0.9]), [1.0, 1.0])
    assert holm([]).shape == (0,)
    with pytest.raises(ValueError, match="holm"):
        holm([0.1, 1.5])


def test_the_benchmark_bootstrap_covers_at_its_stated_level():
    """Pins bootstrap_ci's default level: the 95% interval of a mean covers the true mean in
    about 95% of 300 samples of 60 (a 50%, 90% or 99% interval falls outside the band)."""
    rng = np.random.default_rng(1)
    hits = [lo <= 0.3 <= hi for lo, hi in
            (bootstrap_ci(rng.random(60) < 0.3, n_boot=400, seed=i)[1:] for i in range(300))]
    assert 0.935 <= np.mean(hits) <= 0.985, np.mean(hits)  # 90%: 0.923, 99%: 0.990


def test_hierarchical_bootstrap_includes_the_spread_between_seeds():
    rng = np.random.default_rng(2)
    # three training seeds whose own means differ (0.1, 0.3, 0.5), 40 episodes each
    groups = [rng.normal(m, 0.05, 40) for m in (0.1, 0.3, 0.5)]
    mean, lo, hi = hierarchical_bootstrap_ci(groups, n_boot=1000)
    assert mean == pytest.approx(np.mean([g.mean() for g in groups]))
    _, elo, ehi = bootstrap_ci(np.concatenate(groups), n_boot=1000)
    assert hi - lo > 3 * (ehi - elo)  # the episodes alone hide the seeds' spread
    # one seed: the episode bootstrap of that seed (same width within resampling noise)
    _, lo1, hi1 = hierarchical_bootstrap_ci(groups[:1], n_boot=2000)
    _, lo2, hi2 = bootstrap_ci(groups[0], n_boot=2000)
    assert hi1 - lo1 == pytest.approx(hi2 - lo2, rel=0.15)
    assert hierarchical_bootstrap_ci(groups, n_boot=200) == hierarchical_bootstrap_ci(
        groups, n_boot=200)
    with pytest.raises(ValueError, match="non-empty"):
        hierarchical_bootstrap_ci([[0.1], []])


def test_detectable_difference_matches_a_simulation():
    n, disc = 100, 0.2
    diff = mcnemar_detectable_difference(n, disc)
    assert 0.0 < diff < disc
    # simulate the design at that difference: D = 20 discordant pairs, q from the difference
    d = 20
    q = (diff * n / d + 1) / 2
    rng = np.random.default_rng(3)
    k = rng.binomial(d, q, size=4000)
    simulated = np.mean([mcnemar_exact(int(x), d - int(x)) <= 0.05 for x in k])
    assert simulated >= 0.8 - 0.02
    # more pairs detect smaller differences; a tiny design detects nothing
    assert mcnemar_detectable_difference(400, disc) < diff
    assert math.isnan(mcnemar_detectable_difference(10, 0.2))


def test_paired_bootstrap_means_known_answers():
    # constant differences: every resample is that constant
    est, boots = paired_bootstrap_means([np.full(20, 0.05)] * 3, n_boot=200)
    assert est == pytest.approx(0.05) and np.allclose(boots, 0.05)
    # the estimate is the weighted mean over every episode of every pair (frames as weights)
    est, _ = paired_bootstrap_means([[1.0, 3.0], [0.0]], [[1.0, 3.0], [4.0]], n_boot=10)
    assert est == pytest.approx((1 * 1 + 3 * 3 + 0 * 4) / 8)
    # deterministic for a seed, different for another
    a = paired_bootstrap_means([[0.0, 1.0, 2.0]] * 2, n_boot=50, seed=1)[1]
    assert np.array_equal(a, paired_bootstrap_means([[0.0, 1.0, 2.0]] * 2, n_boot=50, seed=1)[1])
    assert not np.array_equal(a, paired_bootstrap_means([[0.0, 1.0, 2.0]] * 2, n_boot=50,
                                                        seed=2)[1])
    with pytest.raises(ValueError, match="seed pair"):
        paired_bootstrap_means([[0.0, np.nan]])
    with pytest.raises(ValueError, match="seed pair"):
        paired_bootstrap_means([[0.0, 1.0]], [[1.0]])


def test_paired_bootstrap_covers_a_mean_shared_by_seeds_and_episodes():
    """Data with a spread between training seeds and between episodes, around a known mean:
    the 95% interval covers it in about 95% of 300 simulated studies (binomial 3-sigma band),
    a 50% interval in about half."""
    rng = np.random.default_rng(0)
    hits95 = hits50 = 0
    runs = 300
    for _ in range(runs):
        seeds = rng.normal(0.0, 0.05, 8)  # the seed effect, 8 seed pairs
        d = [s + rng.normal(0.0, 0.3, 40) for s in seeds]
        _, boots = paired_bootstrap_means(d, n_boot=400, seed=int(rng.integers(1 << 30)))
        lo, hi = np.quantile(boots, [0.025, 0.975])
        hits95 += lo <= 0.0 <= hi
        lo, hi = np.quantile(boots, [0.25, 0.75])
        hits50 += lo <= 0.0 <= hi
    band = 3 * math.sqrt(0.95 * 0.05 / runs)
    # the percentile bootstrap over 8 clusters runs a little narrow: allow it one band lower
    assert 0.95 - 2 * band <= hits95 / runs <= 0.95 + band
    assert abs(hits50 / runs - 0.5) <= 3 * math.sqrt(0.25 / runs) + 0.05


def test_spearman_permutation_test_exact():
    same = list(range(8))
    rho, p = spearman_permutation_test(same, same)
    assert rho == pytest.approx(1.0) and p == pytest.approx(1 / math.factorial(8))
    rho, p = spearman_permutation_test(same, same[::-1])
    assert rho == pytest.approx(-1.0) and p == 1.0
    # three items: rho of (0, 1, 2) vs (0, 2, 1) is 0.5; orderings with rho >= 0.5: the identity
    # and the two adjacent swaps, 3 of 6
    rho, p = spearman_permutation_test([1.0, 2.0, 3.0], [1.0, 3.0, 2.0])
    assert rho == pytest.approx(0.5) and p == pytest.approx(3 / 6)
    # ties take average ranks, as scipy's spearmanr
    from scipy import stats as st
    x, y = [0.1, 0.2, 0.2, 0.5, 0.9], [3.0, 1.0, 2.0, 2.0, 7.0]
    assert spearman_permutation_test(x, y)[0] == pytest.approx(st.spearmanr(x, y).statistic)
    with pytest.raises(ValueError, match="3 - 9"):
        spearman_permutation_test([1, 2], [1, 2])
    with pytest.raises(ValueError, match="tied"):
        spearman_permutation_test([1, 1, 1], [1, 2, 3])
