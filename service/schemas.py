"""Request and response schemas of the service: Create / Update / Public per resource.

They live at service level (not in the HTTP layer) because the domain functions build the
Public models the routes return; a route only translates HTTP to a domain call. SI units are in
every field name; descriptions carry the unit in brackets.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal, NotRequired
from urllib.parse import urlsplit

from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    field_validator,
)
from typing_extensions import TypedDict

from core.drive import Drive
from core.limits import MAX_BATCH_READINGS, MAX_ID
from model.scene_io import GeometryIn
from service.alarms.rules import RULESET
from service.history.planner import Alignment

TIME_MIN = datetime(1970, 1, 1, tzinfo=UTC)
"""The earliest time a request may name (a query window, a feedstock change, an expiry)"""
TIME_MAX = datetime(9999, 1, 1, tzinfo=UTC)
"""... and the latest: beyond it a window's arithmetic would leave what a datetime holds"""
TIME_RANGE = "between 1970-01-01 and 9999-01-01"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class _In(_Strict):
    """A request body: unknown fields refused, no NaN or infinity, no NUL characters (which
    PostgreSQL cannot store), every time within :data:`TIME_MIN` .. :data:`TIME_MAX`."""

    @field_validator("*", mode="after")
    @classmethod
    def _storable(cls, value: Any) -> Any:
        for item in value if isinstance(value, list) else (value,):
            if isinstance(item, str) and "\x00" in item:
                raise ValueError("must not contain NUL (U+0000) characters")
            if isinstance(item, datetime) and not TIME_MIN <= item < TIME_MAX:
                raise ValueError(f"must lie {TIME_RANGE}")
        return value


RowId = Annotated[int, Field(ge=1, le=MAX_ID, description="Row id")]


class FeedstockProperties(_In):
    wall_friction_angle_deg: float = Field(description="Wall friction angle φ_w [deg]")
    internal_friction_angle_deg: float = Field(description="Internal friction angle φ_i [deg]")
    walker_case: float = Field(1.0, description="Walker distribution factor at the case [-]")
    walker_shaft: float = Field(1.0, description="Walker distribution factor at the shaft [-]")


class FeedstockCreate(FeedstockProperties):
    name: str = Field(min_length=1, max_length=200, description="Unique name")
    source: str = Field("", max_length=2000, description="Lab test, DEM, supplier, ...")


class FeedstockUpdate(_In):
    name: str | None = Field(None, min_length=1, max_length=200)
    wall_friction_angle_deg: float | None = None
    internal_friction_angle_deg: float | None = None
    walker_case: float | None = None
    walker_shaft: float | None = None
    source: str | None = Field(None, max_length=2000)


class FeedstockPublic(BaseModel):
    id: int
    name: str
    wall_friction_angle_deg: float
    internal_friction_angle_deg: float
    walker_case: float
    walker_shaft: float
    source: str
    created_at: datetime


class DriveIn(_In):
    """The feeder's motor and gearbox (:class:`core.drive.Drive`)."""

    motor_rated_torque_nm: float = Field(gt=0, description="Motor rated torque [N·m]")
    gear_ratio: float = Field(gt=0, description="Motor turns per screw turn [-]")
    drive_efficiency: float = Field(gt=0, le=1, description="Gearbox efficiency [-]")
    rated_screw_speed_rad_s: float = Field(gt=0, description="Rated screw speed [rad/s]")

    def to_drive(self) -> Drive:
        return Drive(self.motor_rated_torque_nm, self.gear_ratio, self.drive_efficiency,
                     self.rated_screw_speed_rad_s)

    @classmethod
    def of(cls, drive: Drive) -> DriveIn:
        return cls(motor_rated_torque_nm=drive.motor_rated_torque_nm,
                   gear_ratio=drive.gear_ratio, drive_efficiency=drive.drive_efficiency,
                   rated_screw_speed_rad_s=drive.rated_screw_speed_rad_s)


class AdapterSpec(_In):
    """An adapter ``plugwatch serve`` runs for the feeder (docs/can.md for the CAN config)."""

    type: Literal["can"] = Field(description="Adapter type")
    config: dict[str, Any] = Field(description="The adapter's configuration (feeder_id implied)")


class FeederCreate(_In):
    name: str = Field(min_length=1, max_length=200, description="Unique name")
    geometry: GeometryIn
    drive: DriveIn
    trailing_flight: bool = Field(True, description="Thesis model (True) or Fig. 7.12 (False)")
    feedstock_id: RowId | None = Field(None, description="Feedstock loaded now")
    max_plug_pressure_pa: float | None = Field(None, gt=0, description="Plug pressure limit [Pa]")
    bands: dict[str, Any] | None = Field(None, description="Alarm rule overrides: "
                                         '{"rules": {"seizure_torque_high": {"limit": 0.75}}}')
    adapters: list[AdapterSpec] | None = Field(None, description="Adapters serve runs for it")


