"""Statistics for comparing runs: intervals from real quantile functions, paired differences by seed.

One module serves the experiments, the arena and the real-data replay. Every summary
is a labeled mapping (never a bare ``[mean, lo, hi]`` list) and reports the median
beside the mean. Intervals for a mean use Student's t quantile from
:mod:`scipy.stats` (no rounded table); intervals for a nonnegative quantity, such as
an error, can use a percentile bootstrap so they never leave the physical range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

CONFIDENCE = 0.95


@dataclass(frozen=True)
class Summary:
    """Mean with its confidence interval, median, spread and count of a sample.

    Attributes:
        n: number of finite values.
        mean: sample mean.
        ci_low: lower end of the interval for the mean.
        ci_high: upper end of the interval for the mean.
        median: sample median.
        std: sample standard deviation (ddof = 1; 0 for n = 1).
        minimum: smallest value.
        maximum: largest value.
        method: how the interval was made (``"student_t"`` or ``"bootstrap"``).
    """

    n: int
    mean: float
    ci_low: float
    ci_high: float
    median: float
    std: float
    minimum: float
    maximum: float
    method: str

    def as_dict(self) -> dict[str, float | int | str]:
        """Labeled fields, for JSON and CSV."""
        return asdict(self)

    def format(self, digits: int = 2) -> str:
        """``mean [lo, hi], median m`` for tables."""
        return (
            f"{self.mean:.{digits}f} [{self.ci_low:.{digits}f}, {self.ci_high:.{digits}f}], "
            f"median {self.median:.{digits}f}"
        )


@dataclass(frozen=True)
class PairedComparison:
    """Paired-by-seed difference ``a - b`` of two strategies run on the same seeds.

    Attributes:
        difference: summary of the per-seed differences ``a_i - b_i``.
        a_better: seeds where ``a_i < b_i`` (lower is better, as for errors).
        b_better: seeds where ``b_i < a_i``.
        significant: the interval of the mean difference excludes zero.
    """

    difference: Summary
    a_better: int
    b_better: int
    significant: bool

    def as_dict(self) -> dict[str, object]:
        """Labeled fields, for JSON."""
        return {
            "difference": self.difference.as_dict(),
            "a_better": self.a_better,
            "b_better": self.b_better,
            "significant": self.significant,
        }

    def verdict(self, name_a: str, name_b: str) -> str:
        """Plain words: which is lower by the interval, or that the interval includes zero."""
        if not self.significant:
            return f"{name_a} vs {name_b}: not separated (difference {self.difference.format()} includes 0)"
        lower = name_a if self.difference.mean < 0 else name_b
        return f"{lower} lower: {name_a} - {name_b} = {self.difference.format()}"


def t_quantile(confidence: float, dof: int) -> float:
    """Two-sided Student t quantile ``t_{(1 + confidence) / 2, dof}``."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if dof < 1:
        raise ValueError(f"need dof >= 1, got {dof}")
    # Imported here: scipy.stats costs ~0.9 s at import, which every env user (and each worker process) would pay.
    from scipy import stats as scipy_stats

    return float(scipy_stats.t.ppf(0.5 + confidence / 2, dof))


def _finite(values: Sequence[float] | np.ndarray) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64).ravel()
    return array[np.isfinite(array)]


def summarize(values: Sequence[float] | np.ndarray, confidence: float = CONFIDENCE) -> Summary:
    """Mean, Student-t interval for the mean, median and spread of the finite values.

    An empty sample gives NaN fields with ``n = 0``; a single value gives a
    degenerate interval at that value (no spread can be estimated).
    """
    x = _finite(values)
    n = len(x)
    if n == 0:
        nan = math.nan
        return Summary(0, nan, nan, nan, nan, nan, nan, nan, "student_t")
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    half = t_quantile(confidence, n - 1) * std / math.sqrt(n) if n > 1 else 0.0
    return Summary(
        n, mean, mean - half, mean + half, float(np.median(x)), std, float(x.min()), float(x.max()), "student_t"
    )


def bootstrap_summary(
    values: Sequence[float] | np.ndarray,
    confidence: float = CONFIDENCE,
    n_resamples: int = 4000,
    seed: int = 0,
) -> Summary:
    """Like :func:`summarize`, with a percentile-bootstrap interval for the mean.

    The interval stays inside the sample's range, so an error's interval is never
    negative. The resampling generator is seeded here, so the result is repeatable.
    """
    x = _finite(values)
    base = summarize(x, confidence)
    if len(x) < 2:
        return Summary(**{**base.as_dict(), "method": "bootstrap"})  # type: ignore[arg-type]
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(n_resamples, len(x)))].mean(axis=1)
    low, high = np.quantile(means, [0.5 - confidence / 2, 0.5 + confidence / 2])
    return Summary(
        base.n, base.mean, float(low), float(high), base.median, base.std, base.minimum, base.maximum, "bootstrap"
    )


def paired_difference(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, confidence: float = CONFIDENCE
) -> PairedComparison:
    """Compare ``a`` and ``b`` measured on the same seeds, in the same order.

    Pairs where either value is not finite are dropped together.

    Raises:
        ValueError: if the samples differ in length.
    """
    a_arr = np.asarray(a, dtype=np.float64).ravel()
    b_arr = np.asarray(b, dtype=np.float64).ravel()
    if a_arr.shape != b_arr.shape:
        raise ValueError(f"paired samples differ in length: {a_arr.size} vs {b_arr.size}")
    keep = np.isfinite(a_arr) & np.isfinite(b_arr)
    differences = a_arr[keep] - b_arr[keep]
    summary = summarize(differences, confidence)
    significant = summary.n > 1 and (summary.ci_low > 0 or summary.ci_high < 0)
    return PairedComparison(summary, int(np.sum(differences < 0)), int(np.sum(differences > 0)), bool(significant))
