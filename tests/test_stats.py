"""Tests of fesrun.analysis.stats: against scipy, hand-computed cases, and the source's Tables 3.2-3.5."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as st

from fesrun.analysis.stats import (
    EXACT_MAX_N,
    compare_paired,
    paired_t,
    shapiro,
    wilcoxon_critical_value,
    wilcoxon_signed_rank,
)

TABLES = Path(__file__).parent / "data" / "tables"
EXACT_PERMUTATION = st.PermutationMethod(n_resamples=np.inf)  # scipy: all 2^n sign flips


def load(table: str, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """Return (FC, PD) values of ``metric`` from ``tests/data/tables/<table>.csv``, paired by subject/leg."""
    with open(TABLES / f"{table}.csv", newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    by = {(r["subject"], r["leg"], r["condition"]): float(r[metric]) for r in rows}
    units = sorted({(s, leg) for s, leg, _ in by})
    assert len(units) == 6 and len(rows) == 12
    return (np.array([by[(*u, "FC")] for u in units]), np.array([by[(*u, "PD")] for u in units]))


# ----------------------------------------------------------------------------------- vs scipy

@pytest.mark.parametrize("n", range(2, EXACT_MAX_N + 1))
def test_wilcoxon_matches_scipy_exact_without_ties(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        a, b = rng.normal(size=n), rng.normal(0.4, 1.0, size=n)
        ours = wilcoxon_signed_rank(a, b)
        ref = st.wilcoxon(a, b, method="exact")
        w_plus = st.wilcoxon(a, b, method="exact", alternative="greater").statistic
        assert ours.method == "exact" and not ours.ties and ours.n_zero == 0
        assert ours.W == ref.statistic
        assert ours.W_plus == pytest.approx(w_plus) and ours.W_minus == pytest.approx(n * (n + 1) / 2 - w_plus)
        assert ours.p == pytest.approx(ref.pvalue, rel=1e-12)
        # without ties the table's critical value gives the same decision as the exact p
        assert ours.significant == (ours.critical_value is not None and ours.W <= ours.critical_value)


@pytest.mark.parametrize("zero_method", ["wilcox", "pratt"])
def test_wilcoxon_matches_scipy_permutation_with_ties_and_zeros(zero_method):
    # small integers: many tied |d| and zero differences; scipy enumerates all 2^n sign flips
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(60):
        n = int(rng.integers(3, 10))  # scipy's permutation test is slow: keep 2^n small
        d = rng.integers(-4, 6, size=n).astype(float)
        if np.count_nonzero(d) < 2:
            continue
        ours = wilcoxon_signed_rank(d, np.zeros(n), zero_method=zero_method)
        ref = st.wilcoxon(d, zero_method=zero_method, method=EXACT_PERMUTATION)
        assert ours.W == ref.statistic
        assert ours.p == pytest.approx(ref.pvalue, rel=1e-9)
        assert ours.n_zero == n - np.count_nonzero(d)
        checked += 1
    assert checked > 40


@pytest.mark.parametrize("zero_method", ["wilcox", "pratt"])
def test_wilcoxon_normal_approximation_matches_scipy(zero_method):
    rng = np.random.default_rng(3)
    for _ in range(100):
        n = int(rng.integers(EXACT_MAX_N + 3, 80))
        d = rng.integers(-8, 11, size=n).astype(float)  # with ties and zeros
        ours = wilcoxon_signed_rank(d, np.zeros(n), zero_method=zero_method)
        ref = st.wilcoxon(d, zero_method=zero_method, method="asymptotic", correction=True)
        assert ours.method == "normal approximation" and ours.n > EXACT_MAX_N
        assert ours.W == ref.statistic
        signed_sum = ours.W_plus + ours.W_minus
        if abs(ours.W_plus - signed_sum / 2) >= 0.5:  # scipy overshoots the 1/2 correction below that
            assert ours.p == pytest.approx(ref.pvalue, rel=1e-9)


def test_shapiro_and_paired_t_match_scipy():
    rng = np.random.default_rng(5)
    for n in range(3, 40):
        a, b = rng.gamma(2.0, size=n), rng.gamma(2.2, size=n)
        s, ref = shapiro(a), st.shapiro(a)
        assert (s.W, s.p, s.n) == (pytest.approx(ref.statistic), pytest.approx(ref.pvalue), n)
        assert s.normal == (ref.pvalue > 0.05)
        t, tref = paired_t(a, b), st.ttest_rel(a, b)
        assert t.t == pytest.approx(tref.statistic) and t.p == pytest.approx(tref.pvalue)
        assert t.df == n - 1 and t.critical_value == pytest.approx(st.t.ppf(0.975, n - 1))
        assert t.significant == (abs(t.t) >= t.critical_value)


# ----------------------------------------------------------------------------------- by hand

def test_three_positive_differences():
    # d = 1, 2, 3: ranks 1, 2, 3; W+ = 6, W- = 0, W = 0.
    # 2^3 = 8 sign patterns, equally likely; W+ <= 0 only for all negative: P = 1/8.
    # two-sided p = 2 * 1/8 = 0.25; no W is significant with 3 pairs (critical value None).
    r = wilcoxon_signed_rank([1, 2, 3], [0, 0, 0])
    assert (r.W, r.W_plus, r.W_minus) == (0, 6, 0)
    assert r.p == 0.25 and r.method == "exact"
    assert r.critical_value is None and not r.significant
    assert r.rank_biserial == 1.0 and r.median_difference == 2.0


def test_ties_use_exact_midrank_distribution():
    # d = 1, 1, 2, -3: |d| = 1, 1, 2, 3 -> mid-ranks 1.5, 1.5, 3, 4.
    # W+ = 1.5 + 1.5 + 3 = 6, W- = 4, W = 4.
    # The 16 subsets of {1.5a, 1.5b, 3, 4} that get a +, and their W+:
    #   {} 0 | {1.5a} 1.5 | {1.5b} 1.5 | {3} 3 | {4} 4 | {1.5a,1.5b} 3 | {1.5a,3} 4.5 | {1.5b,3} 4.5
    #   {1.5a,4} 5.5 | {1.5b,4} 5.5 | {3,4} 7 | {1.5a,1.5b,3} 6 | {1.5a,1.5b,4} 7
    #   {1.5a,3,4} 8.5 | {1.5b,3,4} 8.5 | all 10
    # W+ <= 4: 0, 1.5, 1.5, 3, 4, 3 -> 6 of 16; p = 2 * 6/16 = 0.75.
    # (Untied ranks 1..4 would give 7 of 16, p = 0.875: the ties matter.)
    r = wilcoxon_signed_rank([1, 1, 2, -3], [0, 0, 0, 0])
    assert (r.W, r.W_plus, r.W_minus) == (4, 6, 4)
    assert r.ties and r.p == 0.75


def test_zero_differences_under_both_rules():
    d = [0, 1, 2, 3, -4]
    # wilcox: drop the zero; |d| = 1, 2, 3, 4 -> ranks 1..4; W+ = 6, W- = 4, W = 4.
    # subsets of {1,2,3,4} with sum <= 4: {} {1} {2} {3} {4} {1,2} {1,3} -> 7 of 16; p = 14/16.
    w = wilcoxon_signed_rank(d, [0] * 5)
    assert (w.W, w.W_plus, w.W_minus, w.n, w.n_pairs, w.n_zero) == (4, 6, 4, 4, 5, 1)
    assert w.p == 0.875
    # pratt: rank |d| = 0, 1, 2, 3, 4 -> 1..5, then drop the zero's rank 1: signed ranks 2, 3, 4, 5.
    # W+ = 2 + 3 + 4 = 9, W- = 5, W = 5; subsets of {2,3,4,5} with sum <= 5:
    # {} {2} {3} {4} {5} {2,3} -> 6 of 16; p = 12/16.
    p = wilcoxon_signed_rank(d, [0] * 5, zero_method="pratt")
    assert (p.W, p.W_plus, p.W_minus, p.n, p.n_zero) == (5, 9, 5, 4, 1)
    assert p.p == 0.75 and p.zero_method == "pratt"


def test_balanced_signs():
    # d = 1, 2, -3: W+ = 1 + 2 = 3 = W-; P(W+ <= 3) = 5/8 ({} {1} {2} {3} {1,2}); 2 * 5/8 > 1 -> p = 1.
    r = wilcoxon_signed_rank([1, 2, -3], [0, 0, 0])
    assert r.W_plus == r.W_minus == r.W == 3
    assert r.p == 1.0 and r.rank_biserial == 0.0


def test_printed_decimals_tie_and_cancel_despite_float_rounding():
    # 0.3 - 0.1 = 0.19999999999999998 and 0.5 - 0.3 = 0.2 in floating point: tied as printed
    r = wilcoxon_signed_rank([0.3, 0.5, 1.0], [0.1, 0.3, 0.0])
    assert r.ties and r.W_plus == 6
    z = wilcoxon_signed_rank([0.1 + 0.2, 1.0, 2.0, 3.0], [0.3, 0.0, 0.0, 0.0])  # 0.1 + 0.2 - 0.3 = 5.6e-17
    assert z.n_zero == 1 and z.n == 3


def test_bad_input_raises():
    with pytest.raises(ValueError, match="at least 2 non-zero"):
        wilcoxon_signed_rank([1.0, 2.0, 3.0], [1.0, 2.0, 2.0])
    with pytest.raises(ValueError, match="differ in length"):
        wilcoxon_signed_rank([1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="NaN"):
        compare_paired([1.0, np.nan, 3.0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="zero_method"):
        wilcoxon_signed_rank([1, 2], [0, 0], zero_method="zsplit")
    with pytest.raises(ValueError, match="at least 3"):
        shapiro([1.0, 2.0])


# ----------------------------------------------------------------------------------- critical values

@pytest.mark.parametrize("n, published", [(5, None), (6, 0), (7, 2), (8, 3), (9, 5), (10, 8), (15, 25),
                                          (20, 52), (25, 89), (30, 137)])
def test_critical_values_match_published_table(n, published):
    # two-sided, alpha = 0.05; footnote 2 quotes 137 for n = 30, footnotes 3 and 4 quote 0 for n = 6
    assert wilcoxon_critical_value(n) == published


def test_critical_value_includes_alpha_itself():
    # n = 5: two-sided P(W <= 0) = 2/32 = 0.0625 exactly; "P <= alpha" keeps w = 0 at alpha = 0.0625
    assert wilcoxon_critical_value(5, alpha=0.0625) == 0
    assert wilcoxon_critical_value(5, alpha=0.0624) is None


@pytest.mark.parametrize("n", range(1, 13))
def test_critical_value_by_brute_force(n):
    sums = np.array([sum(r for r, s in zip(range(1, n + 1), signs) if s)
                     for signs in itertools.product((0, 1), repeat=n)])
    p_at = lambda w: 2 * np.mean(sums <= w)  # two-sided P(W <= w)
    w = wilcoxon_critical_value(n, 0.05)
    if w is None:
        assert p_at(0) > 0.05
    else:
        assert p_at(w) <= 0.05 < p_at(w + 1)


# ----------------------------------------------------------------------------------- the source's tables

@pytest.mark.parametrize("metric", ["rms_deg", "ssrms_deg"])
def test_table_3_2(metric):
    # FC below PD on all six legs: W = 0, p = 2/64 = 0.03125 <= 0.05, W equals the critical value 0.
    # (Footnote 2 quotes n = 30, W = 4, critical value 137: trial-level pairs that the table doesn't hold.)
    fc, pd = load("table_3_2", metric)
    c = compare_paired(fc, pd, names=("FC", "PD"))
    w = c.wilcoxon
    assert (w.W, w.W_plus, w.W_minus, w.n) == (0, 0, 21, 6)
    assert w.p == 0.03125 and w.significant and w.critical_value == 0
    assert w.rank_biserial == -1.0
    # The text: "the RMS and SSRMS PD controller data sets are not normal distributions" -- holds
    # (p = 0.013 and 0.017); FC passes (p = 0.997 and 0.90), so the Wilcoxon test is chosen.
    assert not c.shapiro["PD"].normal and c.shapiro["FC"].normal
    assert c.test == "wilcoxon" and c.reason.startswith("PD is not normal (Shapiro-Wilk W = 0.7")


def test_table_3_3_current_not_tested_in_source():
    # No test in the source. d = FC - PD = 12.6, 8.1, -1.9, 1.6, -1.4, 1.2: W- = 2 + 4 = 6,
    # P(W+ <= 6) = 14/64, p = 0.4375.
    fc, pd = load("table_3_3", "rms_current_mA")
    w = wilcoxon_signed_rank(fc, pd)
    assert (w.W, w.W_plus) == (6, 15) and w.p == 0.4375 and not w.significant


def test_table_3_4():
    fc, pd = load("table_3_4", "rms_deg")
    c = compare_paired(fc, pd, names=("FC", "PD"))
    assert c.wilcoxon.W == 0 and c.wilcoxon.p == 0.03125 and c.significant
    # "the RMS data from the two minute long trials are not normally distributed": holds for both
    # (FC p = 0.017, PD p = 0.028).
    assert not c.shapiro["FC"].normal and not c.shapiro["PD"].normal
    assert c.reason.startswith("FC and PD are not normal")
    # Footnote 3 calls "the RMS and SSRMS data" significantly different, but the "SSRMS" columns hold
    # RMS current (ERRATA), and those are not: d = 14.4, -0.7, -2.5, -1.2, 1.5, -3.8;
    # |d| ranks 0.7:1 1.2:2 1.5:3 2.5:4 3.8:5 14.4:6; W+ = 6 + 3 = 9, W- = 12; p = 54/64 (as Table 3.5).
    fc_i, pd_i = load("table_3_4", "rms_current_mA")
    wi = wilcoxon_signed_rank(fc_i, pd_i)
    assert (wi.W_plus, wi.W_minus) == (9, 12) and wi.p == 0.84375 and not wi.significant


def test_table_3_5():
    # d = FC - PD = -0.102, 0.001, -0.030, -0.002, 0.059, 0.009 (ERRATA: the last is 0.009).
    # |d| ranks: 0.001:1 0.002:2 0.009:3 0.030:4 0.059:5 0.102:6; W+ = 1 + 3 + 5 = 9, W- = 12, W = 9.
    # P(W+ <= 9) = 27/64 (counts of W+ = 0..9 for n = 6: 1 1 1 2 2 3 4 4 4 5); p = 54/64 = 0.84375.
    fc, pd = load("table_3_5", "final_fitness")
    c = compare_paired(fc, pd, names=("FC", "PD"))
    w = c.wilcoxon
    assert (w.W, w.W_plus, w.W_minus) == (9, 9, 12)
    assert w.p == 0.84375 and not w.significant and w.critical_value == 0
    # The text: "the terminal fatigue state estimates for the FC and PD controllers were not normally
    # distributed" -- NOT supported: Shapiro-Wilk p = 0.79 (FC) and 0.94 (PD). So the automatic
    # choice is the paired t-test, which agrees there is no difference (p = 0.64).
    assert c.shapiro["FC"].normal and c.shapiro["PD"].normal
    assert c.test == "t" and c.t_test.p == pytest.approx(0.639, abs=1e-3) and not c.significant
    assert compare_paired(fc, pd, names=("FC", "PD"), test="wilcoxon").test == "wilcoxon"


@pytest.mark.parametrize("table, metric, printed_fc, printed_pd, pd_as_printed", [
    ("table_3_2", "rms_deg", "3.93", "6.73", False),    # PD rows give 6.47 (not in ERRATA)
    ("table_3_2", "ssrms_deg", "3.82", "6.73", False),  # PD rows give 6.44
    ("table_3_3", "rms_current_mA", "41.4", "38.0", True),
    ("table_3_4", "rms_deg", "3.78", "9.05", True),     # ERRATA: 9.05 (printed 9.0)
    ("table_3_4", "rms_current_mA", "39.9", "38.6", True),
    ("table_3_5", "final_fitness", "0.635", "0.646", True),  # ERRATA: 0.646 (printed 0.605)
])
def test_csv_transcription_against_printed_means(table, metric, printed_fc, printed_pd, pd_as_printed):
    # a mean matches when it rounds to the printed one: within half a unit of its last digit
    def rounds_to(value, printed):
        return abs(value - float(printed)) <= 0.5 * 10.0 ** -len(printed.split(".")[1]) + 1e-9
    fc, pd = load(table, metric)
    assert rounds_to(fc.mean(), printed_fc)
    assert rounds_to(pd.mean(), printed_pd) == pd_as_printed


def test_comparison_as_dict_is_json_ready():
    fc, pd = load("table_3_2", "ssrms_deg")
    d = json.loads(json.dumps(compare_paired(fc, pd, names=("FC", "PD")).as_dict()))
    for key in ("test", "statistic", "p", "n", "critical_value", "significant", "shapiro", "reason", "alpha",
                "wilcoxon", "t_test"):
        assert key in d
    for key in ("W", "W_plus", "W_minus", "median_difference", "rank_biserial", "n_zero", "method"):
        assert key in d["wilcoxon"]
    assert d["test"] == "wilcoxon" and d["statistic"] == {"name": "W", "value": d["wilcoxon"]["W"]}
    assert d["shapiro"]["PD"]["normal"] is False and d["critical_value"] == 0 and d["n"] == 6
    forced = compare_paired(fc, pd, names=("FC", "PD"), test="t").as_dict()
    assert forced["test"] == "t" and forced["critical_value"] == pytest.approx(st.t.ppf(0.975, 5))
    ref = st.ttest_rel(fc, pd)
    assert forced["statistic"]["name"] == "t" and forced["statistic"]["value"] == pytest.approx(ref.statistic)
    assert forced["p"] == pytest.approx(ref.pvalue) and forced["t_test"]["t"] == forced["statistic"]["value"]
    assert forced["wilcoxon"]["W"] == d["wilcoxon"]["W"]          # the Wilcoxon test beside it, whole
    two = compare_paired([1.0, 2.0], [0.0, 0.5], names=("FC", "PD"))  # too few for Shapiro-Wilk
    assert two.test == "wilcoxon" and two.shapiro == {"FC": None, "PD": None}
    assert "normality cannot be checked" in two.reason
