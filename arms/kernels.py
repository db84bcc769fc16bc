"""Compiled kernels for what a run takes from every sample beside the loop (:mod:`arms.metrics`).

The main thread hands each chunk to the metrics and the figures' envelopes while the loop's
worker thread runs the next one; on two cores (often two hyperthreads of one core) what the main
thread does per sample slows the loop.  A kernel here takes a chunk in one pass, without the
temporary arrays and the dozens of numpy calls the same statistics cost in numpy.  They are the
only implementation of these statistics: under ``NUMBA_DISABLE_JIT=1`` the same source runs as
plain Python.  The tests check them against numpy on the chunks of a run.
"""

from __future__ import annotations

import math

import numpy as np

from arms.core.jit import law
from arms.core.layout import columns

__all__ = ["envelope_chunk", "metrics_chunk", "bucket_extremes", "ACC", "BUCKET"]

# the running values of metrics_chunk, in its ``acc`` array
ACC = columns("MetricsAcc", "finite", "n_win", "max_ud", "max_u", "max_inv", "max_x", "has_last", "last_in_win")
BUCKET = columns("MetricsBucket", "e", "obs", "u", "applied", "ud")  # the maxima per bucket of metrics_chunk
_MAXIMA = (ACC.max_ud, ACC.max_u, ACC.max_inv, ACC.max_x)


@law(inline="always")
def _lower(cur, val):
    """np.minimum's rule: NaN wins."""
    if cur != cur:
        return cur
    return val if (val < cur or val != val) else cur


@law(inline="always")
def _upper(cur, val):
    """np.maximum's rule: NaN wins."""
    if cur != cur:
        return cur
    return val if (val > cur or val != val) else cur


@law(nogil=True)
def envelope_chunk(k0, b0, edges, y, y0, u, v, x, est, n_obs, lo, hi, lo1, hi1):
    """The min and max per bucket of the rows of one chunk (sample k0 on, bucket b0 first), in place.

    Per agent (``lo``/``hi`` (4 + n_obs, B, N)): y, e = y − y0, u, v, and x_k − est_k for
    k < n_obs; over agents (``lo1``/``hi1`` (2, B)): y0 and the RMS of e over agents.
    """
    rows, N = y.shape
    b = b0
    for j in range(rows):
        k = k0 + j
        while edges[b + 1] <= k:
            b += 1
        r = y0[j]
        s2 = 0.0
        for i in range(N):
            yi = y[j, i]
            e = yi - r
            s2 += e * e
            lo[0, b, i] = _lower(lo[0, b, i], yi)
            hi[0, b, i] = _upper(hi[0, b, i], yi)
            lo[1, b, i] = _lower(lo[1, b, i], e)
            hi[1, b, i] = _upper(hi[1, b, i], e)
            lo[2, b, i] = _lower(lo[2, b, i], u[j, i])
            hi[2, b, i] = _upper(hi[2, b, i], u[j, i])
            lo[3, b, i] = _lower(lo[3, b, i], v[j, i])
            hi[3, b, i] = _upper(hi[3, b, i], v[j, i])
            for c in range(n_obs):
                d = x[j, i, c] - est[j, i, c]
                lo[4 + c, b, i] = _lower(lo[4 + c, b, i], d)
                hi[4 + c, b, i] = _upper(hi[4 + c, b, i], d)
        rms = math.sqrt(s2 / N)
        lo1[0, b] = _lower(lo1[0, b], r)
        hi1[0, b] = _upper(hi1[0, b], r)
        lo1[1, b] = _lower(lo1[1, b], rms)
        hi1[1, b] = _upper(hi1[1, b], rms)
    return b


@law(nogil=True)
def bucket_extremes(k0, b0, edges, a, lo, hi):
    """The min and max per bucket of the rows of ``a`` (rows, C) from sample k0 (bucket b0 first),
    into ``lo``/``hi`` (B, C) in place; returns the last bucket touched."""
    rows, C = a.shape
    b = b0
    for j in range(rows):
        while edges[b + 1] <= k0 + j:
            b += 1
        for c in range(C):
            lo[b, c] = _lower(lo[b, c], a[j, c])
            hi[b, c] = _upper(hi[b, c], a[j, c])
    return b


@law(inline="always")
def _finite2(a):
    for j in range(a.shape[0]):
        for i in range(a.shape[1]):
            if not math.isfinite(a[j, i]):
                return False
    return True