class FeederUpdate(_In):
    name: str | None = Field(None, min_length=1, max_length=200)
    geometry: GeometryIn | None = None
    drive: DriveIn | None = None
    trailing_flight: bool | None = None
    max_plug_pressure_pa: float | None = Field(None, gt=0)
    bands: dict[str, Any] | None = None
    adapters: list[AdapterSpec] | None = None


class FeederPublic(BaseModel):
    id: int
    name: str
    geometry: dict[str, Any]
    drive: DriveIn
    rated_screw_torque_nm: float = Field(description="Motor rated torque × gear × efficiency [N·m]")
    trailing_flight: bool
    max_plug_pressure_pa: float | None
    bands: dict[str, Any] | None
    adapters: list[AdapterSpec] | None = None
    feedstock_id: int | None = Field(description="Feedstock loaded now")
    created_at: datetime


class AssignmentCreate(_In):
    feedstock_id: RowId
    at: AwareDatetime | None = Field(None, description="When the change took effect; now if absent")
    note: str = Field("", max_length=2000)


class AssignmentPublic(BaseModel):
    feeder_id: int
    feedstock_id: int
    start: datetime
    note: str


class ReadingIn(_Strict):
    """One reading as a client sends it. Numbers only (no ``"12.5"``, no ``true``): nothing a
    client sends is silently converted. Its strings are looked up, never stored, so the
    per-field checks of :class:`_In` are left out of the ingest hot path."""

    feeder_id: int = Field(ge=1, le=MAX_ID, strict=True,
                           description="Feeder the reading belongs to")
    time: AwareDatetime = Field(description="Measurement time, timezone-aware (UTC stored)")
    channel: str = Field(description="Channel name, unit included, e.g. screw_torque_nm")
    value: float = Field(strict=True, description="Value in the channel's unit (a JSON number)")
    source: str = Field("http", description="http, can, replay, simulator")


class ReadingsBatch(_Strict):
    readings: list[ReadingIn] = Field(min_length=1, max_length=MAX_BATCH_READINGS,
                                      description=f"Up to {MAX_BATCH_READINGS:,} readings")


class ReadingRecord(TypedDict):
    """:class:`ReadingIn` as a plain record: what the ingest fast path validates the raw JSON
    bytes into (no model instance per reading). It accepts exactly what :class:`ReadingIn`
    accepts; whatever it refuses is validated again through :class:`ReadingsBatch`, whose
    errors the service answers (tests/test_api_readings.py)."""

    __pydantic_config__ = ConfigDict(extra="forbid", allow_inf_nan=False)  # type: ignore[misc]
    feeder_id: Annotated[int, Field(ge=1, le=MAX_ID, strict=True)]
    time: AwareDatetime
    channel: str
    value: Annotated[float, Field(strict=True)]
    source: NotRequired[str]


class ReadingRecords(TypedDict):
    __pydantic_config__ = ConfigDict(extra="forbid")  # type: ignore[misc]
    readings: Annotated[list[ReadingRecord], Field(min_length=1, max_length=MAX_BATCH_READINGS)]


READINGS_JSON: TypeAdapter[ReadingRecords] = TypeAdapter(ReadingRecords)
"""Validates a ``POST /v1/readings`` body straight from its bytes"""


class ConflictPublic(BaseModel):
    """A reading whose feeder, channel and time were already stored with another value: the
    stored value stands (stored readings are never overwritten)."""

    index: int = Field(description="Its position in the batch")
    field: str = Field(description="body.readings[index].value")
    feeder_id: int
    channel: str
    time: datetime
    value: float = Field(description="The value sent, in the channel's unit")
    stored_value: float = Field(description="The value kept, in the channel's unit")


class NotDerivedPublic(BaseModel):
    """A motor_torque_pct reading whose screw_torque_nm could not be stored."""

    index: int = Field(description="Its position in the batch")
    reason: str


class IngestPublic(BaseModel):
    """What became of a batch: received = stored + duplicates + conflicts."""

    received: int = Field(description="Readings in the request")
    stored: int = Field(description="Readings newly stored")
    duplicates: int = Field(description="Harmless retries: already stored with the same value")
    conflicts: int = Field(description="Already stored (same feeder, channel, time) with "
                           "another value: not stored, the first value stands")
    conflict_items: list[ConflictPublic] = Field(description="The first ten conflicts")
    derived: int = Field(description="screw_torque_nm readings derived from motor_torque_pct")
    not_derived: int = Field(description="motor_torque_pct readings whose screw_torque_nm "
                             "was not stored (not counting retries)")
    not_derived_items: list[NotDerivedPublic] = Field(description="The first ten, each with "
                                                      "why")


