"""Feeders, feedstocks and the history of which feedstock a feeder ran from."""

from __future__ import annotations

import functools
import json
import re
from typing import Any

from pydantic import ValidationError
from sqlalchemy import delete, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from adapters import DEFAULT_POLICY, AdapterConfigError, AdapterPolicy, adapter_class
from core.clock import from_us, now_us
from core.drive import Drive
from model import Feedstock, Geometry, ModelInputError
from model.scene_io import GeometryIn, field_path
from service.alarms.rules import OVERRIDABLE, RULESET
from service.errors import ConflictError, FieldProblem, InvalidInputError, NotFoundError
from service.schemas import (
    AdapterSpec,
    AssignmentPublic,
    BandsIn,
    DriveIn,
    FeederCreate,
    FeederPublic,
    FeederUpdate,
    FeedstockCreate,
    FeedstockPublic,
    FeedstockUpdate,
)
from service.tables import (
    ROLLUP_ROWS,
    FeederRow,
    FeedstockAssignmentRow,
    FeedstockRow,
    ReadingRow,
)

FEEDSTOCK_FIELDS = ("wall_friction_angle_deg", "internal_friction_angle_deg", "walker_case",
                    "walker_shaft")


def model_feedstock(row: FeedstockRow) -> Feedstock:
    return Feedstock(row.wall_friction_angle_deg, row.internal_friction_angle_deg,
                     row.walker_case, row.walker_shaft, row.name)


def drive_of(row: FeederRow) -> Drive:
    """The feeder's drive (motor, gearbox) as the rules and the pipeline use it."""
    return Drive(row.motor_rated_torque_nm, row.gear_ratio, row.drive_efficiency,
                 row.rated_screw_speed_rad_s)


def model_geometry(row: FeederRow) -> Geometry:
    """The feeder's geometry as the model takes it (built once per distinct geometry: the
    prediction, the status and every alarm batch ask for it)."""
    return _geometry(json.dumps(row.geometry, sort_keys=True))


@functools.lru_cache(maxsize=256)
def _geometry(document: str) -> Geometry:
    return GeometryIn.model_validate(json.loads(document)).to_model()


def _check_feedstock(values: dict[str, Any]) -> None:
    try:
        Feedstock(*(values[f] for f in FEEDSTOCK_FIELDS))
    except ModelInputError as error:
        raise InvalidInputError([FieldProblem("body." + error.field.removeprefix("feedstock."),
                                              error.reason)]) from None


def _check_geometry(geometry: GeometryIn) -> None:
    try:
        geometry.to_model()
    except ModelInputError as error:
        raise InvalidInputError([FieldProblem(f"body.{error.field}", error.reason)]) from None


_ADAPTER_FIELD = re.compile(r"^[\w ]+?: (?P<field>[\w.\[\]-]+): (?P<reason>.+)$", re.DOTALL)
"""An adapter's configuration error, ``"can config: signals.X.channel: reason"``"""


def _check_adapters(specs: list[AdapterSpec] | None, feeder_id: int,
                    policy: AdapterPolicy) -> None:
    problems = []
    for i, spec in enumerate(specs or []):
        try:
            adapter_class(spec.type).check_config({**spec.config, "feeder_id": feeder_id},
                                                  policy)
        except AdapterConfigError as error:
            found = _ADAPTER_FIELD.match(str(error))
            path, reason = ((f"body.adapters[{i}].config.{found['field']}", found["reason"])
                            if found else (f"body.adapters[{i}].config", str(error)))
            problems.append(FieldProblem(path, reason))
    if problems:
        raise InvalidInputError(problems)


def check_bands(bands: dict[str, Any] | None) -> dict[str, Any] | None:
    """A feeder's ``bands`` checked (every problem a 422 item naming its dotted path, e.g.
    ``body.bands.rules.seizure_torque_high.limit``) and normalised to the fields set."""
    if bands is None:
        return None
    named = bands.get("rules") if isinstance(bands.get("rules"), dict) else {}
    problems = [FieldProblem(f"body.bands.rules.{name}", "unknown rule; known: "
                             + ", ".join(RULESET.rules))
                for name in named or {} if name not in RULESET.rules]
    try:
        parsed = BandsIn.model_validate(bands)
    except ValidationError as error:
        problems += [_bands_problem(e["loc"], e["type"], e["msg"], e.get("input"))
                     for e in error.errors()]
        raise InvalidInputError(problems) from None
    for name, override in parsed.rules.items():
        rule = RULESET.rules.get(name)
        if rule is None:
            continue
        low, high = rule.limit_range
        if override.limit is not None and not low <= override.limit <= high:
            problems.append(FieldProblem(f"body.bands.rules.{name}.limit",
                                         f"must be between {low:g} and {high:g} "
                                         f"({rule.limit_means}); got {override.limit:g}"))
    if problems:
        raise InvalidInputError(problems)
    return parsed.model_dump(exclude_none=True)


