"""Exact binomial draws for compiled (numba) kernels, from a ``numpy.random.Generator``.

numba's ``Generator.binomial`` is exact but costs about 60 ns a call in a loop, which is most of a count-core step:
it redoes its set-up on every call. This sampler draws the same distribution at about half the cost:

* ``n min(p, 1 - p) < 10``: inversion of the CDF from 0 (numpy's own method for small means; with the same
  uniforms it gives the same draws as ``rng.binomial``), about ``n p + 1`` steps;
* otherwise Hormann's BTRS (transformed rejection with squeeze, 1993): two uniforms per try, about 1.2 tries,
  logarithms only outside the squeeze, so the cost does not grow with ``n``.

Tests compare it with the exact pmf (chi-square) and with numpy's stream.
"""

import numba
import numpy as np

__all__ = ["binomial"]


_STIRLING_TAIL = np.array([0.0810614667953272, 0.0413406959554092, 0.0276779256849983, 0.02079067210376509,
                           0.0166446911898211, 0.0138761288230707, 0.0118967099458917, 0.0104112652619720,
                           0.00925546218271273, 0.00833056343336287])


@numba.njit(cache=True)
def _stirling_tail(k):
    """``log(k!) - [(k + 1/2) log(k + 1) - (k + 1) + log(2 pi)/2]``: table below 10, series above."""
    if k <= 9:
        return _STIRLING_TAIL[np.int64(k)]
    kp1sq = (k + 1.0) * (k + 1.0)
    return (1.0 / 12 - (1.0 / 360 - 1.0 / 1260 / kp1sq) / kp1sq) / (k + 1.0)


@numba.njit(cache=True)
def _binomial_btrs(n, p, rng):
    """Bin(n, p) for ``p <= 1/2`` and ``n p >= 10`` by Hormann's transformed rejection with squeeze (BTRS, 1993):
    an exact rejection sampler, two uniforms per try, about 1.2 tries, logarithms only outside the squeeze."""
    q = 1.0 - p
    spq = np.sqrt(n * p * q)
    b = 1.15 + 2.53 * spq
    a = -0.0873 + 0.0248 * b + 0.01 * p
    c = n * p + 0.5
    v_r = 0.92 - 4.2 / b
    r = p / q
    alpha = (2.83 + 5.1 / b) * spq
    m = np.floor((n + 1) * p)
    while True:
        u = rng.random() - 0.5
        v = rng.random()
        us = 0.5 - abs(u)
        k = np.floor((2.0 * a / us + b) * u + c)
        if us >= 0.07 and v <= v_r:
            return np.int64(k)
        if k < 0 or k > n:
            continue
        v = np.log(v * alpha / (a / (us * us) + b))
        bound = ((m + 0.5) * np.log((m + 1) / (r * (n - m + 1))) + (n + 1) * np.log((n - m + 1) / (n - k + 1))
                 + (k + 0.5) * np.log(r * (n - k + 1) / (k + 1)) + _stirling_tail(m) + _stirling_tail(n - m)
                 - _stirling_tail(k) - _stirling_tail(n - k))
        if v <= bound:
            return np.int64(k)


@numba.njit(cache=True)
def _binomial_inversion(n, p, log_q, rng):
    """Bin(n, p) by inversion of the CDF from 0 (one uniform; about ``n p + 1`` steps), ``log_q = log(1 - p)``."""
    r = p / (1.0 - p)
    q_n = np.exp(n * log_q)
    while True:
        px = q_n
        u = rng.random()
        x = 0
        while u > px:
            u -= px
            x += 1
            if x > n:  # rounding left u above the total mass: draw again
                break
            px = px * ((n - x + 1) * r) / x
        if x <= n:
            return x


@numba.njit(cache=True)
def binomial(n, p, log_q, rng):
    """An exact Bin(n, p) draw: inversion when ``n min(p, 1-p) < 10``, else BTRS (mirrored for ``p > 1/2``).

    ``log_q = log(1 - p)``, precomputed by the caller: computing it here would double the cost of a small draw.
    """
    if n == 0 or p <= 0.0:
        return 0
    if p >= 1.0:
        return n
    if p <= 0.5:
        if n * p < 10.0:
            return _binomial_inversion(n, p, log_q, rng)
        return _binomial_btrs(n, p, rng)
    if n * (1.0 - p) < 10.0:
        return n - _binomial_inversion(n, 1.0 - p, np.log(p), rng)
    return n - _binomial_btrs(n, 1.0 - p, rng)
