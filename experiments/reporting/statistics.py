"""Few-seed statistics in the manner of rliable (Agarwal et al., 2021, "Deep RL at the edge of
the statistical precipice"): interquartile means, stratified bootstrap confidence intervals,
the probability of improvement and performance profiles, in numpy.

Scores here are episode lengths (lower is better) or, across tasks, normalised scores
(:func:`normalised_score`: 0 for the paper's random policy, 1 for its optimal one; higher is
better). With 3 seeds a cell's interval is wide: it says how little 3 seeds pin down.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = [
    "improvement_ci",
    "iqm",
    "normalised_score",
    "performance_profile",
    "probability_of_improvement",
    "stratified_bootstrap_ci",
]

#: bootstrap resamples, and the seed that makes the intervals reproducible
RESAMPLES = 2000
SEED = 0


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean: the mean of the middle half of ``scores`` (all of them
    pooled), cutting ``floor(n / 4)`` from each end, as ``scipy.stats.trim_mean(x, 0.25)``."""
    x = np.sort(np.ravel(np.asarray(scores, dtype=np.float64)))
    if len(x) == 0:
        raise ValueError("the IQM of no scores")
    cut = len(x) // 4
    return float(x[cut : len(x) - cut].mean())


def stratified_bootstrap_ci(
    scores_by_task: Sequence[np.ndarray],
    statistic: Callable[[np.ndarray], float] = iqm,
    confidence: float = 0.95,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> tuple[float, float]:
    """Percentile interval of ``statistic`` over the runs of all tasks pooled, each resample
    drawing every task's runs with replacement from that task's own (so each task keeps its
    number of runs); one task: the plain bootstrap over its seeds."""
    rng = np.random.default_rng(seed)
    tasks = [np.asarray(s, dtype=np.float64).ravel() for s in scores_by_task]
    values = np.empty(resamples)
    for r in range(resamples):
        values[r] = statistic(np.concatenate([t[rng.integers(len(t), size=len(t))] for t in tasks]))
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def probability_of_improvement(
    better: Sequence[np.ndarray], other: Sequence[np.ndarray], lower_is_better: bool = True
) -> float:
    """P(a run of ``better`` beats a run of ``other`` on the same task), averaged over the
    tasks: the Mann-Whitney statistic over all pairs of runs, ties counting a half."""
    shares = []
    for x, y in zip(better, other, strict=True):
        x, y = np.asarray(x, dtype=np.float64)[:, None], np.asarray(y, dtype=np.float64)[None]
        wins = (x < y) if lower_is_better else (x > y)
        shares.append(float((wins + 0.5 * (x == y)).mean()))
    return float(np.mean(shares))


def improvement_ci(
    better: Sequence[np.ndarray],
    other: Sequence[np.ndarray],
    confidence: float = 0.95,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> tuple[float, float]:
    """Percentile interval of :func:`probability_of_improvement` (lengths), resampling the
    runs of both agents within each task."""
    rng = np.random.default_rng(seed)
    xs = [np.asarray(x, dtype=np.float64) for x in better]
    ys = [np.asarray(y, dtype=np.float64) for y in other]
    draw = lambda a: a[rng.integers(len(a), size=len(a))]  # noqa: E731
    values = [
        probability_of_improvement([draw(x) for x in xs], [draw(y) for y in ys])
        for _ in range(resamples)
    ]
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def normalised_score(length: np.ndarray, random: float, optimal: float) -> np.ndarray:
    """Episode lengths as scores: 0 at the random policy's mean length, 1 at the optimal."""
    return (random - np.asarray(length, dtype=np.float64)) / (random - optimal)


def performance_profile(scores: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """The share of runs whose (normalised) score exceeds each threshold."""
    x = np.ravel(np.asarray(scores, dtype=np.float64))
    return (x[None, :] > np.asarray(thresholds, dtype=np.float64)[:, None]).mean(axis=1)