def _bands_problem(loc: tuple[int | str, ...], kind: str, message: str,
                   given: Any) -> FieldProblem:
    path = "body.bands" + ("." + field_path(loc) if loc else "")
    if kind == "extra_forbidden":
        known = OVERRIDABLE if len(loc) == 3 else tuple(BandsIn.model_fields)
        return FieldProblem(path, f"unknown {'field' if len(loc) == 3 else 'setting'}; known: "
                            + ", ".join(known))
    return FieldProblem(path, f"{message[0].lower()}{message[1:]}; got {given!r}")


def _flush_unique(session: Session, what: str) -> None:
    try:
        session.flush()
    except IntegrityError:
        session.rollback()
        raise ConflictError(f"{what} already exists") from None


# ------------------------------------------------------------------------------ feedstocks


def feedstock_public(row: FeedstockRow) -> FeedstockPublic:
    return FeedstockPublic(id=row.id, name=row.name, source=row.source,
                           created_at=from_us(row.created_us),
                           **{f: getattr(row, f) for f in FEEDSTOCK_FIELDS})


def get_feedstock(session: Session, feedstock_id: int) -> FeedstockRow:
    row = session.get(FeedstockRow, feedstock_id)
    if row is None:
        raise NotFoundError("feedstock", feedstock_id)
    return row


def list_feedstocks(session: Session) -> list[FeedstockRow]:
    return list(session.scalars(select(FeedstockRow).order_by(FeedstockRow.id)))


def create_feedstock(session: Session, data: FeedstockCreate) -> FeedstockRow:
    values = data.model_dump()
    _check_feedstock(values)
    row = FeedstockRow(created_us=now_us(), **values)
    session.add(row)
    _flush_unique(session, f"feedstock named {data.name!r}")
    return row


def update_feedstock(session: Session, feedstock_id: int, data: FeedstockUpdate) -> FeedstockRow:
    row = get_feedstock(session, feedstock_id)
    changes = data.model_dump(exclude_unset=True, exclude_none=True)
    merged = {f: changes.get(f, getattr(row, f)) for f in FEEDSTOCK_FIELDS}
    _check_feedstock(merged)
    for key, value in changes.items():
        setattr(row, key, value)
    _flush_unique(session, f"feedstock named {changes.get('name')!r}")
    return row


def delete_feedstock(session: Session, feedstock_id: int) -> None:
    row = get_feedstock(session, feedstock_id)
    used = session.scalars(select(FeedstockAssignmentRow.id).where(
        FeedstockAssignmentRow.feedstock_id == feedstock_id).limit(1)).first()
    if used is not None:
        raise ConflictError(f"feedstock {feedstock_id} is in a feeder's history; keep it")
    session.delete(row)


# --------------------------------------------------------------------------------- feeders


def get_feeder(session: Session, feeder_id: int) -> FeederRow:
    row = session.get(FeederRow, feeder_id)
    if row is None:
        raise NotFoundError("feeder", feeder_id)
    return row


def list_feeders(session: Session) -> list[FeederRow]:
    return list(session.scalars(select(FeederRow).order_by(FeederRow.id)))


def feeder_public(session: Session, row: FeederRow) -> FeederPublic:
    drive = drive_of(row)
    current = assignment_at(session, row.id, now_us())
    return FeederPublic(id=row.id, name=row.name, geometry=row.geometry, drive=DriveIn.of(drive),
                        rated_screw_torque_nm=drive.rated_screw_torque_nm,
                        trailing_flight=row.trailing_flight,
                        max_plug_pressure_pa=row.max_plug_pressure_pa, bands=row.bands,
                        adapters=[AdapterSpec.model_validate(a) for a in row.adapters or []]
                        or None,
                        feedstock_id=current.feedstock_id if current else None,
                        created_at=from_us(row.created_us))


def create_feeder(session: Session, data: FeederCreate,
                  policy: AdapterPolicy = DEFAULT_POLICY) -> FeederRow:
    _check_geometry(data.geometry)
    bands = check_bands(data.bands)
    row = FeederRow(name=data.name, geometry=data.geometry.model_dump(mode="json"),
                    trailing_flight=data.trailing_flight,
                    max_plug_pressure_pa=data.max_plug_pressure_pa, bands=bands,
                    adapters=[a.model_dump() for a in data.adapters] if data.adapters else None,
                    created_us=now_us(), **data.drive.model_dump())
    session.add(row)
    _flush_unique(session, f"feeder named {data.name!r}")
    _check_adapters(data.adapters, row.id, policy)
    if data.feedstock_id is not None:
        # the feedstock a feeder is configured with also covers data older than the config
        assign_feedstock(session, row.id, data.feedstock_id, 0, "initial")
    return row


