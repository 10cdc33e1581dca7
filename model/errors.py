"""The model's exceptions and warnings: one small hierarchy, every message names a field.

``ModelError`` is the root. Input that the model cannot accept raises ``ModelInputError`` with
the dotted path of the offending field (``geometry.nodes[2].x_m``) and the reason; results a
float cannot hold raise ``ModelRangeError``; a numerical integrator that fails raises
``ModelIntegrationError``. Conditions the model survives but an engineer should know about are
returned as :class:`ModelWarning` items in the result, each with a stable ``code``.
"""

from __future__ import annotations

from dataclasses import dataclass


class ModelError(ValueError):
    """Root of the model's exceptions."""


class ModelInputError(ModelError):
    """An input the model cannot accept.

    >>> str(ModelInputError("geometry.pitch_m", "must be > 0, got -1"))
    'geometry.pitch_m: must be > 0, got -1'
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class ModelRangeError(ModelError):
    """A result that would overflow a float (e.g. a long plug at high friction)."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class ModelIntegrationError(ModelError):
    """A numerical integrator failed (did not finish, or gave a non-finite value)."""


@dataclass(frozen=True, slots=True)
class ModelWarning:
    """A condition the model survived but that limits trust in its numbers.

    ``code`` is stable and machine-readable; ``message`` says what happened, where, and why it
    matters.
    """

    code: str
    message: str

    def as_dict(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message}


class WarningCode:
    """The stable warning codes the model emits (see ``docs/model.md``)."""

    WALL_FRICTION_CAPPED = "WALL_FRICTION_CAPPED"
    PRESSURE_FALLS_UPSTREAM = "PRESSURE_FALLS_UPSTREAM"
    PEAK_NOT_AT_FLIGHT_END = "PEAK_NOT_AT_FLIGHT_END"
    NARROW_ANNULUS = "NARROW_ANNULUS"
    STEEP_TAPER = "STEEP_TAPER"
    SHAFT_TAPER_IN_PLUG = "SHAFT_TAPER_IN_PLUG"
    NO_PLUG = "NO_PLUG"
    EXTREME_GROWTH = "EXTREME_GROWTH"
    ODE_TOLERANCE_NOT_MET = "ODE_TOLERANCE_NOT_MET"

    ALL: tuple[str, ...] = (
        WALL_FRICTION_CAPPED,
        PRESSURE_FALLS_UPSTREAM,
        PEAK_NOT_AT_FLIGHT_END,
        NARROW_ANNULUS,
        STEEP_TAPER,
        SHAFT_TAPER_IN_PLUG,
        NO_PLUG,
        EXTREME_GROWTH,
        ODE_TOLERANCE_NOT_MET,
    )
