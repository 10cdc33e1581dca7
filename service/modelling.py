"""The stateless model, as the API serves it: any scene in, the full result out."""

from __future__ import annotations

from model import ModelError, evaluate, scene_from_dict
from model.scene_io import SceneIn
from service.errors import FieldProblem, InvalidInputError
from service.schemas import ModelResultPublic


def evaluate_scene(body: SceneIn) -> ModelResultPublic:
    """Evaluate a validated scene; a physics refusal becomes a 422 naming ``body.<field>``."""
    try:
        result = evaluate(scene_from_dict(body.model_dump()))
    except ModelError as error:
        field = getattr(error, "field", "body")
        raise InvalidInputError([FieldProblem(f"body.{field}", getattr(error, "reason",
                                                                       str(error)))]) from None
    return ModelResultPublic.model_validate(result.as_dict())