class Point(BaseModel):
    time: datetime
    value: float
    source: str


class Bucket(BaseModel):
    start: datetime = Field(description="The bucket's start on its grid (with align=epoch the "
                            "first bucket's may lie before the window's start)")
    min: float
    max: float
    mean: float
    count: int = Field(description="Readings of the window in the bucket (before a retention "
                       "horizon, whole rollup buckets counted in the bucket holding their start)")


class ReadingsPublic(BaseModel):
    feeder_id: int
    channel: str
    points: list[Point] | None = None
    buckets: list[Bucket] | None = None
    bucket_s: float | None = Field(None, description="Bucket width [s]")
    align: Alignment | None = Field(
        None, description="Where the buckets are anchored: at the window's start, or at "
        "multiples of the bucket since 1970-01-01T00:00Z")


class ErrorItem(BaseModel):
    """One problem with a request."""

    field: str = Field(description="Where: body.readings[3].value, query.start, path.feeder_id")
    reason: str = Field(description="What is wrong, and what would be right")
    index: int | None = Field(None, description="The batch item's index (readings)")


class ProblemsPublic(BaseModel):
    """Bad input (422) or a body too large (413): every problem found."""

    detail: list[ErrorItem]


class MessagePublic(BaseModel):
    """An error that concerns no field: no key (401), a scope missing (403), nothing there
    (404), a state that forbids the action (409)."""

    detail: str


# ------------------------------------------------------------------------------- API keys

Scope = Literal["read", "operate", "ingest", "admin"]


class KeyCreate(_In):
    name: str = Field(min_length=1, max_length=200, description="Who or what the key is for")
    scopes: list[Scope] = Field(min_length=1, max_length=4, description="read, operate, ingest, "
                                "admin (docs/security.md)")
    expires_at: AwareDatetime | None = Field(None, description="From then on the key no longer "
                                             "works; never if absent")


class KeyPublic(BaseModel):
    """An API key without its secret."""

    id: int
    prefix: str = Field(description="The key starts pw_<prefix>_: recognise it by this")
    name: str
    scopes: list[str]
    created_at: datetime
    last_used_at: datetime | None = Field(description="When it last authenticated a request, "
                                          "to the minute")
    expires_at: datetime | None
    revoked_at: datetime | None
    active: bool = Field(description="Neither revoked nor expired")


class KeyCreated(KeyPublic):
    key: str = Field(description="The API key (Authorization: Bearer <key>); shown only now")


class SessionCreate(_In):
    api_key: str = Field(min_length=1, max_length=300, description="The API key to sign in "
                         "with (pw_...); the session acts with its scope")


class SessionPublic(BaseModel):
    """A browser session: the key it acts for and the CSRF token its state-changing requests
    send in ``X-CSRF-Token``. The session itself is the HttpOnly ``plugwatch_session``
    cookie."""

    key_id: int
    key_name: str
    scope: Scope = Field(description="The broadest of the key's scopes (admin, operate, "
                         "ingest, read)")
    scopes: list[Scope] = Field(description="Every scope of the key")
    csrf_token: str = Field(description="Send as header X-CSRF-Token with every POST, PUT, "
                            "PATCH and DELETE made with the cookie")
    expires_at: datetime = Field(description="When the session ends (never after the key's "
                                 "own expiry)")


# ------------------------------------------------------------------------------- the model


class TorquePublic(BaseModel):
    plug: float = Field(description="Plug-section torque [N·m]")
    screw: float = Field(description="Screw-section torque, all faces [N·m]")
    total: float = Field(description="Total screw torque [N·m]")


class TorqueBreakdownPublic(BaseModel):
    plug_shaft: float = Field(description="Shaft under the plug, Eqs. 66-68 [N·m]")
    screw_shaft: float = Field(description="Shaft in the flighted section, Eq. 73 [N·m]")
    screw_leading_flight: float = Field(description="Leading flight faces, Eq. 73 [N·m]")
    screw_trailing_flight: float = Field(description="Trailing flight faces, Eq. 73 [N·m]")


