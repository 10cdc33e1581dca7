"""The feeder's own healthy variability: its calibration k and its learned band (pure, no I/O).

**The ratio.** r = mean measured screw torque / (model torque per Pa × mean reactor pressure)
over a bucket. The model overpredicts torque (up to 10× in the thesis, see MODEL_NOTES), so r
is well below 1, and it is the feeder's own: every model-based alarm is relative to it.

**The calibration.** k = median r over the 10 s buckets of a healthy window, spread =
1.4826 × MAD(r) / k (:func:`fit_ratios`): robust to the odd bad bucket. The expected torque is
k × model torque per Pa × reactor pressure.

**The band.** Material varies (a few degrees of internal friction move the model's torque by
tens of per cent over tens of minutes), which one calibration window cannot know. The band is
learned from the feeder's own healthy history, continuously, in event time
(:class:`BandLearner`):

- the ratio is smoothed over :data:`SMOOTH_S` buckets;
- a bucket is *offered* only if it is clean: the screw ran throughout, not within
  :data:`STARTUP_S` of a start or :data:`FEEDSTOCK_SETTLE_S` of a feedstock change, no process
  alarm active or pending, no model rule suppressed; and only if it lies inside the band in
  force (the evaluator decides both);
- **the guard** against learning a developing fault (which raises the ratio and keeps raising
  it, where healthy material wanders back): an offered bucket is *held* for :data:`HOLD_S`;
  held buckets are learned only while the latest ratio is back inside the learned 5–95 % core
  (while it sits out in a tail they wait, at most :data:`MAX_HELD_S`); and every held bucket is
  dropped when a process alarm activates. A fault that leaves the core is thus caught by its
  alarm before the minutes that led up to it enter the band; one too slow for that can only
  add buckets that looked like the healthy core, and the band never passes its ceiling;
- the learned history is the last :data:`LEARN_WINDOW_S`; in log space the band reaches from
  its median past its :data:`Q_LOW` and :data:`Q_HIGH` quantiles by :data:`EXTRAPOLATE` times
  their distance from the median (:func:`band_limits`): for a log-normal ratio ± 4.5 σ, while
  the 5 % and 95 % quantiles are well estimated from hours of correlated data, and each side
  keeps the distribution's own skew;
- until :data:`LEARN_TIME_S` of healthy buckets are learned, the band is *provisional*:
  c ÷ f … c × f around the median c of what is learned so far (k until
  :data:`CENTRE_AFTER_S` is), f = max(:data:`PROVISIONAL_FACTOR`, 1 + 3 × spread): wide, and
  following the material, because k from one window sits wherever the material happened to be
  then;
- the band never lies inside k × (1 ± floor) (the rules' ``limit``) and never reaches past
  k × (1 − :data:`CEILING_BELOW`) … k × (1 + :data:`CEILING_ABOVE`);
- an admin may freeze it (learning stops), reset it (history dropped, provisional again) or
  override it (lower and upper set by hand, until cleared).

>>> fit_ratios([0.30, 0.31, 0.29, 0.30, 0.32, 0.30])
Fit(k=0.3, spread=0.0247..., samples=6)
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

CALIBRATION_BUCKET_S = 10.0
"""Bucket of a calibration, the API's default [s]"""
MIN_BUCKETS = 5
"""Fewest buckets with both torque and reactor pressure a calibration accepts"""
MAD_TO_SIGMA = 1.4826
"""Median absolute deviation → standard deviation of a normal distribution [-]"""
BAND_Z = 3.0
"""Half-width of the provisional band in calibration spreads [-]"""

SMOOTH_S = 60.0
"""Bucket over which the learner smooths the ratio [s]"""
LEARN_WINDOW_S = 24 * 3600.0
"""History the learned band is taken over [s]"""
LEARN_TIME_S = 6 * 3600.0
"""Healthy buckets needed before the band is learned rather than provisional [s]"""
HOLD_S = 30 * 60.0
"""How long an offered bucket waits before it is learned; a process alarm drops it [s]"""
MAX_HELD_S = 3 * 3600.0
"""Held buckets older than this are dropped unlearned (the ratio stayed out of the core) [s]"""
STARTUP_S = 600.0
"""Buckets this soon after the screw starts are not offered [s]"""
FEEDSTOCK_SETTLE_S = 600.0
"""Buckets this soon after a feedstock change are not offered [s]"""
Q_LOW = 0.05
"""Lower quantile of the learned ratios the band is extrapolated from [-]"""
Q_HIGH = 0.95
"""Upper quantile [-]"""
EXTRAPOLATE = 4.5 / 1.6449
"""The band's distance from the median in log space, in (median − quantile) distances: the
5 % / 95 % quantiles of a normal distribution lie 1.645 σ out, so the band lies 4.5 σ out [-]"""
PROVISIONAL_FACTOR = 1.7
"""The band before it is learned: its centre ÷ this … its centre × this [-]"""
CENTRE_AFTER_S = 1800.0
"""The provisional band is centred on the median learned so far once this much is learned [s]"""
CEILING_ABOVE = 1.0
"""The band's top never exceeds k × (1 + this) [-]"""
CEILING_BELOW = 0.6
"""The band's bottom never falls below k × (1 − this) [-]"""

