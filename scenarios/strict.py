"""Strict numbers in scenario, sweep and fault files: a boolean is not a number.

pydantic's lax mode turns ``true`` into ``1`` (an int field) or ``1.0`` (a
float field) and the text ``"5"`` into a number; in a file a user wrote,
that hides a mistake (``duration_s = true`` became a 1 s episode,
``seeds = [true, false]`` became seeds 1 and 0).  :func:`reject_loose_numbers`
is a ``mode="before"`` validator for every field: where the field's type
holds no ``bool`` (or no ``str``), a boolean (or text) anywhere in the value
is rejected before pydantic converts it.
"""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel, ValidationInfo


def _leaf_types(annotation: Any) -> set[Any]:
    """The classes a type annotation is made of (through Optional, unions, containers)."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _leaf_types(typing.get_args(annotation)[0])
    if origin is typing.Literal:
        return {type(v) for v in typing.get_args(annotation)}
    args = typing.get_args(annotation)
    if origin is None or not args:
        return {annotation}
    out: set[Any] = set()
    if origin not in (typing.Union, types.UnionType):
        out.add(origin)
    for arg in args:
        out |= _leaf_types(arg)
    return out


def _contains(value: Any, kind: type) -> bool:
    if isinstance(value, kind):
        return True
    if isinstance(value, list | tuple):
        return any(_contains(v, kind) for v in value)
    return False


def reject_loose_numbers(cls: type[BaseModel], value: Any, info: ValidationInfo) -> Any:
    """Reject a boolean (or text) where the field's type holds only numbers.

    Raises
    ------
    ValueError
        The value is, or a list of it holds, a boolean where the field takes
        no boolean, or text where it takes only numbers.
    """
    field = cls.model_fields.get(info.field_name or "")
    if field is None:
        return value
    leaves = _leaf_types(field.annotation)
    numeric = {int, float} & leaves
    if not numeric:
        return value
    if bool not in leaves and _contains(value, bool):
        raise ValueError(f"must be a number, not a boolean (got {value!r})")
    if str not in leaves and not (leaves - {int, float, list, tuple, type(None)}):
        if _contains(value, str):
            raise ValueError(f"must be a number, not text (got {value!r})")
    return value
