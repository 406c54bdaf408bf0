"""Paired comparisons of two controllers (section 3.5): Shapiro-Wilk, Wilcoxon signed-rank, paired t.

Section 3.5 compares the fatigue-compensation (FC) and PD controllers on one number per leg
(six legs, each averaged over its trials; Tables 3.2-3.5). Its procedure, which
:func:`compare_paired` follows: a Shapiro-Wilk test of each condition; the data are "not normal",
so a two-tailed Wilcoxon signed-rank test at the 95 % level, reported as the statistic W and the
critical value of the published table (footnotes 2-4). Here the Wilcoxon p-value is exact for small
samples, so the decision does not depend on a table, and the critical value is computed from the
same exact distribution (footnote 2: n = 30 gives 137; footnotes 3 and 4, six pairs: 0).

Everything is pure: arrays in, frozen dataclasses out; numpy and scipy only, no I/O. Bad input
(fewer than two usable pairs, mismatched lengths, NaN) raises :class:`ValueError` with a message
meant for the user.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from scipy import stats as _st

#: Largest number of pairs (non-zero differences) for which the Wilcoxon p-value is exact.
EXACT_MAX_N = 25

#: Largest n for which :func:`wilcoxon_critical_value` enumerates the exact distribution.
_CRITICAL_EXACT_MAX_N = 1000

#: Differences and absolute differences closer than this, relative to the largest |value| of the
#: data, are taken as equal (zero, or tied): ``5.40 - 3.72`` and ``3.48 - 1.80`` tie as printed,
#: although their floating-point differences are 1e-16 apart.
REL_TOL = 1e-10

ZeroMethod = Literal["wilcox", "pratt"]


# --------------------------------------------------------------------------------------- results

@dataclass(frozen=True)
class ShapiroResult:
    """Shapiro-Wilk test of normality of one condition."""

    W: float
    p: float
    n: int
    alpha: float
    normal: bool  # p > alpha: normality is not rejected

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class WilcoxonResult:
    """Two-sided Wilcoxon signed-rank test on the paired differences ``d = a - b``.

    ``W = min(W_plus, W_minus)``; ``n`` counts the differences that carry a sign (zeros excluded),
    ``n_pairs`` all pairs, ``n_zero`` the zero differences. ``critical_value`` is the table value
    for ``n`` (exact, no ties; None when no W is significant); ``significant`` is ``p <= alpha``.
    """

    W: float
    W_plus: float
    W_minus: float
    p: float
    n: int
    n_pairs: int
    n_zero: int
    zero_method: str
    ties: bool
    method: str  # "exact" or "normal approximation"
    alpha: float
    critical_value: int | None
    significant: bool
    median_difference: float
    rank_biserial: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TTestResult:
    """Two-sided paired t-test on ``d = a - b``; ``critical_value`` is ``t_{1 - alpha/2, df}``."""

    t: float
    df: int
    p: float
    n: int
    alpha: float
    critical_value: float
    significant: bool
    mean_difference: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Comparison:
    """Outcome of :func:`compare_paired`: the test used, why, and the Wilcoxon test always."""

    names: tuple[str, str]
    test: str  # "wilcoxon" or "t"
    reason: str
    alpha: float
    shapiro: dict  # condition name -> ShapiroResult, or None when it could not be run
    wilcoxon: WilcoxonResult
    t_test: TTestResult | None  # present when test == "t"

    @property
    def p(self) -> float:
        """p-value of the test used."""
        return self.t_test.p if self.test == "t" else self.wilcoxon.p

    @property
    def significant(self) -> bool:
        """Decision of the test used."""
        return self.t_test.significant if self.test == "t" else self.wilcoxon.significant

    def as_dict(self) -> dict:
        """Return JSON-ready fields: the test used at the top level, each test's full figures in its own block.

        ``test`` names the test used and ``statistic`` its own statistic (``{"name": "W", "value": ...}``
        for the Wilcoxon test, ``{"name": "t", ...}`` for the paired t-test); ``n``, ``p``,
        ``critical_value`` and ``significant`` are that test's. ``wilcoxon`` always holds the Wilcoxon
        test's result (the source's test: W+, W-, zeros dropped, median difference, rank-biserial...),
        ``t_test`` the t-test's when it was used, ``shapiro`` each condition's normality test.
        """
        w, t = self.wilcoxon, self.t_test
        used = t if self.test == "t" else w
        statistic = {"name": "t", "value": t.t} if self.test == "t" else {"name": "W", "value": w.W}
        return {
            "names": list(self.names),
            "test": self.test,
            "reason": self.reason,
            "alpha": self.alpha,
            "statistic": statistic,
            "n": used.n,
            "p": used.p,
            "critical_value": used.critical_value,
            "significant": used.significant,
            "shapiro": {name: (None if s is None else {"W": s.W, "p": s.p, "normal": s.normal})
                        for name, s in self.shapiro.items()},
            "wilcoxon": w.as_dict(),
            "t_test": t.as_dict() if t else None,
        }


# --------------------------------------------------------------------------------------- helpers

def _values(x, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"{what}: expected a 1-D sequence of numbers, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what}: contains NaN or infinite values ({int(np.sum(~np.isfinite(x)))} of {x.size})")
    return x


def _differences(a, b) -> tuple[np.ndarray, float]:
    """Return ``a - b`` and the tolerance below which differences count as equal."""
    a, b = _values(a, "first condition"), _values(b, "second condition")
    if a.size != b.size:
        raise ValueError(f"paired samples differ in length: {a.size} and {b.size}")
    return a - b, max(np.max(np.abs(a), initial=0.0), np.max(np.abs(b), initial=0.0)) * REL_TOL


def _midranks(absd: np.ndarray, tol: float) -> tuple[np.ndarray, bool]:
    """Average ranks of ``absd`` with values closer than ``tol`` tied; also whether any tie."""
    order = np.argsort(absd, kind="stable")
    group = np.concatenate([[0], np.cumsum(np.diff(absd[order]) > tol)])
    keys = np.empty_like(group)
    keys[order] = group
    return _st.rankdata(keys), bool(group.size and np.unique(group).size < group.size)


def _lower_tail(doubled_ranks: np.ndarray, upto: int) -> np.ndarray:
    """P(S = s) for s = 0..upto, S the sum of the doubled ranks given a + sign, all 2^n equally likely.

    Dynamic programme over the ranks, each doubled so that mid-ranks (k + 1/2) stay integers and
    the distribution stays exact with ties. Probabilities, halved at each step, are dyadic: exact
    in floating point while n is moderate.
    """
    dist = np.zeros(upto + 1)
    dist[0] = 1.0
    for r in doubled_ranks:
        shifted = np.zeros_like(dist)
        if r <= upto:
            shifted[r:] = dist[:upto + 1 - r]
        dist = 0.5 * (dist + shifted)
    return dist


@lru_cache(maxsize=256)
def _no_tie_cdf(n: int) -> np.ndarray:
    """Cumulative P(W+ <= w) for w = 0..floor(n(n+1)/4), ranks 1..n (doubled inside)."""
    half = n * (n + 1) // 4
    dist = _lower_tail(2 * np.arange(1, n + 1), 2 * half)
    return np.cumsum(dist[::2])  # even doubled sums = integer W+


# --------------------------------------------------------------------------------------- tests

def shapiro(values, alpha: float = 0.05) -> ShapiroResult:
    """Shapiro-Wilk test of normality (section 3.5: "A Shapiro-Wilk test was used to determine the
    normality of the RMS and SSRMS data sets"). ``normal`` is ``p > alpha``.

    Raises ValueError for fewer than 3 values, NaN, or values that are all equal.
    """
    x = _values(values, "Shapiro-Wilk")
    if x.size < 3:
        raise ValueError(f"Shapiro-Wilk needs at least 3 values, got {x.size}")
    if np.ptp(x) == 0:
        raise ValueError(f"Shapiro-Wilk is undefined for {x.size} equal values ({x[0]:g})")
    res = _st.shapiro(x)
    p = float(res.pvalue)
    return ShapiroResult(W=float(res.statistic), p=p, n=int(x.size), alpha=alpha, normal=bool(p > alpha))


def wilcoxon_critical_value(n: int, alpha: float = 0.05) -> int | None:
    """Two-sided critical value of the Wilcoxon signed-rank statistic W = min(W+, W-).

    The largest w with ``P(W <= w) = 2 P(W+ <= w) <= alpha`` under the exact null distribution of n
    untied ranks (reject when W <= w), as the published tables give it: n = 6 -> 0 (footnotes 3, 4),
    n = 10 -> 8, n = 20 -> 52, n = 30 -> 137 (footnote 2). None when even W = 0 is not significant
    (n <= 5 at alpha = 0.05). Above n = 1000 the normal approximation with continuity correction
    stands in for the enumeration.
    """
    if n < 1:
        raise ValueError(f"critical value needs n >= 1, got {n}")
    if n > _CRITICAL_EXACT_MAX_N:
        mean, sd = n * (n + 1) / 4, np.sqrt(n * (n + 1) * (2 * n + 1) / 24)
        w = int(np.floor(mean - 0.5 + _st.norm.ppf(alpha / 2) * sd))
        return w if w >= 0 else None
    ok = np.nonzero(2 * _no_tie_cdf(n) <= alpha * (1 + 1e-12))[0]
    return int(ok[-1]) if ok.size else None


def wilcoxon_signed_rank(a, b, alpha: float = 0.05, zero_method: ZeroMethod = "wilcox") -> WilcoxonResult:
    """Two-sided Wilcoxon signed-rank test of the paired differences ``d = a - b`` (section 3.5,
    footnotes 2-4: "a two-tailed Wilcoxon signed rank test with a 95% confidence level").

    Rules:

    * **Zeros.** ``"wilcox"`` (Wilcoxon's own rule): zero differences are dropped before ranking.
      ``"pratt"``: they are ranked with the others, then their ranks are left out of both sums.
      Either way ``n`` counts the non-zero differences and ``n_zero`` the dropped ones.
    * **Ties.** Equal |d| get the average of their ranks (``ties`` says whether any did). Values
      within :data:`REL_TOL` of the data's largest |value| count as equal.
    * **Statistic.** ``W = min(W+, W-)``, the sums of the ranks of the positive and the negative
      differences: the convention of the source's footnotes (Table 3.2's six pairs, all one way,
      give W = 0).
    * **p-value.** For ``n <= 25`` exact: the null distribution of W+ over all 2^n sign assignments
      of the actual (possibly tied, mid-) ranks, enumerated by a dynamic programme over doubled
      ranks; ``p = min(1, 2 P(W+ <= W))``. Above 25 the normal approximation with tie correction
      (variance ``sum(r^2)/4`` over the signed ranks) and continuity correction 1/2.
    * **Decision.** ``significant`` is ``p <= alpha``. ``critical_value`` is the published-table
      value for ``n`` (:func:`wilcoxon_critical_value`: exact, untied ranks 1..n). Without ties
      (and without Pratt-ranked zeros) and with ``n <= 25``, ``W <= critical_value`` gives the same
      decision; with ties the ranks are not 1..n, the table does not apply exactly, and the
      decision uses the exact p.
    * **Effect size.** ``rank_biserial = (W+ - W-)/(W+ + W-)``, the matched-pairs rank-biserial
      correlation: +1 when every a > b, -1 when every a < b. ``median_difference`` is the median
      of all differences a - b (zeros included).

    Raises ValueError for mismatched lengths, NaN, an unknown zero rule, or fewer than 2 non-zero
    differences.
    """
    if zero_method not in ("wilcox", "pratt"):
        raise ValueError(f"zero_method must be 'wilcox' or 'pratt', got {zero_method!r}")
    d, tol = _differences(a, b)
    median_difference = float(np.median(d))
    zero = np.abs(d) <= tol
    n_pairs, n_zero = int(d.size), int(np.sum(zero))
    n = n_pairs - n_zero
    if n < 2:
        raise ValueError(f"Wilcoxon signed-rank test needs at least 2 non-zero differences; "
                         f"got {n} of {n_pairs} pairs ({n_zero} equal)")
    if zero_method == "wilcox":
        d, zero = d[~zero], zero[~zero]
    ranks, _ = _midranks(np.where(zero, 0.0, np.abs(d)), tol)  # pratt: zeros are ranked too ...
    d, ranks = d[~zero], ranks[~zero]                           # ... and left out of the sums
    _, ties = _midranks(np.abs(d), tol)
    positive = d > 0
    w_plus, w_minus = float(ranks[positive].sum()), float(ranks[~positive].sum())
    w = min(w_plus, w_minus)

    if n <= EXACT_MAX_N:
        method = "exact"
        doubled = np.rint(2 * ranks).astype(int)
        dist = _lower_tail(doubled, round(2 * w))
        p = min(1.0, 2.0 * float(dist.sum()))
    else:
        method = "normal approximation"
        mean, sd = ranks.sum() / 2, np.sqrt(np.sum(ranks ** 2) / 4)
        z = max(abs(w_plus - mean) - 0.5, 0.0) / sd
        p = min(1.0, float(2 * _st.norm.sf(z)))

    return WilcoxonResult(
        W=w, W_plus=w_plus, W_minus=w_minus, p=p, n=n, n_pairs=n_pairs, n_zero=n_zero,
        zero_method=zero_method, ties=ties, method=method, alpha=alpha,
        critical_value=wilcoxon_critical_value(n, alpha), significant=bool(p <= alpha),
        median_difference=median_difference,
        rank_biserial=(w_plus - w_minus) / (w_plus + w_minus))


def paired_t(a, b, alpha: float = 0.05) -> TTestResult:
    """Two-sided paired t-test on ``d = a - b`` (df = n - 1); the parametric alternative the
    source would have used had its data passed Shapiro-Wilk. ``significant`` is ``p <= alpha``.

    Differences that are all equal and non-zero give ``t = +-inf``, ``p = 0``. Raises ValueError
    for fewer than 2 pairs, mismatched lengths, NaN, or differences that are all zero.
    """
    d, tol = _differences(a, b)
    if d.size < 2:
        raise ValueError(f"paired t-test needs at least 2 pairs, got {d.size}")
    mean, sd = float(np.mean(d)), float(np.std(d, ddof=1))
    df = int(d.size - 1)
    if sd <= tol:
        if abs(mean) <= tol:
            raise ValueError(f"paired t-test is undefined: all {d.size} differences are zero")
        t, p = float(np.copysign(np.inf, mean)), 0.0
    else:
        t = mean / (sd / np.sqrt(d.size))
        p = float(2 * _st.t.sf(abs(t), df))
    return TTestResult(t=float(t), df=df, p=p, n=int(d.size), alpha=alpha,
                       critical_value=float(_st.t.ppf(1 - alpha / 2, df)), significant=bool(p <= alpha),
                       mean_difference=mean)


def _shapiro_text(results: list[ShapiroResult]) -> str:
    return "(Shapiro-Wilk " + "; ".join(f"W = {s.W:.2f}, p = {s.p:.2g}" for s in results) + ")"


def compare_paired(a, b, names: tuple[str, str] = ("a", "b"), alpha: float = 0.05,
                   test: Literal["auto", "wilcoxon", "t"] = "auto") -> Comparison:
    """Compare two paired conditions the way section 3.5 does.

    Shapiro-Wilk on each condition (when there are at least 3 pairs); then, with ``test="auto"``,
    the paired t-test only if both conditions pass it, else the two-sided Wilcoxon signed-rank test
    (the source's choice for every table). ``test="wilcoxon"`` or ``"t"`` forces the test. The
    Wilcoxon result is always computed (it is the source's test); ``reason`` says in one sentence
    why the test was chosen. Raises ValueError as :func:`wilcoxon_signed_rank` does.
    """
    if test not in ("auto", "wilcoxon", "t"):
        raise ValueError(f"test must be 'auto', 'wilcoxon' or 't', got {test!r}")
    names = (str(names[0]), str(names[1]))
    if names[0] == names[1]:
        raise ValueError(f"the two conditions need different names, got {names[0]!r} twice")
    wil = wilcoxon_signed_rank(a, b, alpha=alpha)
    sw: dict = {}
    undefined: list[str] = []
    for name, x in zip(names, (a, b)):
        try:
            sw[name] = shapiro(x, alpha)
        except ValueError as exc:
            sw[name] = None
            undefined.append(f"{name}: {exc}")

    wilcoxon_text = "two-sided Wilcoxon signed-rank test"
    if test == "wilcoxon":
        chosen, reason = "wilcoxon", f"{wilcoxon_text} requested"
    elif test == "t":
        chosen, reason = "t", "paired t-test requested"
    elif undefined:
        chosen, reason = "wilcoxon", f"normality cannot be checked ({'; '.join(undefined)}): {wilcoxon_text}"
    else:
        failed = [name for name in names if not sw[name].normal]
        if failed:
            verb = "is" if len(failed) == 1 else "are"
            detail = _shapiro_text([sw[name] for name in failed])
            chosen, reason = "wilcoxon", f"{' and '.join(failed)} {verb} not normal {detail}: {wilcoxon_text}"
        else:
            detail = _shapiro_text([sw[name] for name in names])
            chosen, reason = "t", f"{names[0]} and {names[1]} are both consistent with normality {detail}: paired t-test"
    t_res = paired_t(a, b, alpha) if chosen == "t" else None
    return Comparison(names=names, test=chosen, reason=reason, alpha=alpha, shapiro=sw,
                      wilcoxon=wil, t_test=t_res)


def holm(p_values) -> list[float]:
    """Return Holm-Bonferroni adjusted p-values (Holm 1979), in the order given.

    With the ``m`` p-values sorted, :math:`p_{(1)} \\le \\dots \\le p_{(m)}`, the adjusted value of the
    ``i``-th is :math:`\\max_{j \\le i} \\min(1, (m - j + 1) p_{(j)})`; a test is significant at
    ``alpha`` when its adjusted p is at most ``alpha``. NaN (a test that could not run) stays NaN
    and does not count in ``m``.
    """
    p = [float(v) for v in p_values]
    ranked = sorted((v, i) for i, v in enumerate(p) if math.isfinite(v))
    m = len(ranked)
    out = [math.nan] * len(p)
    running = 0.0
    for j, (value, i) in enumerate(ranked):
        running = max(running, min(1.0, (m - j) * value))
        out[i] = running
    return out
