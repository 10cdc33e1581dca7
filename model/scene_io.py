"""The scene JSON format (SI units, strict) and its conversion to model objects.

Pydantic checks the shape and types; the model's dataclasses check the physics. Both report
the same dotted field path, e.g. ``geometry.nodes[2].x_m: must be greater than ...``.

The format is strict: a field no schema knows (a misspelling such as ``walkr_case``) is an
error naming its path, not a silently ignored extra; numbers must be JSON numbers (integers
are accepted where a float is expected; strings and booleans are not); ``trailing_flight`` must
be a JSON boolean.

>>> doc = {
...     "geometry": {"nodes": [{"x_m": 0, "case_radius_m": 0.038, "shaft_radius_m": 0.016},
...                            {"x_m": 0.5, "case_radius_m": 0.038, "shaft_radius_m": 0.016}],
...                  "hopper_end_m": 0.1, "flight_end_m": 0.3, "pitch_m": 0.0508,
...                  "flight_thickness_m": 0.0064},
...     "feedstock": {"wall_friction_angle_deg": 21.8, "internal_friction_angle_deg": 50},
...     "backpressure_pa": 273000}
>>> scene = scene_from_dict(doc)
>>> scene.trailing_flight, scene.feedstock.walker_case
(True, 1.0)
>>> scene_from_dict({"geometry": {}})
Traceback (most recent call last):
...
model.errors.ModelInputError: geometry.nodes: field required
>>> scene_from_dict({**doc, "feedstock": {**doc["feedstock"], "walkr_case": 2.0}})
Traceback (most recent call last):
...
model.errors.ModelInputError: feedstock.walkr_case: extra inputs are not permitted
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError

from model.chain import Scene, ScrewStart
from model.errors import ModelInputError
from model.feedstock import Feedstock
from model.geometry import Geometry, Node

Number = Annotated[float, Strict()]
"""A JSON number: a float, or an int (widened); never a string or a boolean"""
Flag = Annotated[bool, Strict()]
"""A JSON boolean"""


class _Schema(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class NodeIn(_Schema):
    """One profile node."""

    x_m: Number = Field(description="Axial position from the hopper inlet [m]")
    case_radius_m: Number = Field(description="Case inner radius [m]")
    shaft_radius_m: Number = Field(description="Shaft radius [m]")


class GeometryIn(_Schema):
    """Feeder geometry."""

    nodes: list[NodeIn] = Field(description="Profile nodes, x strictly increasing")
    hopper_end_m: Number = Field(description="End of the open hopper [m]")
    flight_end_m: Number = Field(description="End of the flights, start of the plug [m]")
    pitch_m: Number | list[Number] = Field(description="Screw pitch, constant or per node [m]")
    flight_thickness_m: Number = Field(description="Flight thickness [m]")

    def to_model(self) -> Geometry:
        pitch = self.pitch_m if isinstance(self.pitch_m, float) else tuple(self.pitch_m)
        return Geometry(tuple(Node(n.x_m, n.case_radius_m, n.shaft_radius_m) for n in self.nodes),
                        self.hopper_end_m, self.flight_end_m, pitch, self.flight_thickness_m)


class FeedstockIn(_Schema):
    """Bulk material."""

    wall_friction_angle_deg: Number = Field(description="Wall friction angle φ_w [deg]")
    internal_friction_angle_deg: Number = Field(description="Internal friction angle φ_i [deg]")
    walker_case: Number = Field(1.0, description="Walker distribution factor at the case [-]")
    walker_shaft: Number = Field(1.0, description="Walker distribution factor at the shaft [-]")
    name: str = Field("feedstock", description="Name")

    def to_model(self) -> Feedstock:
        return Feedstock(self.wall_friction_angle_deg, self.internal_friction_angle_deg,
                         self.walker_case, self.walker_shaft, self.name)


class SceneIn(_Schema):
    """One scene: geometry, feedstock, backpressure and options."""

    geometry: GeometryIn
    feedstock: FeedstockIn
    backpressure_pa: Number = Field(description="Backpressure at the plug outlet [Pa]")
    trailing_flight: Flag = Field(True, description="Thesis model (True) or Fig. 7.12 (False)")
    screw_speed_rad_s: Number | None = Field(None, description="Screw speed for power [rad/s]")
    screw_start: ScrewStart = Field("flight_end", description="The screw section's P_max "
                                    "(Eq. 63): flight_end (MODEL_NOTES, default) or peak "
                                    "(thesis §5.1)")

    def to_model(self) -> Scene:
        return Scene(self.geometry.to_model(), self.feedstock.to_model(), self.backpressure_pa,
                     self.trailing_flight, self.screw_speed_rad_s, self.screw_start)


def field_path(loc: tuple[int | str, ...]) -> str:
    """Dotted path with list indices, e.g. ``geometry.nodes[2].x_m``.

    >>> field_path(("geometry", "nodes", 2, "x_m"))
    'geometry.nodes[2].x_m'
    """
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


_UNION_TAGS = ("float", "list[float]", "function-after")
"""Branch names pydantic puts into the location of a union member's error"""


def _location(detail: Any) -> tuple[int | str, ...]:
    return tuple(p for p in detail["loc"] if not (isinstance(p, str) and p in _UNION_TAGS))


def first_error(error: ValidationError) -> ModelInputError:
    """The first pydantic error as a :class:`ModelInputError` (union branches collapsed).

    When the first error is one branch of a union (``pitch_m`` is a number *or* a list), the
    deepest error under the same field wins, so ``[0.05, true]`` is reported at
    ``geometry.pitch_m[1]`` rather than as "not a number" at ``geometry.pitch_m``.
    """
    details = error.errors()
    first = _location(details[0])
    detail = details[0]
    if first:
        detail = max((d for d in details if _location(d)[:len(first)] == first),
                     key=lambda d: len(_location(d)))
    message = detail["msg"][0].lower() + detail["msg"][1:]
    return ModelInputError(field_path(_location(detail)) or "scene", message)


def scene_from_dict(data: Any) -> Scene:
    """Validate a scene document (parsed JSON) and build the model's :class:`Scene`."""
    try:
        return SceneIn.model_validate(data).to_model()
    except ValidationError as error:
        raise first_error(error) from None