SMOOTH_US = int(SMOOTH_S * 1e6)
MODES = ("provisional", "learned", "frozen", "override")


@dataclass(frozen=True, slots=True)
class Fit:
    """A calibration: k = median measured / model torque over buckets, with its spread."""

    k: float
    """Measured / model torque [-]"""
    spread: float
    """1.4826 × MAD of the ratio, relative to k [-]"""
    samples: int
    """Buckets the median was taken over"""


def ratio_of(torque_nm: float, pressure_pa: float, torque_per_pa: float | None) -> float | None:
    """Measured / model torque for mean torque [N·m] and mean reactor pressure [Pa] (None where
    the model predicts nothing to compare with)."""
    if torque_per_pa is None:
        return None
    predicted = torque_per_pa * pressure_pa
    if not (predicted > 0 and torque_nm > 0 and math.isfinite(predicted)):
        return None
    return torque_nm / predicted


def fit_ratios(ratios: Sequence[float]) -> Fit | None:
    """k and spread from bucket ratios (None: fewer than :data:`MIN_BUCKETS`)."""
    if len(ratios) < MIN_BUCKETS:
        return None
    k = statistics.median(ratios)
    spread = MAD_TO_SIGMA * statistics.median(abs(r - k) for r in ratios) / k
    return Fit(k, spread, len(ratios))


@dataclass(slots=True)
class Bucket:
    """Running sums of torque and reactor pressure over one bucket of event time."""

    start_us: int
    torque_sum: float = 0.0
    torque_n: int = 0
    pressure_sum: float = 0.0
    pressure_n: int = 0

    def add(self, torque: bool, value: float) -> None:
        """A torque (else a reactor-pressure) reading."""
        if torque:
            self.torque_sum += value
            self.torque_n += 1
        else:
            self.pressure_sum += value
            self.pressure_n += 1

    def ratio(self, torque_per_pa: float | None) -> float | None:
        if not (self.torque_n and self.pressure_n):
            return None
        return ratio_of(self.torque_sum / self.torque_n, self.pressure_sum / self.pressure_n,
                        torque_per_pa)

    def dump(self) -> list[float]:
        return [self.start_us, self.torque_sum, self.torque_n, self.pressure_sum,
                self.pressure_n]

    @classmethod
    def load(cls, data: Sequence[float]) -> Bucket:
        return cls(int(data[0]), float(data[1]), int(data[2]), float(data[3]), int(data[4]))


