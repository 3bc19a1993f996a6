"""Typed numpy arrays inside pydantic messages.

On the wire an array is a msgpack map ``{"dtype": "float32", "shape": [N, 3], "data": <bin>}``:
``dtype`` is a numpy dtype name, the bytes are little-endian in C order, and ``len(data)`` must equal
``prod(shape) * itemsize``. No pickle, ever. In Python a field holds a plain ``np.ndarray``.

Declare a field as ``points_m: Array(np.float32, (None, 3))``: ``None`` leaves an axis free,
``finite=True`` (the default for floats) rejects NaN and infinity.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from pydantic import GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic_core import PydanticCustomError, core_schema

#: The dtypes that may travel. Everything else (object, complex, datetime, strings) is refused.
WIRE_DTYPES = (
    "bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64",
    "float16", "float32", "float64",
)


#: Largest magnitude of a value in a finite float array [choice]: metres, pixels, scores of this
#: robot are far below it, and its square stays finite even in float32.
MAX_ABS_VALUE = 1e9


@dataclass(frozen=True)
class ArraySpec:
    """What one array field accepts: exact dtype, shape with free axes (None), finiteness."""

    dtype: str
    shape: tuple[int | None, ...] | None = None  # None: any rank
    finite: bool = True

    def describe(self) -> str:
        shape = "any" if self.shape is None else "(" + ", ".join("N" if s is None else str(s) for s in self.shape) + ")"
        return f"{self.dtype} array of shape {shape}"

    # -- validation -------------------------------------------------------------------------
    def from_wire(self, value: dict) -> np.ndarray:
        """A wire map to an array. Strict: the dtype must be exactly the declared one."""
        if set(value) != {"dtype", "shape", "data"}:
            raise PydanticCustomError("array_fields", "array map must have exactly the keys dtype, shape, data; got {keys}",
                                      {"keys": sorted(map(str, value))})
        dtype, shape, data = value["dtype"], value["shape"], value["data"]
        if dtype != self.dtype:
            raise PydanticCustomError("array_dtype", "expected dtype {want}, got '{got}'", {"want": self.dtype, "got": dtype})
        if not isinstance(shape, (list, tuple)) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape):
            raise PydanticCustomError("array_shape", "shape must be a list of non-negative integers, got '{got}'", {"got": shape})
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise PydanticCustomError("array_data", "data must be raw bytes (msgpack bin), got {got}", {"got": type(data).__name__})
        np_dtype = np.dtype(dtype).newbyteorder("<")
        expected = int(np.prod(shape, dtype=np.int64)) * np_dtype.itemsize
        if len(data) != expected:
            raise PydanticCustomError("array_size", "data holds {got} bytes but dtype {dtype} and shape {shape} need {want}",
                                      {"got": len(data), "dtype": dtype, "shape": list(shape), "want": expected})
        array = np.frombuffer(data, dtype=np_dtype).reshape(shape)
        return self.check(array.astype(np_dtype.newbyteorder("="), copy=False))

    def from_python(self, value: Any) -> np.ndarray:
        """A Python value (ndarray or nested lists) to an array of the declared dtype.

        Python callers may pass any dtype that casts to the declared one without changing its kind
        (float64 -> float32 is fine, float -> int is not): the wire itself is strict.
        """
        array = np.asarray(value)
        target = np.dtype(self.dtype)
        if array.dtype != target:
            if array.dtype == object or not np.can_cast(array.dtype, target, casting="same_kind"):
                raise PydanticCustomError("array_dtype", "expected dtype {want}, got {got} (no safe cast)",
                                          {"want": self.dtype, "got": str(array.dtype)})
            array = array.astype(target)
        return self.check(np.ascontiguousarray(array))

    def check(self, array: np.ndarray) -> np.ndarray:
        if self.shape is not None:
            if array.ndim != len(self.shape) or any(w is not None and w != g for w, g in zip(self.shape, array.shape)):
                raise PydanticCustomError("array_shape", "expected {want}, got shape {got}",
                                          {"want": self.describe(), "got": list(array.shape)})
        # One pass for both: NaN fails the comparison, and so does inf or a huge value (1e38 m squared
        # overflows float32 downstream and ends in an `internal` error instead of a bad_request).
        if self.finite and array.dtype.kind == "f" and array.size and not (np.abs(array) <= MAX_ABS_VALUE).all():
            bad = int(np.count_nonzero(~(np.abs(array) <= MAX_ABS_VALUE)))
            raise PydanticCustomError("array_finite", "{bad} non-finite value(s) (NaN, inf, or beyond +-{limit:g}) "
                                      "where finite numbers are required", {"bad": bad, "limit": MAX_ABS_VALUE})
        return array

    # -- pydantic hooks ---------------------------------------------------------------------
    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        def validate(value: Any) -> np.ndarray:
            if isinstance(value, dict):
                return self.from_wire(value)
            return self.from_python(value)

        return core_schema.no_info_plain_validator_function(
            validate, serialization=core_schema.plain_serializer_function_ser_schema(to_wire, when_used="always"))

    def __get_pydantic_json_schema__(self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler) -> dict:
        shape_items: dict[str, Any] = {"type": "integer", "minimum": 0}
        shape_schema: dict[str, Any] = {"type": "array", "items": shape_items}
        if self.shape is not None:
            shape_schema = {
                "type": "array", "minItems": len(self.shape), "maxItems": len(self.shape),
                "prefixItems": [shape_items if s is None else {"const": s} for s in self.shape],
            }
        return {
            "type": "object",
            "description": f"numpy {self.describe()}; data = little-endian C-order bytes (msgpack bin)"
                           + (f"; all values finite, |x| <= {MAX_ABS_VALUE:g}" if self.finite and self.dtype.startswith("float") else ""),
            "required": ["dtype", "shape", "data"],
            "additionalProperties": False,
            "properties": {
                "dtype": {"const": self.dtype},
                "shape": shape_schema,
                "data": {"type": "string", "contentMediaType": "application/octet-stream",
                         "description": "msgpack bin: prod(shape) * itemsize bytes"},
            },
            "x-ndarray": {"dtype": self.dtype, "shape": None if self.shape is None else list(self.shape)},
        }


def to_wire(array: np.ndarray) -> dict:
    """An array as its wire map (see the module docstring)."""
    little = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
    # A memoryview, not tobytes(): msgpack packs it as bin without an extra copy (10x faster at 4 MB).
    return {"dtype": str(array.dtype.name), "shape": list(array.shape), "data": memoryview(little.reshape(-1)).cast("B")}


def Array(dtype: type | str, shape: tuple[int | None, ...] | None = None, *, finite: bool = True) -> Any:
    """A pydantic field type holding an ``np.ndarray`` with a fixed dtype and (partly) fixed shape."""
    name = np.dtype(dtype).name
    if name not in WIRE_DTYPES:
        raise TypeError(f"dtype {name} cannot travel on the wire; allowed: {WIRE_DTYPES}")
    return Annotated[np.ndarray, ArraySpec(name, shape, finite)]
