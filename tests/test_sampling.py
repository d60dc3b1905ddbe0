import numba
import numpy as np
import pytest
from scipy import stats

from robotherd.sampling import _binomial_inversion, binomial


@pytest.mark.parametrize("n,p", [(40, 0.1), (7, 0.111), (400, 0.1), (100000, 0.111), (50, 0.8), (3000, 0.7)])
def test_fast_binomial_has_the_binomial_distribution(n, p):
    @numba.njit
    def draw(k, n, p, log_q, rng):
        out = np.empty(k, np.int64)
        for i in range(k):
            out[i] = binomial(n, p, log_q, rng)
        return out

    rng = np.random.default_rng(11)
    x = draw(200_000, n, p, np.log1p(-p), rng)
    assert x.min() >= 0 and x.max() <= n
    lo, hi = stats.binom.ppf([1e-4, 1 - 1e-4], n, p).astype(int)
    edges = np.arange(lo, hi + 2)
    observed, _ = np.histogram(np.clip(x, lo, hi), bins=edges)
    expected = np.diff(stats.binom.cdf(edges - 1, n, p))
    expected[0] += stats.binom.cdf(lo - 1, n, p)
    expected[-1] += stats.binom.sf(hi, n, p)
    keep = expected * len(x) >= 5
    chi2 = (((observed - expected * len(x)) ** 2) / (expected * len(x)))[keep].sum()
    assert stats.chi2.sf(chi2, keep.sum() - 1) > 1e-4


def test_inversion_matches_numpy_stream():
    # For small means the sampler is numpy's inversion: same uniforms, same draws.
    @numba.njit
    def ours(rng):
        return _binomial_inversion(30, 0.1, np.log1p(-0.1), rng)

    @numba.njit
    def theirs(rng):
        return rng.binomial(30, 0.1)

    a, b = np.random.default_rng(5), np.random.default_rng(5)
    assert [ours(a) for _ in range(200)] == [theirs(b) for _ in range(200)]