def quantile(ordered: Sequence[float], q: float) -> float:
    """The ``q`` quantile of sorted values, linear between closest ranks (numpy's default).

    >>> quantile([1.0, 2.0, 3.0, 4.0], 0.5)
    2.5
    """
    position = q * (len(ordered) - 1)
    low = math.floor(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


@dataclass(frozen=True, slots=True)
class BandStats:
    """How the band was learned: the quantiles of the learned raw ratios r over a window."""

    samples: int
    """Learned buckets of :data:`SMOOTH_S`"""
    learned: bool
    """At least :data:`LEARN_TIME_S` of them: the band is learned, not provisional"""
    q_low: float
    """:data:`Q_LOW` quantile of r [-]"""
    median: float
    q_high: float
    """:data:`Q_HIGH` quantile of r [-]"""
    window_start_us: int
    """Start of the oldest learned bucket [µs]"""
    window_end_us: int
    """End of the newest learned bucket [µs]"""


def band_stats(history: Sequence[tuple[int, float]]) -> BandStats | None:
    """Quantiles of learned (bucket start, r) pairs; None before :data:`CENTRE_AFTER_S`."""
    if len(history) * SMOOTH_S < CENTRE_AFTER_S:
        return None
    ordered = sorted(r for _, r in history)
    return BandStats(len(ordered), len(ordered) * SMOOTH_S >= LEARN_TIME_S,
                     quantile(ordered, Q_LOW), quantile(ordered, 0.5),
                     quantile(ordered, Q_HIGH), history[0][0], history[-1][0] + SMOOTH_US)


@dataclass(frozen=True, slots=True)
class Limits:
    """The band in force, relative to k: the expected torque times ``lower`` … ``upper``."""

    lower: float
    upper: float
    mode: str
    """provisional, learned, frozen or override"""


def band_limits(stats: BandStats | None, k: float, spread: float, floor_above: float,
                floor_below: float, *, frozen: bool = False,
                override: tuple[float, float] | None = None) -> Limits:
    """The band relative to k from what was learned (pure; see the module docstring).

    >>> band_limits(None, 0.3, 0.01, 0.1, 0.1)
    Limits(lower=0.588..., upper=1.7, mode='provisional')
    """
    if override is not None:
        return Limits(override[0], override[1], "override")
    if stats is None or not stats.learned:
        factor = max(PROVISIONAL_FACTOR, 1.0 + BAND_Z * spread)
        centre = stats.median / k if stats else 1.0
        lower, upper, mode = centre / factor, centre * factor, "provisional"
    else:
        centre = math.log(stats.median)
        lower = math.exp(centre - EXTRAPOLATE * (centre - math.log(stats.q_low))) / k
        upper = math.exp(centre + EXTRAPOLATE * (math.log(stats.q_high) - centre)) / k
        mode = "frozen" if frozen else "learned"
    upper = min(max(upper, 1.0 + floor_above), 1.0 + CEILING_ABOVE)
    lower = max(min(lower, 1.0 - floor_below), 1.0 - CEILING_BELOW)
    return Limits(lower, upper, mode)


@dataclass
class BandLearner:
    """A feeder's band learning, in event time; JSON-serialisable (:meth:`dump`)."""

    history: list[tuple[int, float]] = field(default_factory=list)
    """Learned (bucket start [µs], r), oldest first, within :data:`LEARN_WINDOW_S`"""
    held: list[tuple[int, float]] = field(default_factory=list)
    """Offered buckets waiting :data:`HOLD_S`"""
    frozen: bool = False
    override: tuple[float, float] | None = None
    """(lower, upper) relative to k, set by an admin"""
    stats: BandStats | None = None
    version: int = 0
    """Counts changes of what the band depends on (stats, freeze, override)"""

    def offer(self, start_us: int, ratio: float) -> None:
        """A clean bucket inside the band: hold it (nothing is learned while frozen)."""
        if not self.frozen:
            self.held.append((start_us, ratio))

    def purge(self) -> None:
        """A process alarm activated: the held buckets may be its onset; drop them."""
        self.held.clear()

    def advance(self, now_us: int, latest: float | None = None) -> bool:
        """Learn the held buckets that have waited long enough, if the ``latest`` ratio is back
        in the learned core; True if the stats changed."""
        stale_us = now_us - int(MAX_HELD_S * 1e6)
        while self.held and self.held[0][0] < stale_us:
            self.held.pop(0)
        stats = self.stats
        if (stats is not None and stats.learned and latest is not None
                and not stats.q_low <= latest <= stats.q_high):
            return False
        hold_us = SMOOTH_US + int(HOLD_S * 1e6)
        moved = 0
        while self.held and self.held[0][0] + hold_us <= now_us:
            self.history.append(self.held.pop(0))
            moved += 1
        if not moved:
            return False
        horizon = now_us - int(LEARN_WINDOW_S * 1e6)
        drop = 0
        while drop < len(self.history) and self.history[drop][0] < horizon:
            drop += 1
        del self.history[:drop]
        self.stats = band_stats(self.history)
        self.version += 1
        return True

    def reset(self) -> None:
        self.history.clear()
        self.held.clear()
        self.stats = None
        self.version += 1

    def set_frozen(self, frozen: bool) -> None:
        self.frozen = frozen
        if frozen:
            self.held.clear()
        self.version += 1

    def set_override(self, override: tuple[float, float] | None) -> None:
        self.override = override
        self.version += 1

    def dump(self) -> dict[str, Any]:
        return {"history": self.history, "held": self.held, "frozen": self.frozen,
                "override": self.override, "version": self.version}

    @classmethod
    def load(cls, data: Mapping[str, Any] | None) -> BandLearner:
        if not data:
            return cls()
        history = [(int(t), float(r)) for t, r in data["history"]]
        override = data.get("override")
        return cls(history, [(int(t), float(r)) for t, r in data["held"]], bool(data["frozen"]),
                   (float(override[0]), float(override[1])) if override else None,
                   band_stats(history), int(data.get("version", 0)))