class PerUnitPublic(BaseModel):
    peak_pressure_ratio: float = Field(description="Peak pressure / backpressure [-]")
    flight_end_pressure_ratio: float = Field(description="Flight-end pressure / backpressure [-]")
    torque_nm_per_pa: TorquePublic = Field(description="Torque per pascal of backpressure "
                                           "[N·m/Pa]")


class PlugPiecePublic(BaseModel):
    x_up_m: float = Field(description="Upstream end [m]")
    x_down_m: float = Field(description="Downstream end [m]")
    taper_half_angle_deg: float = Field(description="Case half-angle α [deg]")
    growth_down_per_m: float = Field(description="g = d ln σ̄/dz at the downstream end [1/m]")
    growth_up_per_m: float = Field(description="g at the upstream end [1/m]")
    pressure_ratio: float = Field(description="σ̄(upstream) / σ̄(downstream) [-]")


class ProfilePublic(BaseModel):
    x_m: list[float] = Field(description="Axial position from the hopper inlet [m]")
    pressure_pa: list[float] = Field(description="Solid pressure (Eq. 60) [Pa]")
    torque_per_length_nm_per_m: list[float] = Field(description="dT/dx [N·m/m]")
    section: list[str] = Field(description="hopper, screw or plug at each point")


class WarningPublic(BaseModel):
    code: str = Field(description="Stable warning code (docs/model.md)")
    message: str


class ModelResultPublic(BaseModel):
    """What the model predicts for one scene (``plugwatch predict``'s JSON)."""

    method: str = Field(description="closed_form or ode")
    backpressure_pa: float = Field(description="Backpressure at the plug outlet [Pa]")
    peak_pressure_pa: float = Field(description="Largest solid pressure [Pa]")
    peak_x_m: float = Field(description="Where the peak sits [m]")
    flight_end_pressure_pa: float = Field(description="Pressure at the end of the flights [Pa]")
    screw_start: Literal["flight_end", "peak"] = Field(
        description="Which pressure the screw section (Eq. 63) starts from: the flight-end "
        "pressure (MODEL_NOTES, the default) or the peak (thesis §5.1)")
    screw_start_pressure_pa: float = Field(description="That pressure, Eq. 63's P_max [Pa]")
    torque_nm: TorquePublic
    torque_breakdown_nm: TorqueBreakdownPublic
    power_w: float | None = Field(description="Torque × screw speed [W]")
    per_unit_backpressure: PerUnitPublic
    effective_wall_friction_angle_deg: float = Field(description="min(φ_w, φ_i) [deg]")
    psi_w: float = Field(description="Wall stress ratio ψ_w, Eq. 33 [-]")
    plug_pieces: list[PlugPiecePublic]
    profile: ProfilePublic
    warnings: list[WarningPublic]


class ScaledResultPublic(BaseModel):
    """The model for a feeder at one reactor pressure (scaled from its per-pascal result)."""

    backpressure_pa: float = Field(description="Reactor pressure used, ≥ 0 [Pa]")
    peak_pressure_pa: float = Field(description="Largest solid pressure [Pa]")
    peak_x_m: float = Field(description="Where the peak sits [m]")
    flight_end_pressure_pa: float = Field(description="Pressure at the end of the flights [Pa]")
    torque_nm: TorquePublic
    torque_breakdown_nm: TorqueBreakdownPublic
    torque_nm_per_pa: float = Field(description="Raw model torque per pascal [N·m/Pa]")
    peak_pressure_ratio: float = Field(description="Peak pressure / reactor pressure [-]")
    profile: ProfilePublic
    warnings: list[WarningPublic]


class FeedstockRef(BaseModel):
    id: int
    name: str


class PredictionPublic(BaseModel):
    """The raw model for a feeder at a time: its feedstock and reactor pressure then."""

    feeder_id: int
    at: datetime = Field(description="When the prediction is for")
    feedstock: FeedstockRef
    reactor_pressure_pa: float = Field(description="Latest reactor pressure at ``at`` [Pa]")
    reactor_pressure_time: datetime = Field(description="When that pressure was read")
    result: ScaledResultPublic


class HistoryPoint(BaseModel):
    start: datetime = Field(description="Bucket start")
    measured_torque_nm: float = Field(description="Mean measured screw torque [N·m]")
    count: int = Field(description="Torque readings in the bucket")
    reactor_pressure_pa: float | None = Field(description="Mean reactor pressure [Pa]")
    predicted_torque_nm: float | None = Field(description="Raw model torque at that pressure "
                                              "[N·m]")
    ratio: float | None = Field(description="Measured / predicted [-]")


class PredictionHistoryPublic(BaseModel):
    feeder_id: int
    bucket_s: float = Field(description="Bucket width [s]")
    points: list[HistoryPoint]


