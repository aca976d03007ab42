"""Statistics of §4.2: means with 95% confidence intervals, one-way ANOVA, Tukey's HSD."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
from scipy import stats


def mean_ci(values: Sequence[float], level: float = 0.95) -> dict[str, float]:
    """Mean and the Student-t confidence interval of the mean over the finite ``values``.

    Returns ``{"mean", "lo", "hi", "n"}``; NaN bounds for fewer than 2 values, and a
    zero-width interval when every value is equal.
    """
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = len(a)
    if n == 0:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0}
    m = float(a.mean())
    if n < 2:
        return {"mean": m, "lo": float("nan"), "hi": float("nan"), "n": 1}
    sem = float(a.std(ddof=1) / math.sqrt(n))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * sem)
    return {"mean": m, "lo": m - half, "hi": m + half, "n": n}


def compare_methods(groups: dict[str, Sequence[float]]) -> dict[str, object]:
    """One-way ANOVA and Tukey's HSD between methods on one metric.

    ``groups`` maps a method to its per-episode values (non-finite values dropped). Methods
    with fewer than 2 values are left out. When every value of every group is equal
    there is nothing to test: F and the p-values are NaN and ``note`` says so.

    Returns ``{"methods", "anova": {"F", "p"}, "tukey": {"a vs b": {"diff", "p", "lo", "hi"}}, "note"}``,
    ``diff`` being mean(a) − mean(b).
    """
    clean = {m: np.asarray([v for v in vals if v is not None and math.isfinite(v)], dtype=float)
             for m, vals in groups.items()}
    clean = {m: v for m, v in clean.items() if len(v) >= 2}
    names = list(clean)
    out: dict[str, object] = {"methods": names, "anova": {"F": float("nan"), "p": float("nan")}, "tukey": {},
                              "note": ""}
    if len(names) < 2:
        out["note"] = "fewer than two methods with data"
        return out
    arrays = [clean[m] for m in names]
    if all(np.ptp(a) == 0 for a in arrays) and len({float(a[0]) for a in arrays}) == 1:
        out["note"] = "all values equal"
        return out
    if all(np.ptp(a) == 0 for a in arrays):
        # Zero variance inside every group: F is infinite and Tukey's interval degenerate.
        out["note"] = "no variance within groups"
    f = stats.f_oneway(*arrays)
    out["anova"] = {"F": float(f.statistic), "p": float(f.pvalue)}
    res = stats.tukey_hsd(*arrays)
    ci = res.confidence_interval(0.95)
    pairs = {}
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            pairs[f"{names[i]} vs {names[j]}"] = {
                "diff": float(arrays[i].mean() - arrays[j].mean()), "p": float(res.pvalue[i, j]),
                "lo": float(ci.low[i, j]), "hi": float(ci.high[i, j]),
            }
    out["tukey"] = pairs
    return out


def difference_ci(a: Sequence[float], b: Sequence[float], level: float = 0.95) -> dict[str, float]:
    """mean(a) − mean(b) with Welch's t interval and p-value (unequal variances).

    Returns ``{"diff", "lo", "hi", "p"}`` over the finite values; NaN where either side has
    fewer than 2 values, and a zero-width interval with p = 1 (equal means) or 0 when
    neither side varies.
    """
    x = np.asarray([v for v in a if v is not None and math.isfinite(v)], dtype=float)
    y = np.asarray([v for v in b if v is not None and math.isfinite(v)], dtype=float)
    nan = float("nan")
    if len(x) < 2 or len(y) < 2:
        diff = float(x.mean() - y.mean()) if len(x) and len(y) else nan
        return {"diff": diff, "lo": nan, "hi": nan, "p": nan}
    diff = float(x.mean() - y.mean())
    if np.ptp(x) == 0 and np.ptp(y) == 0:  # no variance: the difference is exact
        return {"diff": diff, "lo": diff, "hi": diff, "p": 1.0 if diff == 0 else 0.0}
    with warnings.catch_warnings():
        # One side without variance (say 100% success) is fine for Welch's test; scipy's
        # moment check still warns that the values are "nearly identical".
        warnings.simplefilter("ignore", RuntimeWarning)
        res = stats.ttest_ind(x, y, equal_var=False)
        ci = res.confidence_interval(level)
    return {"diff": diff, "lo": float(ci.low), "hi": float(ci.high), "p": float(res.pvalue)}


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict[str, float]:
    """McNemar's exact test of two methods' binary outcomes on the same episodes (paired by
    seed): of the seeds where they differ, ``a_only`` (a true, b false) against ``b_only``,
    two-sided binomial test of ``a_only ~ Bin(a_only + b_only, 1/2)``.

    Paired outcomes on common seeds are stronger evidence than the two groups' means
    (Tukey, Welch): the seeds both methods pass or both fail carry no information on
    which is better. Returns ``{"a_only", "b_only", "p"}`` (p = 1 where they never differ).
    """
    x = np.asarray(a, dtype=bool)
    y = np.asarray(b, dtype=bool)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"mcnemar_exact: expected two outcome vectors of one length, "
                         f"got {x.shape} and {y.shape}")
    a_only, b_only = int((x & ~y).sum()), int((~x & y).sum())
    p = float(stats.binomtest(a_only, a_only + b_only, 0.5).pvalue) if a_only + b_only else 1.0
    return {"a_only": a_only, "b_only": b_only, "p": p}


__all__ = ["compare_methods", "difference_ci", "mcnemar_exact", "mean_ci"]
