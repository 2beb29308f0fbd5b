"""experiments.reporting.statistics: rliable's few-seed statistics, in numpy."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.reporting import statistics as st


def test_iqm_is_the_mean_of_the_middle_half():
    assert st.iqm(np.array([4.0, 1.0, 3.0, 2.0])) == 2.5  # drops 1 and 4
    assert st.iqm(np.arange(1, 9)) == 4.5  # 3, 4, 5, 6
    assert st.iqm(np.array([5.0, 1.0, 9.0])) == 5.0  # 3 seeds: all of them
    scipy_stats = pytest.importorskip("scipy.stats")
    x = np.random.default_rng(0).normal(size=37)
    assert st.iqm(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25))
    with pytest.raises(ValueError, match="no scores"):
        st.iqm(np.array([]))


def test_the_bootstrap_keeps_each_task_s_runs_and_is_reproducible():
    sizes = []

    def statistic(x):
        sizes.append(len(x))
        return float(x.mean())

    a, b = np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0])
    low, high = st.stratified_bootstrap_ci([a, b], statistic, resamples=200)
    assert set(sizes) == {5} and low <= np.concatenate([a, b]).mean() <= high
    assert (low, high) == st.stratified_bootstrap_ci([a, b], statistic, resamples=200)
    assert st.stratified_bootstrap_ci([np.full(4, 7.0)]) == (7.0, 7.0)


def test_probability_of_improvement_counts_pairs_and_halves_ties():
    assert st.probability_of_improvement([np.array([1.0, 2.0])], [np.array([5.0])]) == 1.0
    assert st.probability_of_improvement([np.array([3.0])], [np.array([3.0])]) == 0.5
    assert st.probability_of_improvement([np.array([1.0, 3.0])], [np.array([2.0])]) == 0.5
    # averaged over tasks, not pooled
    both = st.probability_of_improvement(
        [np.array([1.0]), np.array([9.0])], [np.array([2.0]), np.array([3.0])]
    )
    assert both == 0.5
    higher = st.probability_of_improvement(
        [np.array([5.0])], [np.array([1.0])], lower_is_better=False
    )
    assert higher == 1.0
    low, high = st.improvement_ci([np.array([1.0, 2.0, 4.0])], [np.array([3.0, 5.0, 6.0])])
    assert (
        0
        <= low
        <= st.probability_of_improvement([np.array([1.0, 2.0, 4.0])], [np.array([3.0, 5.0, 6.0])])
        <= high
        <= 1
    )


def test_normalised_scores_and_profiles():
    assert st.normalised_score(np.array([1134.0, 36.0]), 1134, 36).tolist() == [0.0, 1.0]
    profile = st.performance_profile(np.array([0.0, 0.5, 1.0]), np.array([-0.1, 0.25, 0.75, 1.0]))
    assert profile.tolist() == pytest.approx([1.0, 2 / 3, 1 / 3, 0.0])