class ChannelStatus(BaseModel):
    value: float = Field(description="Latest value, in the channel's unit")
    time: datetime = Field(description="When it was measured")
    age_s: float = Field(description="Its age by the server clock [s]")
    source: str


class AdapterStatus(BaseModel):
    name: str
    counters: dict[str, int] = Field(description="Frames, readings and errors counted")


class FeederStatusPublic(BaseModel):
    """Latest value and age of every channel and the current prediction, in one call."""

    feeder_id: int
    name: str
    time: datetime = Field(description="Server time of the status")
    channels: dict[str, ChannelStatus] = Field(description="By channel name")
    adapters: list[AdapterStatus]
    prediction: PredictionPublic | None
    prediction_unavailable: str | None = Field(description="Why there is no prediction")
    band: BandPublic | None = Field(None, description="The expected-torque band in force")
    band_unavailable: str | None = Field(None, description="Why there is no band")


# ---------------------------------------------------------------------------------- alarms

AlarmPriority = Literal["critical", "high", "medium", "low"]
AlarmCategory = Literal["process", "data_quality", "system"]
AlarmState = Literal["normal", "unacknowledged", "acknowledged", "rtn_unacknowledged",
                     "shelved", "suppressed", "out_of_service"]


class _StrictConfig(_In):
    """Configuration: no coercion (``"0.8"`` is not a number), nothing unknown."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class RuleOverrideIn(_StrictConfig):
    """Per-feeder changes to one rule (``bands.rules.<rule>``); the rest keeps its default."""

    priority: AlarmPriority | None = None
    on_delay_s: float | None = Field(None, ge=0, le=86400, description="On-delay [s]")
    off_delay_s: float | None = Field(None, ge=0, le=86400, description="Off-delay [s]")
    deadband: float | None = Field(None, ge=0, lt=1, description="Clearing deadband, "
                                   "fraction of the limit [-]")
    re_alarm_s: float | None = Field(None, ge=0, le=7 * 86400, description="Re-alarm time; "
                                     "0 = never [s]")
    limit: float | None = Field(None, description="The rule's main parameter, in the unit the "
                                "rule table gives (README)")


class BandsIn(_StrictConfig):
    """A feeder's alarm configuration: rule overrides and the calibration from the first
    healthy seconds (the band itself is learned, see ``/v1/feeders/{id}/band``)."""

    rules: dict[str, RuleOverrideIn] = Field(default_factory=dict,
                                             description="Rule name → overrides")
    auto_calibrate_s: float | None = Field(None, gt=0, le=7 * 86400, description="Calibrate "
                                           "from the first this many seconds of torque when "
                                           "the feeder has no calibration [s]")


class AckIn(_In):
    comment: str = Field("", max_length=2000, description="Recorded as a separate comment")


class CommentIn(_In):
    text: str = Field(min_length=1, max_length=2000, description="The operator's note")


class ShelveIn(_In):
    reason: str = Field(min_length=1, max_length=2000, description="Why it is shelved")
    duration_s: float | None = Field(None, gt=0, le=7 * 86400, description="How long [s] "
                                     "(≤ 7 days); required unless one_shot, where it caps it")
    one_shot: bool = Field(False, description="Shelved until the alarm next returns to normal "
                           "(OPC UA OneShotShelve)")


class ServiceIn(_In):
    reason: str = Field("", max_length=2000)


class CalibrationIn(_In):
    start: AwareDatetime | None = Field(None, description="Healthy window start; end − 10 min")
    end: AwareDatetime | None = Field(None, description="Healthy window end; now if absent")
    bucket_s: float = Field(10.0, gt=0, le=3600, description="Averaging bucket [s]")


class AlarmPublic(BaseModel):
    """The current ISA-18.2 state of one rule on one feeder."""

    feeder_id: int
    rule: str
    title: str
    category: AlarmCategory | None = Field(description="process, data_quality or system")
    hazard: str | None = Field(None, description="seizure or blowback (process alarms)")
    priority: str = Field(description="critical, high, medium or low")
    state: str = Field(description="normal, unacknowledged, acknowledged, rtn_unacknowledged, "
                       "shelved, suppressed or out_of_service")
    active: bool = Field(description="The condition holds (after on/off delays)")
    value: float | None = Field(description="Value at the last transition, in the rule's unit")
    limit: float | None = Field(description="Limit at the last transition, in the rule's unit")
    message: str = Field(description="What the condition was at its last change")
    active_since: datetime | None
    changed: datetime | None
    acknowledged: datetime | None
    shelved_until: datetime | None
    shelved_by: str | None
    shelve_reason: str | None
    shelve_one_shot: bool = Field(False, description="Shelved until it returns to normal")
    out_of_service: bool


class JournalEntryPublic(BaseModel):
    """One line of the append-only journal: a transition, an operator action or a comment."""

    id: int
    feeder_id: int
    rule: str
    category: AlarmCategory | None = Field(None, description="process, data_quality or system")
    event: str
    state: str
    priority: str
    value: float | None
    limit: float | None
    actor: str = Field(description="engine, or the key that acted")
    message: str
    time: datetime = Field(description="When it happened, by the clock of its cause: the "
                           "readings' time for what readings caused, the server's for "
                           "operator actions, staleness, shelve expiry and re-alarms")
    recorded: datetime = Field(description="When it was written")


class ChannelValuePublic(BaseModel):
    """A channel's latest stored value (in the channel's own unit, as its name says)."""

    value: float
    time: datetime = Field(description="When it was measured")
    age_s: float = Field(description="How old it is by the server clock [s]")


class AlarmCountsPublic(BaseModel):
    """Annunciated alarms (unacknowledged, acknowledged, returned unacknowledged) by
    priority."""

    critical: int = 0
    high: int = 0
    medium: int = 0
    low: int = 0


class FeederTilePublic(BaseModel):
    """One feeder at a glance; every figure null where it is unknown."""

    feeder_id: int
    name: str
    screw_torque_nm: ChannelValuePublic | None = Field(description="Latest screw torque [N·m]")
    reactor_pressure_pa: ChannelValuePublic | None = Field(
        description="Latest reactor pressure [Pa]")
    screw_speed_rad_s: ChannelValuePublic | None = Field(
        description="Latest screw speed [rad/s]")
    expected_torque_nm: float | None = Field(description="Calibrated expected torque at the "
                                             "latest reactor pressure: k × model torque [N·m]")
    band_low_nm: float | None = Field(description="Bottom of the calibrated band in force "
                                      "[N·m]")
    band_high_nm: float | None = Field(description="Top of the calibrated band in force [N·m]")
    band_mode: str | None = Field(description="provisional, learned, frozen or override")
    inferred_plug_pressure_pa: float | None = Field(
        description="Torque-inferred plug pressure: model peak × measured / expected torque "
        "[Pa]")
    predicted_plug_pressure_pa: float | None = Field(
        description="The model's peak plug pressure at the latest reactor pressure [Pa]")
    plug_pressure_limit_pa: float | None = Field(
        description="Where seizure_plug_pressure alarms [Pa]; null without "
        "max_plug_pressure_pa")
    torque_high_nm: float = Field(description="Where seizure_torque_high alarms [N·m]")
    torque_high_high_nm: float = Field(description="Where seizure_torque_high_high alarms "
                                       "[N·m]")
    stale: bool = Field(description="No torque or reactor pressure reading within its "
                        "staleness limit")
    active_alarm_counts: AlarmCountsPublic
    worst_alarm: AlarmPublic | None = Field(description="The annunciated alarm of highest "
                                            "priority, the newest among equals")


class OverviewPublic(BaseModel):
    """Every feeder's tile, in id order."""

    time: datetime = Field(description="The server time the tiles are for")
    feeders: list[FeederTilePublic]


