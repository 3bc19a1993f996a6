"""The base of every message: strict validation, a schema name and a version.

A message class states ``schema_name`` and ``schema_version``; both travel in the envelope that the
codec wraps around the body (see ``schemas/codec.py``). Bump the version when a field changes
meaning or a required field is added; the decoder refuses any other version.
"""
from __future__ import annotations

from typing import Annotated, Any, ClassVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

#: schema name -> message class, filled as message classes are defined.
REGISTRY: dict[str, type["Message"]] = {}


def _list_to_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


#: Fixed-length float vectors. msgpack and JSON carry them as arrays (lists); strict pydantic wants
#: tuples, so lists are turned into tuples first, the float checks stay strict.
tuple_from_list = BeforeValidator(_list_to_tuple)
#: [choice] Largest coordinate of a position (m): no frame of this robot is 10 km from another, and
#: a bound keeps 1e308 (finite, but inf once squared) out of the geometry behind the wire.
MAX_COORDINATE_M = 1e4
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Vector3 = Annotated[tuple[Coordinate, Coordinate, Coordinate], tuple_from_list]
#: [choice] A pixel coordinate (u or v): an image side is at most 8192 px (schemas/sensing.py); the
#: bound is loose so that "outside the image" is the handler's typed answer, but it keeps 1e308 out.
MAX_PIXEL_COORDINATE = 1e6
PixelCoordinate = Annotated[float, Field(ge=-MAX_PIXEL_COORDINATE, le=MAX_PIXEL_COORDINATE)]
PixelUV = tuple[PixelCoordinate, PixelCoordinate]
"""(u = column, v = row) in an image, pixels."""
Quaternion = Annotated[tuple[float, float, float, float], tuple_from_list]


class Struct(BaseModel):
    """A typed part of a message. Strict: no string-to-number coercion, no unknown fields, no NaN."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True,
                              arbitrary_types_allowed=True, use_attribute_docstrings=True)


class Message(Struct):
    """A top-level message: what a payload on the wire holds."""

    schema_name: ClassVar[str]
    schema_version: ClassVar[int]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("schema_name")
        if name is None:
            return  # an abstract intermediate class
        if name in REGISTRY and REGISTRY[name] is not cls:
            raise TypeError(f"schema name {name!r} is used by {REGISTRY[name].__qualname__} and {cls.__qualname__}")
        REGISTRY[name] = cls
