"""Summary statistics with confidence intervals, shared by ``wmrf eval`` and ``wmrf bench``.

Every CI is a percentile bootstrap from :func:`scipy.stats.bootstrap` (``method="percentile"``),
seeded, so a CI moves only with the seed or the data.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np


def settling_time(t: np.ndarray, err: np.ndarray, bound: float) -> float | None:
    """The first sample time ``t_k`` from which ``|err| <= bound`` holds to the end of the record.

    The bound holds on every component of ``err`` (K,) or (K, m); ``None`` if the last sample is
    out.

    ``wmrf paper`` reports the ``None``; ``wmrf bench`` counts it as the episode length.
    """
    e = np.abs(np.asarray(err, dtype=float))
    bad = e > bound if e.ndim == 1 else np.any(e > bound, axis=-1)
    if not bad.any():
        return float(t[0])
    last = int(np.flatnonzero(bad)[-1])
    return None if last + 1 >= len(t) else float(t[last + 1])


def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray | float:
    """Interquartile mean: mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``)."""
    from scipy.stats import trim_mean

    return trim_mean(np.asarray(x, dtype=float), 0.25, axis=axis)


def _rng_kwarg() -> str:
    """``scipy.stats.bootstrap``'s seed keyword: ``rng`` (scipy >= 1.15), else ``random_state``."""
    import inspect

    from scipy.stats import bootstrap

    return "rng" if "rng" in inspect.signature(bootstrap).parameters else "random_state"


def stratified_bootstrap_ci(
    groups: Sequence[np.ndarray],
    stat: Callable[[np.ndarray], np.ndarray | float],
    n_boot: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> tuple[float, float]:
    """Percentile-bootstrap CI (95 % by default) of ``stat`` over the pooled groups, stratified.

        Each replicate resamples every group (stratum, e.g. a scenario's seeds) with replacement
        within itself, keeping its size, then pools the strata and applies ``stat``. This is
        ``scipy.stats.bootstrap(groups, ..., paired=False, vectorized=True,
        method="percentile")``: scipy resamples each sample independently, which is exactly the
        stratified resampling, with a statistic that pools its samples. ``stat`` maps an
        ``(m, N)`` array of pooled resamples (``N`` = all observations) to ``(m,)``.

        A stratum without spread (one observation, or all equal) is the same in every replicate:
        it joins the pool as a constant instead of a resampled sample (scipy needs two or more
        observations per sample). If no stratum has spread, the statistic is fixed and the CI is
        ``(stat, stat)``. Empty groups are dropped; none left, or a non-finite value (drop those
    first, as :func:`aggregate` does), gives ``(nan, nan)``. ``seed``
        seeds a ``numpy.random.Generator``: the same inputs give the same CI.
    """
    from scipy.stats import bootstrap

    groups = [np.asarray(g, dtype=float).ravel() for g in groups]
    groups = [g for g in groups if g.size]
    if not groups or not all(np.isfinite(g).all() for g in groups):
        return (float("nan"), float("nan"))
    varied = [g for g in groups if np.ptp(g) > 0]
    fixed = np.concatenate([g for g in groups if not np.ptp(g) > 0] or [np.zeros(0)])

    def pooled(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        lead = samples[0].shape[:-1] if samples else ()
        parts = [np.moveaxis(a, axis, -1) for a in samples]
        parts.append(np.broadcast_to(fixed, lead + fixed.shape))
        a = np.concatenate(parts, axis=-1)
        return np.asarray(stat(a.reshape(-1, a.shape[-1]))).reshape(lead)

    if not varied:
        v = float(pooled())
        return (v, v)
    res = bootstrap(
        varied,
        pooled,
        n_resamples=int(n_boot),
        vectorized=True,
        paired=False,
        confidence_level=confidence,
        method="percentile",
        **{_rng_kwarg(): np.random.default_rng(seed)},
    )
    lo, hi = res.confidence_interval
    return float(lo), float(hi)


def bootstrap_ci(
    x: np.ndarray,
    n_boot: int = 10_000,
    seed: int = 0,
    stat: Callable[[np.ndarray], np.ndarray | float] | None = None,
    confidence: float = 0.95,
) -> tuple[float, float]:
    """Percentile-bootstrap CI (95 % by default) of the mean (or ``stat``) of one sample.

    ``scipy.stats.bootstrap(method="percentile")`` via :func:`stratified_bootstrap_ci` with
    one stratum: ``stat`` maps ``(m, n)`` resamples to ``(m,)`` (default: the row means).
    For paired data, pass the paired differences. Constant data (n = 1 included) gives
    ``(x, x)``; empty data ``(nan, nan)``.
    """
    if stat is None:
        stat = lambda a: a.mean(axis=-1)
    return stratified_bootstrap_ci([x], stat, n_boot, seed, confidence)


def axis_scale(values: np.ndarray, span: float = 20.0) -> str:
    """``"log"`` where the positive finite ``values`` span more than ``span``x, else ``"linear"``.

    A linear axis from zero shows differences of a few per cent as they are; a log axis only
    where one axis must hold values orders of magnitude apart.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0 or v.max() <= span * v.min():
        return "linear"
    return "log"