def update_feeder(session: Session, feeder_id: int, data: FeederUpdate,
                  policy: AdapterPolicy = DEFAULT_POLICY) -> FeederRow:
    row = get_feeder(session, feeder_id)
    if data.geometry is not None:
        _check_geometry(data.geometry)
        row.geometry = data.geometry.model_dump(mode="json")
    if data.drive is not None:
        for key, value in data.drive.model_dump().items():
            setattr(row, key, value)
    if "bands" in data.model_fields_set:
        row.bands = check_bands(data.bands)
    for key in ("name", "trailing_flight", "max_plug_pressure_pa"):
        if key in data.model_fields_set:
            setattr(row, key, getattr(data, key))
    if "adapters" in data.model_fields_set:
        _check_adapters(data.adapters, row.id, policy)
        row.adapters = [a.model_dump() for a in data.adapters] if data.adapters else None
    _flush_unique(session, f"feeder named {data.name!r}")
    return row


def delete_feeder(session: Session, feeder_id: int) -> None:
    """The feeder and everything of it; its readings and rollups by hand (they keep no foreign
    key to cascade from), the rest by its keys' cascade. The feeder's row is locked first
    (PostgreSQL ``FOR UPDATE``): an ingest batch holding it (``FOR KEY SHARE``) commits before
    the deletes run, and one arriving meanwhile waits and finds no feeder."""
    row = session.get(FeederRow, feeder_id, with_for_update=True, populate_existing=True)
    if row is None:
        raise NotFoundError("feeder", feeder_id)
    for table in (ReadingRow, *ROLLUP_ROWS):
        session.execute(delete(table).where(table.feeder_id == feeder_id))
    session.delete(row)


# ------------------------------------------------------------------------------- history


def assign_feedstock(session: Session, feeder_id: int, feedstock_id: int, start_us: int,
                     note: str = "") -> FeedstockAssignmentRow:
    """Record that ``feeder_id`` runs ``feedstock_id`` from ``start_us`` on."""
    get_feeder(session, feeder_id)
    get_feedstock(session, feedstock_id)
    row = FeedstockAssignmentRow(feeder_id=feeder_id, feedstock_id=feedstock_id,
                                 start_us=start_us, note=note)
    session.add(row)
    session.flush()
    return row


def feeder_at(session: Session, feeder_id: int, ts_us: int) -> tuple[
        FeederRow, FeedstockAssignmentRow | None, FeedstockRow | None]:
    """The feeder, the feedstock assignment holding at ``ts_us`` and its feedstock, in one
    query (:func:`get_feeder` and :func:`assignment_at` in one round trip)."""
    holding = (select(FeedstockAssignmentRow.id)
               .where(FeedstockAssignmentRow.feeder_id == FeederRow.id,
                      FeedstockAssignmentRow.start_us <= ts_us)
               .order_by(FeedstockAssignmentRow.start_us.desc(),
                         FeedstockAssignmentRow.id.desc())
               .limit(1).correlate(FeederRow).scalar_subquery())
    found = session.execute(
        select(FeederRow, FeedstockAssignmentRow, FeedstockRow)
        .outerjoin(FeedstockAssignmentRow, FeedstockAssignmentRow.id == holding)
        .outerjoin(FeedstockRow, FeedstockRow.id == FeedstockAssignmentRow.feedstock_id)
        .where(FeederRow.id == feeder_id)).first()
    if found is None:
        raise NotFoundError("feeder", feeder_id)
    return found[0], found[1], found[2]


def assignment_at(session: Session, feeder_id: int, ts_us: int) -> FeedstockAssignmentRow | None:
    """The feedstock assignment holding at ``ts_us`` (the latest that started at or before)."""
    return session.scalars(
        select(FeedstockAssignmentRow)
        .where(FeedstockAssignmentRow.feeder_id == feeder_id,
               FeedstockAssignmentRow.start_us <= ts_us)
        .order_by(FeedstockAssignmentRow.start_us.desc(), FeedstockAssignmentRow.id.desc())
        .limit(1)).first()


def assignments(session: Session, feeder_id: int) -> list[FeedstockAssignmentRow]:
    return list(session.scalars(
        select(FeedstockAssignmentRow).where(FeedstockAssignmentRow.feeder_id == feeder_id)
        .order_by(FeedstockAssignmentRow.start_us, FeedstockAssignmentRow.id)))


def assignment_public(row: FeedstockAssignmentRow) -> AssignmentPublic:
    return AssignmentPublic(feeder_id=row.feeder_id, feedstock_id=row.feedstock_id,
                            start=from_us(row.start_us), note=row.note)
