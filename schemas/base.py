"""The base of every message: strict validation, a schema name and a version.

A message class states ``schema_name`` and ``schema_version``; both travel in the envelope that the
codec wraps around the body (see ``schemas/codec.py``). Bump the version when a field changes
meaning or a required field is added; the decoder refuses any other version.
"""
from __future__ import annotations

from typing import Annotated, Any, ClassVar

from pydantic import BaseModel, BeforeValidator, ConfigDict

#: schema name -> message class, filled as message classes are defined.
REGISTRY: dict[str, type["Message"]] = {}


def _list_to_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


#: Fixed-length float vectors. msgpack and JSON carry them as arrays (lists); strict pydantic wants
#: tuples, so lists are turned into tuples first, the float checks stay strict.
tuple_from_list = BeforeValidator(_list_to_tuple)
Vector3 = Annotated[tuple[float, float, float], tuple_from_list]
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
