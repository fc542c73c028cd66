"""The score-against-outcome statistics (planning/prediction.py) on synthetic
data whose answers are known in closed form."""

import numpy as np
import pytest
import scipy.stats

from jaxgrasp.planning import prediction


def test_auroc_of_separated_reversed_and_uninformative_scores():
    success = np.array([1, 1, 1, 0, 0, 0], bool)
    assert prediction.auroc([6, 5, 4, 3, 2, 1], success) == 1.0
    assert prediction.auroc([1, 2, 3, 4, 5, 6], success) == 0.0
    assert prediction.auroc([1, 1, 1, 1, 1, 1], success) == 0.5  # ties count one half
    # One swapped pair of the 9: 8 / 9.
    assert prediction.auroc([6, 5, 3, 4, 2, 1], success) == pytest.approx(8 / 9)
    assert np.isnan(prediction.auroc([1, 2], [True, True]))


def test_auroc_of_two_gaussians_is_the_binormal_closed_form():
    """Scores N(d, 1) for successes and N(0, 1) for failures: AUROC =
    Phi(d / sqrt(2)); the bootstrap interval covers it."""
    rng = np.random.default_rng(0)
    d = 1.0
    n = 4000
    success = rng.random(n) < 0.4
    score = rng.normal(size=n) + d * success
    want = scipy.stats.norm.cdf(d / np.sqrt(2))
    got = prediction.auroc(score, success)
    assert got == pytest.approx(want, abs=0.02)
    low, high = prediction.bootstrap_interval(prediction.auroc, score, success, resamples=200)
    assert low < want < high and high - low < 0.06


def test_spearman_calibration_and_report():
    rng = np.random.default_rng(1)
    score = rng.random(500)
    rate = np.clip(score + rng.normal(0, 0.05, 500), 0, 1)  # monotone up to noise
    assert prediction.spearman(score, rate) > 0.9
    bins = prediction.calibration(score, rate)
    assert len(bins) == 10 and sum(b["count"] for b in bins) == 500
    rates = [b["success_rate"] for b in bins]
    assert rates == sorted(rates)  # a calibrated, monotone score
    out = prediction.report(score, rate, resamples=100)
    assert out["auroc"] > 0.95 and out["auroc_interval"][0] <= out["auroc"] <= out["auroc_interval"][1]
    # Per-trial successes: 10 trials per candidate at the candidate's rate.
    trials = rng.random((500, 10)) < rate[:, None]
    per_trial = prediction.report(score, trials.mean(axis=1), trials, resamples=50)
    assert 0.5 < per_trial["auroc"] < out["auroc"]  # trials are noisier than rates


def test_weighted_auroc_equals_repeated_items():
    """Integer weights count each item that many times (ties included)."""
    rng = np.random.default_rng(4)
    score = rng.integers(0, 6, 80).astype(float)
    success = rng.random(80) < 0.4
    weights = rng.integers(0, 4, 80)
    want = prediction.auroc(np.repeat(score, weights), np.repeat(success, weights))
    assert prediction.auroc(score, success, weights) == pytest.approx(want, abs=1e-14)
    assert prediction.auroc(score, success, np.ones(80)) == pytest.approx(
        prediction.auroc(score, success), abs=1e-14)
    assert np.isnan(prediction.auroc(score, success, np.where(success, 0.0, 1.0)))


def test_calibration_keeps_ties_in_one_bin():
    score = np.r_[np.zeros(35), np.arange(1.0, 66.0)]  # 35 tied worst scores
    rate = np.r_[np.full(35, 0.5), np.linspace(0, 1, 65)]
    bins = prediction.calibration(score, rate)
    assert bins[0]["count"] == 35 and bins[0]["score_low"] == bins[0]["score_high"] == 0
    assert bins[0]["success_rate"] == pytest.approx(0.5)
    assert sum(b["count"] for b in bins) == 100
    assert all(a["score_high"] < b["score_low"] for a, b in zip(bins, bins[1:]))
    assert [b["count"] for b in bins[1:]] == [5] + [10] * 6  # cuts at 10, 20, ... after the ties
