"""Operator actions on alarms: acknowledge, comment, shelve (timed or one-shot), unshelve, out of
service, in service. Each is stamped with the server's clock (an operator acts in wall time) and
leaves the alarm's condition message as it was: the operator's words go to the journal."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from core.clock import now_us
from service.alarms import lifecycle
from service.alarms.engine import FeederAlarms, locked_state
from service.alarms.queries import journal_public
from service.alarms.rules import RULESET
from service.errors import ConflictError, FieldProblem, InvalidInputError, NotFoundError
from service.feeders import get_feeder
from service.schemas import JournalEntryPublic
from service.tables import FeederRow

ONE_SHOT_MAX_S = 7 * 86400.0
"""A one-shot shelve without a duration still ends after this long [s]"""


def _alarms(session: Session, feeder_id: int, rule: str) -> FeederAlarms:
    """The feeder's alarms, under its rule-state lock: an action and a batch changing the same
    alarm take turns (and an action's write of an alarm row, which moves the feeder's
    ``context_version``, never waits on a batch that waits on it)."""
    if rule not in RULESET.rules:
        raise NotFoundError("alarm rule", rule)
    feeder = get_feeder(session, feeder_id)
    if session.get_bind().dialect.name == "postgresql":  # the feeder before its rule state, as
        # a batch takes them: a delete of the feeder (which locks it first) waits, or this does
        session.execute(select(FeederRow.id).where(FeederRow.id == feeder_id)
                        .with_for_update(read=True, key_share=True))
    locked_state(session, feeder_id, now_us())
    return FeederAlarms.load(session, feeder)


def acknowledge(session: Session, feeder_id: int, rule: str, actor: str, comment: str) -> None:
    """Acknowledge (only an unacknowledged alarm can be); a comment is recorded beside it."""
    alarms = _alarms(session, feeder_id, rule)
    at = now_us()
    transition = lifecycle.acknowledge(alarms.lifecycle_of(rule), at)
    if transition is None:
        raise ConflictError(f"alarm {rule} on feeder {feeder_id} is not unacknowledged")
    alarms.apply(rule, transition, at, actor, message="acknowledged", of_condition=False)
    if comment:
        alarms.journal(alarms.row(rule, at), "comment", actor, comment, at)


def comment(session: Session, feeder_id: int, rule: str, actor: str,
            text: str) -> JournalEntryPublic:
    """A note on an alarm, in any state; it changes nothing else."""
    alarms = _alarms(session, feeder_id, rule)
    at = now_us()
    entry = alarms.journal(alarms.row(rule, at), "comment", actor, text, at)
    session.flush()
    return journal_public(entry)


def shelve(session: Session, feeder_id: int, rule: str, actor: str, reason: str,
           duration_s: float | None, one_shot: bool = False) -> None:
    """Shelve for ``duration_s`` [s], or one-shot: until the alarm next returns to normal
    (then ``duration_s``, if given, caps it)."""
    if duration_s is None and not one_shot:
        raise InvalidInputError([FieldProblem("body.duration_s", "required unless one_shot "
                                              "is true")])
    alarms = _alarms(session, feeder_id, rule)
    at = now_us()
    transition = lifecycle.hide(alarms.lifecycle_of(rule), lifecycle.SHELVED)
    if transition is None:
        raise ConflictError(f"alarm {rule} on feeder {feeder_id} cannot be shelved now")
    row = alarms.row(rule, at)
    cap_s = duration_s if duration_s is not None else ONE_SHOT_MAX_S
    row.shelved_until_us, row.shelved_by, row.shelve_reason = (at + int(cap_s * 1e6), actor,
                                                               reason)
    row.shelve_one_shot = one_shot
    kind = "one-shot shelved" if one_shot else "shelved"
    alarms.apply(rule, transition, at, actor, message=f"{kind}: {reason}", of_condition=False)


def unshelve(session: Session, feeder_id: int, rule: str, actor: str) -> None:
    alarms = _alarms(session, feeder_id, rule)
    if not alarms.unshelve(rule, now_us(), actor, "unshelved"):
        raise ConflictError(f"alarm {rule} on feeder {feeder_id} is not shelved")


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
    alarms.apply(rule, transition, at, actor, message=reason or transition.event,
                 of_condition=False)
