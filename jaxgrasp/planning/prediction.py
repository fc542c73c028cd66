"""How well a grasp score predicts a simulated outcome: AUROC, Spearman's
correlation with the success rate, bootstrap intervals and calibration by
score deciles (numpy and scipy, on the host).

A score predicts success when higher is better; pass -rho* for rho* (lower is
better). Scores that are undefined for a candidate (NaN: an LP with no
solution) are given by the caller as the worst value it chooses, since
dropping them would hide exactly the candidates a score cannot judge.
"""

from __future__ import annotations

import numpy as np
import scipy.stats


def auroc(score, success, weights=None) -> float:
    """The area under the ROC curve of `score` for the binary `success`: the
    probability that a random success scores above a random failure (ties
    count one half; the Mann-Whitney U statistic over both counts). With
    `weights` (one per item, >= 0), each item counts as that many: the
    pairs are weighted by the product of their weights. NaN when one class is
    empty (or weighs nothing)."""
    score, success = np.asarray(score, float), np.asarray(success, bool)
    if weights is None:
        positives, negatives = score[success], score[~success]
        if positives.size == 0 or negatives.size == 0:
            return float("nan")
        ranks = scipy.stats.rankdata(np.concatenate([positives, negatives]))  # ties: mean ranks
        u = ranks[:positives.size].sum() - positives.size * (positives.size + 1) / 2
        return float(u / (positives.size * negatives.size))
    weights = np.asarray(weights, float)
    w_pos, w_neg = weights * success, weights * ~success
    if not (w_pos.sum() > 0 and w_neg.sum() > 0):
        return float("nan")
    # Per distinct score: the negative weight strictly below it and tied with it.
    values, where = np.unique(score, return_inverse=True)
    neg_at = np.bincount(where, w_neg, values.size)
    below = np.cumsum(neg_at) - neg_at
    u = np.sum(w_pos * (below[where] + 0.5 * neg_at[where]))
    return float(u / (w_pos.sum() * w_neg.sum()))


def spearman(score, rate) -> float:
    """Spearman's rank correlation of a score with the success rate (NaN when
    either is constant)."""
    score, rate = np.asarray(score, float), np.asarray(rate, float)
    if np.ptp(score) == 0 or np.ptp(rate) == 0:
        return float("nan")
    return float(scipy.stats.spearmanr(score, rate).statistic)


def bootstrap_interval(statistic, *columns, resamples: int = 1000, level: float = 0.95,
                       seed: int = 0) -> tuple[float, float]:
    """The percentile bootstrap interval of statistic(*columns) over
    candidates resampled with replacement (seeded); NaN resamples (one class
    empty) are left out."""
    columns = [np.asarray(c) for c in columns]
    n = len(columns[0])
    rng = np.random.default_rng(seed)
    values = np.array([statistic(*(c[idx] for c in columns))
                       for idx in rng.integers(0, n, size=(resamples, n))])
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def calibration(score, rate, bins: int = 10) -> list[dict]:
    """Success rate by score quantile bin (deciles by default): each bin's
    score range, candidate count and mean success rate, lowest scores first.
    Bins hold about equal counts, but tied scores always share one bin (a
    run of ties longer than a bin makes that bin larger and the bins fewer)."""
    score, rate = np.asarray(score, float), np.asarray(rate, float)
    order = np.argsort(score, kind="stable")
    ranked = score[order]
    # Cut after positions k n / bins, each moved to the end of its run of ties.
    cuts = sorted({int(np.searchsorted(ranked, ranked[min(round(k * score.size / bins),
                                                           score.size) - 1], side="right"))
                   for k in range(1, bins + 1)} - {0})
    out = []
    for part in np.split(order, cuts):
        if part.size:
            out.append({"score_low": float(score[part].min()),
                        "score_high": float(score[part].max()),
                        "count": int(part.size), "success_rate": float(rate[part].mean())})
    return out


def report(score, success_rate, trials_success=None, resamples: int = 1000, seed: int = 0) -> dict:
    """AUROC of predicting success (a candidate succeeds when its success rate
    is at least one half, or per trial where `trials_success` (candidates,
    trials) is given), Spearman's correlation with the success rate, each with
    its bootstrap interval, and the calibration by deciles."""
    score, rate = np.asarray(score, float), np.asarray(success_rate, float)
    if trials_success is not None:
        trials = np.asarray(trials_success, bool)

        def area(s, t):
            return auroc(np.repeat(s, t.shape[1]), t.reshape(-1))

        columns = (score, trials)
    else:
        def area(s, r):
            return auroc(s, r >= 0.5)

        columns = (score, rate)
    return {"auroc": area(*columns),
            "auroc_interval": bootstrap_interval(area, *columns, resamples=resamples, seed=seed),
            "spearman": spearman(score, rate),
            "spearman_interval": bootstrap_interval(spearman, score, rate, resamples=resamples,
                                                    seed=seed),
            "calibration": calibration(score, rate)}
