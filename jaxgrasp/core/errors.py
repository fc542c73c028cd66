"""The error of an input that cannot be used, named by its field."""

from __future__ import annotations


class FieldError(ValueError):
    """An input that cannot be used: `field` names it ("object.r", "fingertips[1].radius",
    ...), `message` says what was expected; str() reads "<field>: <message>".

    The robot layer's errors (hands, hand descriptions, objects, point clouds)
    are FieldErrors, so one can be re-raised as another under a wider field
    name without re-parsing its text."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message
