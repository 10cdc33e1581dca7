"""Operator actions on alarms: acknowledge, shelve, unshelve, out of service, in service."""

from __future__ import annotations

from sqlalchemy.orm import Session

from core.clock import now_us
from service.alarms import lifecycle
from service.alarms.engine import FeederAlarms
from service.alarms.rules import DEFAULT_RULES
from service.errors import ConflictError, NotFoundError
from service.feeders import get_feeder


def _alarms(session: Session, feeder_id: int, rule: str) -> FeederAlarms:
    if rule not in DEFAULT_RULES:
        raise NotFoundError("alarm rule", rule)
    return FeederAlarms.load(session, get_feeder(session, feeder_id))


def acknowledge(session: Session, feeder_id: int, rule: str, actor: str, comment: str) -> None:
    alarms = _alarms(session, feeder_id, rule)
    at = now_us()
    transition = lifecycle.acknowledge(alarms.lifecycle_of(rule), at)
    if transition is None:
        raise ConflictError(f"alarm {rule} on feeder {feeder_id} is not unacknowledged")
    alarms.apply(rule, transition, at, actor, message=comment or "acknowledged")


def shelve(session: Session, feeder_id: int, rule: str, actor: str, reason: str,
           duration_s: float) -> None:
    alarms = _alarms(session, feeder_id, rule)
    at = now_us()
    transition = lifecycle.hide(alarms.lifecycle_of(rule), lifecycle.SHELVED)
    if transition is None:
        raise ConflictError(f"alarm {rule} on feeder {feeder_id} cannot be shelved now")
    row = alarms.row(rule, at)
    row.shelved_until_us, row.shelved_by, row.shelve_reason = (at + int(duration_s * 1e6),
                                                               actor, reason)
    alarms.apply(rule, transition, at, actor, message=f"shelved: {reason}")


def unshelve(session: Session, feeder_id: int, rule: str, actor: str) -> None:
    alarms = _alarms(session, feeder_id, rule)
    at = now_us()
    transition = lifecycle.unhide(alarms.lifecycle_of(rule), lifecycle.SHELVED, at)
    if transition is None:
        raise ConflictError(f"alarm {rule} on feeder {feeder_id} is not shelved")
    row = alarms.row(rule, at)
    row.shelved_until_us = row.shelved_by = row.shelve_reason = None
    alarms.apply(rule, transition, at, actor, message="unshelved")


def set_in_service(session: Session, feeder_id: int, rule: str, actor: str, in_service: bool,
                   reason: str) -> None:
    alarms = _alarms(session, feeder_id, rule)
    at = now_us()
    current = alarms.lifecycle_of(rule)
    transition = (lifecycle.unhide(current, lifecycle.OUT_OF_SERVICE, at) if in_service
                  else lifecycle.hide(current, lifecycle.OUT_OF_SERVICE))
    if transition is None:
        raise ConflictError(f"alarm {rule} on feeder {feeder_id} is already "
                            f"{'in' if in_service else 'out of'} service")
    alarms.row(rule, at).out_of_service = not in_service
    alarms.apply(rule, transition, at, actor, message=reason or transition.event)
