"""The IQM and its bootstrap intervals across runs, censored runs included."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from felis.experiments.statistics import (
    Estimate,
    describe_method,
    format_estimate,
    format_value,
    iqm,
    iqm_interval,
    ratio_interval,
)

FEW = 2000  # resamples: enough for stable bounds here, quick to test


def direct_iqm(values: np.ndarray) -> float:
    """The definition: sort, cut floor(n/4) from each end, average the rest."""
    ordered = np.sort(values)
    cut = len(values) // 4
    return float(ordered[cut : len(values) - cut].mean())


@pytest.mark.parametrize("n", range(1, 14))
def test_iqm_is_the_mean_of_the_middle_half(n: int) -> None:
    values = np.random.default_rng(n).lognormal(size=n)
    assert iqm(values) == pytest.approx(direct_iqm(values))


def test_iqm_cuts_floor_n_over_4_from_each_end() -> None:
    assert iqm(np.array([1.0, 2.0, 30.0])) == pytest.approx(11.0)  # three runs: all kept
    assert iqm(np.array([1.0, 2.0, 3.0, 4.0, 100.0])) == pytest.approx(3.0)  # five: middle 3
    assert iqm(np.array([0.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0])) == pytest.approx(4.0)  # 7: 5
    assert iqm(np.array([-50.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0])) == pytest.approx(3.5)


def test_the_interval_holds_the_iqm_and_narrows_with_more_runs() -> None:
    rng = np.random.default_rng(7)
    few, many = rng.lognormal(size=5), rng.lognormal(size=80)
    small, large = iqm_interval(few, resamples=FEW), iqm_interval(many, resamples=FEW)
    for values, e in ((few, small), (many, large)):
        assert e.value == pytest.approx(direct_iqm(values))
        assert e.low < e.value < e.high
    assert large.high - large.low < 0.5 * (small.high - small.low)


def test_the_interval_is_the_percentiles_of_rliables_resampled_iqms() -> None:
    from rliable import library, metrics

    values = np.random.default_rng(3).lognormal(size=9)
    np.random.seed(11)  # noqa: NPY002 -- rliable draws from the global generator
    draws = library.StratifiedBootstrap(values[:, None]).apply(metrics.aggregate_iqm, 500)
    low, high = np.quantile(draws, [0.025, 0.975], method="inverted_cdf")
    e = iqm_interval(values, resamples=500, seed=11)
    assert (e.low, e.high) == (pytest.approx(low), pytest.approx(high))


def test_a_seed_reproduces_the_interval_and_leaves_numpys_global_state() -> None:
    values = np.random.default_rng(5).lognormal(size=7)
    np.random.seed(1)  # noqa: NPY002
    expected_next = np.random.random()  # noqa: NPY002
    np.random.seed(1)  # noqa: NPY002
    first = iqm_interval(values, resamples=FEW, seed=4)
    assert np.random.random() == expected_next  # noqa: NPY002
    assert iqm_interval(values, resamples=FEW, seed=4) == first
    assert iqm_interval(values, resamples=FEW, seed=5) != first


def test_a_censored_run_counts_as_never_reaching_the_level() -> None:
    # Four runs reached the level; the fifth ran 7 hours without reaching it.
    hours = np.array([1.0, 1.2, 1.4, 1.6, 7.0])
    censored = np.array([False, False, False, False, True])
    new = iqm_interval(hours, censored, resamples=FEW)
    old = iqm_interval(hours, resamples=FEW)  # as if it had reached the level at 7 hours
    # in the trimmed top quarter, the censored run leaves the IQM exact
    assert new.value == pytest.approx(1.4) == old.value
    # but the resamples that draw it twice or more hold it in their middle half (26% of them)
    assert old.high <= 7.0 and math.isinf(new.high)
    assert new.low == old.low
    assert format_estimate(new) == f"1.40 [{new.low:.2f}, not bounded]"


def test_a_censored_run_in_the_middle_half_leaves_the_iqm_not_reached() -> None:
    hours = np.array([1.0, 1.2, 1.4, 5.0, 5.0])
    e = iqm_interval(hours, np.array([False, False, False, True, True]), resamples=FEW)
    assert math.isinf(e.value) and math.isfinite(e.low) and math.isinf(e.high)
    assert format_estimate(e).startswith("not reached [") and "not bounded]" in format_estimate(e)


def test_all_censored_is_not_reached() -> None:
    e = iqm_interval(np.array([5.0, 5.0, 7.0]), np.ones(3, dtype=bool), resamples=FEW)
    assert math.isinf(e.value) and math.isinf(e.low)
    assert format_estimate(e) == "not reached"


def test_the_speed_up_is_the_ratio_of_iqms_resampled_group_by_group() -> None:
    fast = np.array([4.0, 5.0, 6.0, 5.5, 4.5])
    slow = np.array([40.0, 42.0, 44.0, 41.0, 43.0, 45.0, 39.0, 42.5, 41.5, 42.0])
    r = ratio_interval(slow, None, fast, None, resamples=FEW)
    assert r.value == pytest.approx(iqm(slow) / iqm(fast))
    assert 6.0 < r.low < r.value < r.high < 11.0
    # a setting that never reached the level: a speed-up of 0; a baseline that never did: +inf
    never = np.ones(5, dtype=bool)
    assert ratio_interval(slow, None, fast, never, resamples=FEW) == Estimate(0.0, 0.0, 0.0)
    unbounded = ratio_interval(slow, np.ones(10, dtype=bool), fast, None, resamples=FEW)
    assert math.isinf(unbounded.value) and math.isinf(unbounded.low)
    assert format_estimate(unbounded, infinite_value="not bounded") == "not bounded"


def test_a_speed_up_between_two_censored_groups_is_undefined_and_unbounded() -> None:
    hours = np.array([1.0, 1.2, 1.4, 1.6, 7.0])
    one = np.array([False, False, False, False, True])
    r = ratio_interval(hours, one, hours, one, resamples=FEW)
    # the IQMs are equal, but resamples drawing the censored run into both middles say nothing
    assert r.value == pytest.approx(1.0) and r.low < 1.0 and math.isinf(r.high)
    both = ratio_interval(hours, np.ones(5, dtype=bool), hours, np.ones(5, dtype=bool))
    assert math.isnan(both.value) and format_value(both.value) == "undefined"
    assert both.low == 0.0 and math.isinf(both.high)


def test_bad_input_is_refused_with_what_to_do() -> None:
    with pytest.raises(ValueError, match="at least one"):
        iqm(np.array([]))
    with pytest.raises(ValueError, match="3 values but 2 censored flags"):
        iqm(np.ones(3), np.zeros(2, dtype=bool))
    with pytest.raises(ValueError, match="NaN"):
        iqm(np.array([1.0, math.nan]))
    with pytest.raises(ValueError, match="between 0 and 1"):
        iqm_interval(np.ones(3), confidence=95.0, resamples=10)
    with pytest.raises(ValueError, match="at least one"):
        ratio_interval(np.ones(3), None, np.ones(3), None, resamples=0)


def test_the_method_is_described_with_its_censoring_rule() -> None:
    text = describe_method(resamples=1234)
    assert "[90% CI]: the 90% percentile" in describe_method(confidence=0.9)
    assert "never reaching it (+inf), not as reaching it at its length" in text
    assert "stratified bootstrap over the runs (1,234 resamples)" in text
    assert "95% percentile interval" in text and "floor(n/4)" in text


def test_the_cli_starts_without_rliable() -> None:
    code = "import sys, felis.cli; print(sorted({'rliable', 'arch', 'scipy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
