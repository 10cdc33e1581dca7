"""Request and response schemas: Create / Update / Public per resource. SI units in names."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field

from core.drive import Drive
from core.limits import MAX_BATCH_READINGS, MAX_ID
from model.scene_io import GeometryIn


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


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


class ReadingIn(_In):
    feeder_id: int = Field(ge=1, le=MAX_ID, description="Feeder the reading belongs to")
    time: AwareDatetime = Field(description="Measurement time, timezone-aware (UTC stored)")
    channel: str = Field(description="Channel name, unit included, e.g. screw_torque_nm")
    value: float = Field(description="Value in the channel's unit")
    source: str = Field("http", description="http, can, replay, simulator")


class ReadingsBatch(_In):
    readings: list[ReadingIn] = Field(min_length=1, max_length=MAX_BATCH_READINGS,
                                      description=f"Up to {MAX_BATCH_READINGS:,} readings")


class IngestPublic(BaseModel):
    received: int = Field(description="Readings in the request")
    stored: int = Field(description="Readings newly stored")
    duplicates: int = Field(description="Readings already stored (same feeder, channel, time)")
    derived: int = Field(description="screw_torque_nm readings derived from motor_torque_pct")


class Point(BaseModel):
    time: datetime
    value: float
    source: str


class Bucket(BaseModel):
    start: datetime
    min: float
    max: float
    mean: float
    count: int


class ReadingsPublic(BaseModel):
    feeder_id: int
    channel: str
    points: list[Point] | None = None
    buckets: list[Bucket] | None = None
    bucket_s: float | None = None


class ErrorItem(BaseModel):
    field: str
    reason: str
    index: int | None = None
