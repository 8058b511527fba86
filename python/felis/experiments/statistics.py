"""Aggregate statistics across runs: the interquartile mean (IQM) and its bootstrap interval.

The field's way (Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical
Precipice", 2021, and their library rliable): the IQM of the runs, the mean of the middle half
(scipy's ``trim_mean`` cutting ``floor(n / 4)`` runs from each end, so three runs keep all three
and five keep the middle three), and a 95% percentile interval from a stratified bootstrap over
the runs (with one setting, the runs are resampled with replacement).

A censored run, one that never reached the level, counts as never reaching it: its value is
+inf, not its length. The IQM is then +inf ("not reached") when the middle half holds a censored
run, and finite, and exact, when the censored runs all fall in the trimmed top quarter; the
upper end of the interval is +inf ("not bounded") when more than 2.5% of the resamples hold a
censored run in their middle half. rliable and arch lack this piece (their interval
interpolates between resamples, which turns an infinite one into NaN), so the percentiles here
are numpy's, taken on the resamples without interpolation.

rliable imports arch, pandas and statsmodels (seconds on a loaded machine), so it is imported
inside the functions: ``import felis`` and the CLI start without it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CONFIDENCE",
    "RESAMPLES",
    "Estimate",
    "censored_values",
    "describe_method",
    "format_estimate",
    "format_value",
    "iqm",
    "iqm_interval",
    "ratio_interval",
]

RESAMPLES = 10_000
IQM_CUT = 0.25  # of the runs from each end: rliable's aggregate_iqm
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Estimate:
    """A statistic and its confidence interval [low, high]; +inf where not reached or not
    bounded, NaN where undefined (a ratio of two groups that both never reached the level)."""

    value: float
    low: float
    high: float


def censored_values(values: np.ndarray, censored: np.ndarray | None = None) -> np.ndarray:
    """The values as floats, +inf where `censored` (a run that never reached the level); a
    clear error for no runs or arrays of different lengths."""
    out = np.array(values, dtype=float).reshape(-1)
    if out.size == 0:
        raise ValueError("no runs: an aggregate over runs needs at least one")
    if censored is not None:
        mask = np.asarray(censored, dtype=bool).reshape(-1)
        if mask.shape != out.shape:
            raise ValueError(f"{out.size} values but {mask.size} censored flags: give one a run")
        out[mask] = math.inf
    if np.isnan(out).any():
        raise ValueError("a value is NaN: give each run's value, or mark the run censored")
    return out


def iqm(values: np.ndarray, censored: np.ndarray | None = None) -> float:
    """The interquartile mean of the runs (rliable's ``aggregate_iqm``), censored runs at +inf."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(censored_values(values, censored)))


def iqm_interval(
    values: np.ndarray,
    censored: np.ndarray | None = None,
    *,
    resamples: int = RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> Estimate:
    """The IQM of the runs and its percentile interval from a stratified bootstrap over the runs
    (rliable's ``StratifiedBootstrap``); the same `seed` gives the same interval."""
    from rliable import library, metrics

    _check_bootstrap(resamples, confidence)
    scores = censored_values(values, censored)[:, None]  # rliable's (runs, tasks): one task
    with _seeded(seed):
        resampled = [
            data[0][0] for data in library.StratifiedBootstrap(scores).bootstrap(resamples)
        ]
    low, high = _percentiles(_iqms(resampled), confidence)
    return Estimate(float(metrics.aggregate_iqm(scores)), low, high)


def ratio_interval(
    numerator: np.ndarray,
    numerator_censored: np.ndarray | None,
    denominator: np.ndarray,
    denominator_censored: np.ndarray | None,
    *,
    resamples: int = RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> Estimate:
    """IQM(numerator) / IQM(denominator), e.g. the speed-up of a setting against the baseline
    (the baseline's robot hours over the setting's), with a percentile interval from resampling
    each group of runs on its own (rliable's ``StratifiedIndependentBootstrap``).

    A group whose IQM is +inf (not reached) makes the ratio +inf as the numerator (the baseline
    never reached the level), 0 as the denominator, and undefined (NaN) when both are +inf. A
    resample with an undefined ratio widens the interval both ways: it counts as 0 for the lower
    end and +inf for the upper."""
    from rliable import library

    _check_bootstrap(resamples, confidence)
    a = censored_values(numerator, numerator_censored)[:, None]
    b = censored_values(denominator, denominator_censored)[:, None]
    with _seeded(seed):
        pairs = [
            data[0] for data in library.StratifiedIndependentBootstrap(a, b).bootstrap(resamples)
        ]
    with np.errstate(invalid="ignore"):  # inf / inf: NaN on purpose, handled below
        draws = _iqms([x for x, _ in pairs]) / _iqms([y for _, y in pairs])
        value = float(iqm(a) / iqm(b))
    undefined = np.isnan(draws)
    low, _ = _percentiles(np.where(undefined, 0.0, draws), confidence)
    _, high = _percentiles(np.where(undefined, math.inf, draws), confidence)
    return Estimate(value, low, high)


def describe_method(resamples: int = RESAMPLES, confidence: float = CONFIDENCE) -> str:
    """The sentences under a table of these estimates: what the IQM is, how censored runs
    count, and what the interval is."""
    return (
        "IQM: the interquartile mean over the runs, the mean of their middle half (floor(n/4) "
        "runs cut from each end, so three runs give their plain mean). A run that never reached "
        "the level counts as never reaching it (+inf), not as reaching it at its length: an IQM "
        'is "not reached" when the middle half holds such a run, and an end of an interval that '
        f'such runs leave open reads "not bounded". [{confidence:.0%} CI]: the '
        f"{confidence:.0%} percentile interval of a stratified bootstrap over the runs "
        f"({resamples:,} resamples); a speed-up is the baseline's IQM over the setting's, each "
        "group resampled on its own."
    )


def format_value(value: float, spec: str = ".2f", infinite: str = "not reached") -> str:
    """`value` with `spec`; +inf reads `infinite`, NaN "undefined"."""
    if math.isnan(value):
        return "undefined"
    return infinite if math.isinf(value) else format(value, spec)


def format_estimate(
    estimate: Estimate, spec: str = ".2f", *, infinite_value: str = "not reached"
) -> str:
    """``value [low, high]`` with `spec` for the numbers: a +inf value reads `infinite_value`,
    a +inf end of the interval "not bounded", and an estimate whose every resample is +inf
    (all runs censored) just `infinite_value`."""
    if math.isinf(estimate.value) and math.isinf(estimate.low):
        return infinite_value
    low, high = (format_value(x, spec, "not bounded") for x in (estimate.low, estimate.high))
    return f"{format_value(estimate.value, spec, infinite_value)} [{low}, {high}]"


def _iqms(resampled: list[np.ndarray]) -> np.ndarray:
    # The IQM of each resample at once with scipy's trim_mean, which rliable's aggregate_iqm
    # calls on one resample at a time (about a millisecond a call: ten seconds a table row).
    from scipy import stats

    return np.asarray(stats.trim_mean(np.stack(resampled)[..., 0], IQM_CUT, axis=1))


def _percentiles(draws: np.ndarray, confidence: float) -> tuple[float, float]:
    # The inverse of the resamples' empirical distribution, no interpolation: an interpolated
    # percentile between a finite and an infinite resample is NaN in numpy (and so in arch's
    # conf_int, which rliable uses), where the end of the interval is simply not bounded.
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(draws, [tail, 1.0 - tail], method="inverted_cdf")
    return float(low), float(high)


def _check_bootstrap(resamples: int, confidence: float) -> None:
    if resamples < 1:
        raise ValueError(f"{resamples} resamples: a bootstrap needs at least one, e.g. 10000")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence {confidence} is not between 0 and 1, e.g. 0.95")


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    # rliable 1.2.0's bootstraps draw their indices from numpy's global generator whatever
    # random_state they are given (update_indices calls np.random.choice), so the seed goes
    # there (the legacy generator, hence the noqa), and the caller's global state is put back.
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002