class LimitsPublic(BaseModel):
    """Where a feeder's absolute rules alarm."""

    torque_high_nm: float = Field(description="seizure_torque_high's limit [N·m]")
    torque_high_high_nm: float = Field(description="seizure_torque_high_high's limit [N·m]")
    plug_pressure_high_pa: float | None = Field(description="seizure_plug_pressure's limit "
                                                "[Pa]; null without max_plug_pressure_pa")


Column = list[float | None]


class TrendPublic(BaseModel):
    """A feeder's trend over a window, columnar (uPlot's layout): every array is aligned with
    ``time_s``, null where unknown."""

    feeder_id: int
    start: datetime = Field(description="Start of the first bucket (the window's start "
                            "floored to the bucket grid)")
    end: datetime = Field(description="End of the window (exclusive)")
    bucket_s: float = Field(description="The resolution chosen [s]: the finest stored one "
                            "(raw, 5 s, 10 s, 1 min, 10 min, 1 h) giving at most `points` "
                            "buckets, a multiple of 1 h beyond; 0 = raw readings")
    time_s: list[float] = Field(description="Bucket start, or a raw reading's time, as Unix "
                                "time [s]")
    screw_torque_nm_mean: Column = Field(description="Mean screw torque per bucket [N·m]")
    screw_torque_nm_min: Column = Field(description="Least screw torque per bucket [N·m]")
    screw_torque_nm_max: Column = Field(description="Greatest screw torque per bucket [N·m]")
    reactor_pressure_pa: Column = Field(description="Mean reactor pressure per bucket [Pa]")
    screw_speed_rad_s: Column = Field(description="Mean screw speed per bucket [rad/s]")
    expected_torque_nm: Column = Field(description="k × model torque at the reactor pressure "
                                       "(the latest at or before the bucket), with the "
                                       "calibration and feedstock then [N·m]")
    band_low_nm: Column = Field(description="Bottom of the band in force then [N·m]")
    band_high_nm: Column = Field(description="Top of the band in force then [N·m]")
    inferred_plug_pressure_pa: Column = Field(description="Torque-inferred plug pressure: "
                                              "model peak × measured / expected torque [Pa]")
    predicted_plug_pressure_pa: Column = Field(description="The model's peak plug pressure "
                                               "at the reactor pressure [Pa]")
    limits: LimitsPublic
    transitions: list[JournalEntryPublic] = Field(description="The feeder's alarm journal "
                                                  "inside the window, at most 2000 (the "
                                                  "newest), newest last")


