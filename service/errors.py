"""The service's exceptions; the API maps each to one HTTP status with field paths."""

from __future__ import annotations

from dataclasses import dataclass

from core.errors import PlugWatchError


@dataclass(frozen=True, slots=True)
class FieldProblem:
    """One bad field: its dotted path, why, and for batches the item's index."""

    field: str
    reason: str
    index: int | None = None

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"field": self.field, "reason": self.reason}
        if self.index is not None:
            out["index"] = self.index
        return out


class ServiceError(PlugWatchError):
    """Root of the service's exceptions; ``status`` is the HTTP status it maps to."""

    status = 400


class NotFoundError(ServiceError):
    status = 404

    def __init__(self, kind: str, ident: object) -> None:
        super().__init__(f"{kind} {ident} not found")


class ConflictError(ServiceError):
    status = 409


class InvalidInputError(ServiceError):
    """Input that parsed but makes no sense; carries every problem found."""

    status = 422

    def __init__(self, problems: list[FieldProblem]) -> None:
        self.problems = problems
        first = problems[0]
        super().__init__(f"{first.field}: {first.reason}"
                         + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))


class MissingInputError(ServiceError):
    """A prediction lacks an input (no feedstock, no reactor pressure): says what to supply."""

    status = 409