@law(nogil=True)
def metrics_chunk(
    time,
    y,
    y0,
    x,
    ud,
    u,
    v,
    theta,
    applied,
    est,
    n_est,
    t0,
    t1,
    acc,
    sq_tot,
    sq_win,
    tv,
    last_ud,
    k0,
    edges,
    sq_b,
    n_b,
    max_b,
    max_agent,
    ud2_tot,
    tv_win,
    tv_b,
    tv_first_b,
):
    """One chunk into the running metrics of :class:`arms.metrics.MetricsAccumulator`, in place.

    ``acc`` holds the running values (columns :data:`ACC`); each maximum is taken over the chunk first
    and kept only if larger (a NaN in
    the chunk leaves it as it was, as Python's ``max(old, nan)`` does; ``finite`` records it); the
    sums over the chunk's rows are added once per chunk, in row order (as numpy's axis-0 sums).

    Per bucket of samples (``edges``: the first sample of each, then the run's end; this chunk starts at
    sample ``k0``): the sums of squared errors per agent ``sq_b`` (B, N), the samples ``n_b`` (B,) and the
    maxima per agent ``max_b`` (B, N, 5) of |e|, |x − x̂|, |u|, |applied| and |u_d| (columns :data:`BUCKET`),
    from which a run that stops early takes its settled window over what ran.  ``max_agent`` (N, 5): the
    same maxima per agent over the settled window ``[t0, t1]`` (|u_d| over the whole run): the settled
    window's maxima are these (a NaN value is passed over, one by one).  The effort: ``ud2_tot`` (N) the
    sum of u_d² over the run; the total variation Σ|u_d(k) − u_d(k−1)| per agent over the pairs of
    samples both in the settled window, ``tv_win`` (N), and per bucket of the later sample, ``tv_b``
    (B, N), with the pair that enters each bucket (its first sample and the one before) in
    ``tv_first_b`` (B, N), so that a window from a bucket's start leaves it out.
    """
    rows, N = y.shape
    n = x.shape[2]
    finite = acc[ACC.finite] == 1.0
    if finite:
        for j in range(rows):
            if not (math.isfinite(time[j]) and math.isfinite(y0[j])):
                finite = False
                break
        if finite:
            finite = _finite2(y) and _finite2(ud) and _finite2(u) and _finite2(v) and _finite2(theta)
            finite = finite and _finite2(applied)
        if finite:
            for j in range(rows):
                for i in range(N):
                    for c in range(n):
                        if not math.isfinite(x[j, i, c]):
                            finite = False
                        if c < n_est and not math.isfinite(est[j, i, c]):
                            finite = False
    acc[ACC.finite] = 1.0 if finite else 0.0
    m_ud = m_u = m_inv = m_x = -math.inf
    any_win = False
    n_win = 0
    part_tot = np.zeros(N)
    part_win = np.zeros(N)
    part_tv = np.zeros(N)
    part_ud2 = np.zeros(N)
    prev_in = acc[ACC.last_in_win] == 1.0 and acc[ACC.has_last] == 1.0
    b = 0
    while edges[b + 1] <= k0 and b + 2 < edges.size:
        b += 1
    for j in range(rows):
        while edges[b + 1] <= k0 + j and b + 2 < edges.size:
            b += 1
        n_b[b] += 1.0
        w = time[j] >= t0 and time[j] <= t1
        if w:
            any_win = True
            n_win += 1
        r = y0[j]
        for i in range(N):
            e = y[j, i] - r
            part_tot[i] += e * e
            sq_b[b, i] += e * e
            a_e, a_app = abs(e), abs(applied[j, i])
            a_ud, a_u = abs(ud[j, i]), abs(u[j, i])
            d_obs = 0.0
            for c in range(n_est):
                d_obs = max(d_obs, abs(x[j, i, c] - est[j, i, c]))
            if a_e > max_b[b, i, BUCKET.e]:
                max_b[b, i, BUCKET.e] = a_e
            if a_u > max_b[b, i, BUCKET.u]:
                max_b[b, i, BUCKET.u] = a_u
            if a_app > max_b[b, i, BUCKET.applied]:
                max_b[b, i, BUCKET.applied] = a_app
            if d_obs > max_b[b, i, BUCKET.obs]:
                max_b[b, i, BUCKET.obs] = d_obs
            if a_ud > max_b[b, i, BUCKET.ud]:
                max_b[b, i, BUCKET.ud] = a_ud
            m_ud = _upper(m_ud, a_ud)
            m_u = _upper(m_u, a_u)
            m_inv = _upper(m_inv, abs(u[j, i] - ud[j, i]))
            for c in range(n):
                m_x = _upper(m_x, abs(x[j, i, c]))
            if w:
                if a_e > max_agent[i, BUCKET.e]:
                    max_agent[i, BUCKET.e] = a_e
                if a_u > max_agent[i, BUCKET.u]:
                    max_agent[i, BUCKET.u] = a_u
                if a_app > max_agent[i, BUCKET.applied]:
                    max_agent[i, BUCKET.applied] = a_app
                if d_obs > max_agent[i, BUCKET.obs]:
                    max_agent[i, BUCKET.obs] = d_obs
            if a_ud > max_agent[i, BUCKET.ud]:
                max_agent[i, BUCKET.ud] = a_ud
            if w:
                part_win[i] += e * e
            part_ud2[i] += ud[j, i] * ud[j, i]
            if j > 0 or acc[ACC.has_last] == 1.0:
                d_ud = abs(ud[j, i] - (ud[j - 1, i] if j > 0 else last_ud[i]))
                if j > 0:
                    part_tv[i] += d_ud
                tv_b[b, i] += d_ud
                if k0 + j == edges[b]:
                    tv_first_b[b, i] = d_ud
                if w and prev_in:
                    tv_win[i] += d_ud
        prev_in = w
    for i in range(N):
        ud2_tot[i] += part_ud2[i]
        sq_tot[i] += part_tot[i]
        if acc[ACC.has_last] == 1.0:
            tv[i] += abs(ud[0, i] - last_ud[i])
        tv[i] += part_tv[i]
        last_ud[i] = ud[rows - 1, i]
    acc[ACC.has_last] = 1.0
    acc[ACC.last_in_win] = 1.0 if prev_in else 0.0
    if any_win:
        for i in range(N):
            sq_win[i] += part_win[i]
        acc[ACC.n_win] += n_win
    chunk_max = (m_ud, m_u, m_inv, m_x)
    for k in range(len(_MAXIMA)):
        if chunk_max[k] > acc[_MAXIMA[k]]:
            acc[_MAXIMA[k]] = chunk_max[k]