class TopAlarm(BaseModel):
    feeder_id: int
    rule: str
    activations: int
    chattering: bool


class KpisPublic(BaseModel):
    """EEMUA 191 figures over a window."""

    start: datetime
    end: datetime
    activations: int
    alarms_per_10_min: float = Field(description="Mean activations per 10 minutes")
    peak_per_10_min: int = Field(description="Most activations in one 10-minute interval")
    flood_intervals: int = Field(description="10-minute intervals above the flood threshold")
    flood_threshold_per_10_min: int
    standing_alarms: int = Field(description="Alarms annunciated now")
    top: list[TopAlarm] = Field(description="The ten most frequent alarms")


class CalibrationPublic(BaseModel):
    """k = median(measured / model torque) over a healthy window, with its spread."""

    feeder_id: int
    k: float = Field(description="Measured / model torque [-]")
    spread: float = Field(description="1.4826 × MAD of the ratio, relative to k [-]")
    samples: int = Field(description="Buckets the median was taken over")
    start: datetime
    end: datetime
    effective: datetime = Field(description="Event time from which it holds (its window's "
                                "end)")
    accepted_by: str
    created: datetime


class BandPublic(BaseModel):
    """The feeder's expected-torque band and how it was learned (README: reading the band)."""

    feeder_id: int
    mode: Literal["provisional", "learned", "frozen", "override"] = Field(
        description="provisional until learn_time_s of healthy buckets are learned")
    lower_ratio: float = Field(description="Band bottom / expected torque [-]")
    upper_ratio: float = Field(description="Band top / expected torque [-]")
    k: float = Field(description="The calibration: measured / model torque [-]")
    spread: float = Field(description="The calibration's spread, relative to k [-]")
    reactor_pressure_pa: float | None = Field(description="Latest reactor pressure [Pa]")
    expected_torque_nm: float | None = Field(description="k × model torque at it [N·m]")
    lower_torque_nm: float | None = Field(description="The band's bottom at it [N·m]")
    upper_torque_nm: float | None = Field(description="The band's top at it [N·m]")
    plug_loose_fraction: float = Field(description="Plug-loose threshold: torque-inferred plug "
                                       "pressure / predicted peak [-]")
    samples: int = Field(description="Learned buckets in the window")
    held: int = Field(description="Buckets waiting out the hold before they are learned")
    window_start: datetime | None = Field(description="Oldest learned bucket")
    window_end: datetime | None = Field(description="End of the newest learned bucket")
    q_low_level: float = Field(description="Level of the lower quantile [-]")
    q_low_ratio: float | None = Field(description="That quantile of measured / expected [-]")
    median_ratio: float | None = Field(description="Median of measured / expected [-]")
    q_high_level: float = Field(description="Level of the upper quantile [-]")
    q_high_ratio: float | None = Field(description="That quantile of measured / expected [-]")
    frozen: bool
    override: tuple[float, float] | None = Field(description="(lower, upper) set by an admin")
    clock: datetime | None = Field(description="The feeder's event clock: the band is the one "
                                   "holding then")
    bucket_s: float = Field(description="Smoothing bucket [s]")
    window_s: float = Field(description="History the band is learned over [s]")
    learn_time_s: float = Field(description="Healthy history needed to leave provisional [s]")
    hold_s: float = Field(description="Wait before a bucket is learned; an alarm drops it [s]")
    floor_above: float = Field(description="The top is never below expected × (1 + this) [-]")
    floor_below: float = Field(description="The bottom is never above expected × (1 − this) "
                               "[-]")
    ceiling_above: float = Field(description="The top is never above expected × (1 + this) [-]")
    ceiling_below: float = Field(description="The bottom is never below expected × (1 − this) "
                                 "[-]")


