"""The ISA-18.2 / IEC 62682 alarm lifecycle: a small state machine, no I/O.

States: ``normal``, ``unacknowledged`` (active, not acknowledged), ``acknowledged`` (active,
acknowledged), ``rtn_unacknowledged`` (returned to normal, not acknowledged), ``shelved``,
``suppressed`` (by design: its inputs are bad), ``out_of_service``.

The condition (is the process outside the limit?) is judged by the rules with on-delay,
off-delay and deadband already applied; this machine only turns condition changes and operator
actions into transitions. Every transition names its event, which the journal and the webhooks
carry.

Shelving, checked against ANSI/ISA-18.2-2016 (the alarm state transition diagram: shelved,
suppressed-by-design and out-of-service alarms return to *normal*, and are re-evaluated there)
and IEC 62682:2014, which has the same diagram: a manual unshelve and a shelve expiry do the
same thing. An alarm whose condition is still active when it leaves the shelf is annunciated
again as a new alarm, *unacknowledged* (its activation time is the moment it left the shelf);
one whose condition has gone is *normal*, with nothing to acknowledge (a return to normal
while shelved needs no acknowledgement). Shelving drops a pending acknowledgement. One-shot
shelving (OPC UA Part 9, ShelvedStateMachineType ``OneShotShelve``) holds an alarm for its
current activation, or if inactive its next one, and clears itself when the alarm returns to
normal: the engine unshelves it then (:func:`unhide`, which finds it inactive: *normal*).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

NORMAL = "normal"
UNACK = "unacknowledged"
ACKED = "acknowledged"
RTN_UNACK = "rtn_unacknowledged"
SHELVED = "shelved"
SUPPRESSED = "suppressed"
OUT_OF_SERVICE = "out_of_service"

STATES = (NORMAL, UNACK, ACKED, RTN_UNACK, SHELVED, SUPPRESSED, OUT_OF_SERVICE)
ANNUNCIATED = (UNACK, ACKED, RTN_UNACK)
"""States shown to the operator as an alarm"""


@dataclass(frozen=True, slots=True)
class Alarm:
    """The lifecycle state of one rule on one feeder."""

    state: str = NORMAL
    active: bool = False
    """The condition is active (after on/off delays)"""
    activated_us: int | None = None
    """When the current activation began (event time) [µs]"""
    acked_us: int | None = None
    """When the current activation was acknowledged [µs]"""


@dataclass(frozen=True, slots=True)
class Transition:
    event: str
    alarm: Alarm


def on_condition(alarm: Alarm, active: bool, at_us: int) -> Transition | None:
    """The condition became active or inactive at ``at_us``."""
    if active == alarm.active:
        return None
    changed = replace(alarm, active=active)
    if alarm.state in (SHELVED, SUPPRESSED, OUT_OF_SERVICE):
        return Transition("condition_changed_hidden", changed)  # tracked, not annunciated
    if active:
        return Transition("activated", replace(changed, state=UNACK, activated_us=at_us,
                                               acked_us=None))
    if alarm.state == ACKED:
        return Transition("cleared", replace(changed, state=NORMAL))
    return Transition("returned_to_normal", replace(changed, state=RTN_UNACK))


def acknowledge(alarm: Alarm, at_us: int) -> Transition | None:
    """An operator acknowledged the alarm (only an unacknowledged one can be)."""
    if alarm.state == UNACK:
        return Transition("acknowledged", replace(alarm, state=ACKED, acked_us=at_us))
    if alarm.state == RTN_UNACK:
        return Transition("acknowledged", replace(alarm, state=NORMAL, acked_us=at_us))
    return None


def re_alarm(alarm: Alarm, at_us: int, re_alarm_us: int) -> Transition | None:
    """An acknowledged alarm still active after the re-alarm time annunciates again."""
    if (re_alarm_us > 0 and alarm.state == ACKED and alarm.acked_us is not None
            and at_us - alarm.acked_us >= re_alarm_us):
        return Transition("re_alarm", replace(alarm, state=UNACK, acked_us=None))
    return None


def hide(alarm: Alarm, state: str) -> Transition | None:
    """Shelve, suppress by design or take out of service (state is one of those three)."""
    if alarm.state == state:
        return None
    if alarm.state == OUT_OF_SERVICE and state != OUT_OF_SERVICE:
        return None  # out of service wins until returned to service
    event = {SHELVED: "shelved", SUPPRESSED: "suppressed", OUT_OF_SERVICE: "out_of_service"}[state]
    return Transition(event, replace(alarm, state=state, acked_us=None))


def unhide(alarm: Alarm, from_state: str, at_us: int) -> Transition | None:
    """Leave ``from_state`` (unshelve, unsuppress, return to service): annunciate what is."""
    if alarm.state != from_state:
        return None
    event = {SHELVED: "unshelved", SUPPRESSED: "unsuppressed", OUT_OF_SERVICE: "in_service"}[
        from_state]
    if alarm.active:
        return Transition(event, replace(alarm, state=UNACK, activated_us=at_us, acked_us=None))
    return Transition(event, replace(alarm, state=NORMAL))
