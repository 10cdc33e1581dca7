"""The debounce every rule's raw verdict goes through: deadband, on-delay, off-delay (pure).

A rule's judge compares a value with a limit at one instant. :func:`hysteresis` turns that into
two verdicts, *tripped* (the condition holds) and *cleared* (the value is back past the limit by
the deadband), and :func:`debounce` turns the verdict that matters for the alarm's current
condition into the debounced condition, with its pending timer:

- an inactive condition becomes active once *tripped* has held without a break for the
  on-delay; an active one becomes inactive once *cleared* has held for the off-delay;
- a verdict that agrees with the condition, or one the rule cannot give (``None``), empties the
  pending timer.

Times are the clock the rule is judged by (event time for every rule but staleness). Calling
:func:`debounce` again with the same verdict before the delay has passed changes nothing, so it
may be called once per judgement or only where the verdict changes and at the deadline (what a
vectorised evaluation over a batch's arrays would do), with the same result.

>>> hysteresis(105.0, 100.0, 0.05, above=True)
(True, False)
>>> hysteresis(96.0, 100.0, 0.05, above=True)
(False, False)
>>> debounce(False, None, True, 10_000_000, 2.0, 5.0)    # tripped: the on-delay starts
(False, 10000000)
>>> debounce(False, 10_000_000, True, 12_000_000, 2.0, 5.0)  # held 2 s: active
(True, None)
"""

from __future__ import annotations


def hysteresis(value: float, limit: float, deadband: float, above: bool) -> tuple[bool, bool]:
    """(tripped, cleared) of ``value`` against ``limit`` with a ``deadband`` [fraction of the
    limit]: above a high limit trips, below limit × (1 − deadband) clears (mirrored for a low
    limit)."""
    if above:
        return value > limit, value < limit * (1.0 - deadband)
    return value < limit, value > limit * (1.0 + deadband)


def wanted(active: bool, tripped: bool | None, cleared: bool | None) -> bool | None:
    """The condition the verdict asks for: an inactive alarm listens to *tripped*, an active one
    to *cleared* (None: the rule cannot judge now)."""
    if not active:
        return tripped
    return None if cleared is None else not cleared


def debounce(active: bool, pending_since_us: int | None, wants: bool | None, now_us: int,
             on_delay_s: float, off_delay_s: float) -> tuple[bool, int | None]:
    """The debounced condition and its pending timer after one verdict at ``now_us`` [µs].

    ``wants`` is :func:`wanted`'s answer; the timer is when the verdict began to disagree with
    the condition [µs] (None: it agrees). Delays are [s]."""
    if wants is None or wants == active:
        return active, None
    since_us = now_us if pending_since_us is None else pending_since_us
    delay_s = on_delay_s if wants else off_delay_s
    if now_us - since_us < delay_s * 1e6:
        return active, since_us
    return wants, None