class BandHistoryEntryPublic(BaseModel):
    """One line of the band's history: a band that held from ``time``, and how it was learned."""

    feeder_id: int
    time: datetime = Field(description="Event time from which it held")
    recorded: datetime
    mode: str
    lower_ratio: float | None = Field(description="Band bottom / expected torque [-]")
    upper_ratio: float | None = Field(description="Band top / expected torque [-]")
    k: float = Field(description="The calibration then [-]")
    samples: int = Field(description="Learned buckets then")
    window_start: datetime
    window_end: datetime
    q_low_ratio: float | None
    median_ratio: float | None
    q_high_ratio: float | None
    actor: str = Field(description="engine, or the key that froze, reset or overrode it")
    note: str


class BandOverrideIn(_In):
    lower_ratio: float = Field(gt=0, lt=1, description="Band bottom / expected torque [-]")
    upper_ratio: float = Field(gt=1, le=10, description="Band top / expected torque [-]")
    reason: str = Field(min_length=1, max_length=2000)


class BandActionIn(_In):
    reason: str = Field("", max_length=2000)


def known_rule(name: str) -> str:
    """``name`` if it is an alarm rule; else a ValueError listing them."""
    if name not in RULESET.rules:
        raise ValueError(f"unknown rule {name!r}; known: {', '.join(RULESET.rules)}")
    return name


RuleName = Annotated[str, AfterValidator(known_rule)]
FeederStatusPublic.model_rebuild()


# -------------------------------------------------------------------------------- health


class HealthPublic(BaseModel):
    status: Literal["alive"]


class ReadinessPublic(BaseModel):
    status: Literal["ready", "not ready"]
    reason: str | None = None


# -------------------------------------------------------------------------------- webhooks

Format = Literal["plugwatch", "alertmanager"]
Priority = Literal["critical", "high", "medium", "low"]
Transition = Literal["activated", "returned_to_normal", "acknowledged", "cleared", "re_alarm",
                     "shelved", "unshelved", "suppressed", "unsuppressed", "out_of_service",
                     "in_service"]


class Filters(_In):
    """Which transitions to send; an empty list admits every value. Rules must exist; a feeder
    id may name a feeder not yet created (a subscription made before commissioning)."""

    feeder_ids: list[RowId] = Field(default_factory=list)
    rules: list[RuleName] = Field(default_factory=list)
    priorities: list[Priority] = Field(default_factory=list)
    transitions: list[Transition] = Field(default_factory=list)


def _http_url(url: str) -> str:
    try:
        parts = urlsplit(url)
        parts.port  # noqa: B018 - a bad port raises here
    except ValueError:
        raise ValueError("must be an absolute http:// or https:// URL") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError("must be an absolute http:// or https:// URL")
    if parts.username is not None or parts.password is not None:
        raise ValueError("must not carry credentials (user:password@); the receiver checks "
                         "the signature instead")
    return url


class WebhookCreate(_In):
    url: str = Field(max_length=2000, description="Receiver, http(s)")
    format: Format = Field("plugwatch", description="plugwatch (the event) or alertmanager (v4)")
    filters: Filters = Field(default_factory=Filters)

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str) -> str:
        return _http_url(url)


class WebhookUpdate(_In):
    url: str | None = Field(None, max_length=2000)
    format: Format | None = None
    filters: Filters | None = None
    enabled: bool | None = Field(None, description="true re-enables a disabled subscription")

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str | None) -> str | None:
        return None if url is None else _http_url(url)


class WebhookPublic(BaseModel):
    id: int
    url: str
    format: str
    filters: Filters
    enabled: bool
    disabled_reason: str | None
    created_at: datetime


class WebhookCreated(WebhookPublic):
    secret: str = Field(description="Standard Webhooks signing secret; shown only now")


class AttemptPublic(BaseModel):
    attempt: int
    sent_at: datetime
    duration_ms: float
    status_code: int | None
    error: str | None


class DeliveryPublic(BaseModel):
    id: int
    message_id: str = Field(description="The webhook-id header of every attempt")
    ordering_key: str
    status: str = Field(description="pending, sending, delivered, dead or disabled")
    attempts: int
    next_attempt_at: datetime | None
    created_at: datetime
    delivered_at: datetime | None
    last_status: int | None
    last_error: str | None
    attempt_log: list[AttemptPublic]
