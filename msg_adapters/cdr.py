"""ROS 2 messages -> CDR bytes, the same for the same message every time.

rclpy's serializer (and Fast DDS when it publishes a message object) leaves the alignment padding
between fields uninitialised: the bytes after a string or before a float64 are whatever the
buffer held, so the same message serialises differently from run to run, and two replays of one
bag are not byte-identical. Everything the project writes or publishes goes through
`serialize_message` instead, which writes the padding as zeros. Apart from the padding the bytes
are rclpy's (plain little-endian CDR, XCDR1, as rmw_fastrtps writes it): the encapsulation header
00 01 00 00, then each primitive aligned to its own size counted from the end of that header,
strings as a uint32 length including the terminating NUL, sequences as a uint32 count, fixed
arrays without one.

`serialize_message` walks the generated class's field types (`SLOT_TYPES`, rosidl_parser's
definitions), so it needs only the message module, not rclpy.
"""
from __future__ import annotations

import functools
import struct

import numpy as np
from rosidl_parser import definition as idl

ENCAPSULATION_HEADER = b"\x00\x01\x00\x00"   # CDR_LE

# rosidl basic type name -> (struct / numpy format, size in bytes). 'char' is IDL char (a str of
# length 1 in Python); the .msg `char` type is generated as uint8.
_BASIC = {
    "boolean": ("?", 1), "octet": ("B", 1), "char": ("B", 1),
    "uint8": ("B", 1), "int8": ("b", 1), "uint16": ("H", 2), "int16": ("h", 2),
    "uint32": ("I", 4), "int32": ("i", 4), "uint64": ("Q", 8), "int64": ("q", 8),
    "float": ("f", 4), "double": ("d", 8),
}


class CdrWriter:
    """Appends CDR primitives; every alignment gap is written as zero bytes."""

    def __init__(self) -> None:
        self._chunks = [ENCAPSULATION_HEADER]
        self._size = 0

    def _add(self, data: bytes, alignment: int) -> None:
        pad = -self._size % alignment
        if pad:
            self._chunks.append(b"\x00" * pad)
        self._chunks.append(data)
        self._size += pad + len(data)

    def int32(self, value: int) -> None:
        self._add(struct.pack("<i", value), 4)

    def uint32(self, value: int) -> None:
        self._add(struct.pack("<I", value), 4)

    def boolean(self, value: bool) -> None:
        self._add(b"\x01" if value else b"\x00", 1)

    def float32s(self, values) -> None:
        self._add(struct.pack(f"<{len(values)}f", *values), 4)

    def float64s(self, values) -> None:
        self._add(struct.pack(f"<{len(values)}d", *values), 8)

    def string(self, text: str) -> None:
        data = text.encode("utf-8")
        self.uint32(len(data) + 1)
        self._add(data + b"\x00", 1)

    def primitive(self, code: str, size: int, value) -> None:
        self._add(struct.pack("<" + code, value), size)

    def primitives(self, code: str, size: int, values) -> None:
        """Many values of one basic type (numpy array, array.array, list), aligned once."""
        if isinstance(values, (bytes, bytearray, memoryview)):
            data = bytes(values)
        else:
            data = np.asarray(values, dtype="<" + code).tobytes()
        if data:
            self._add(data, size)

    def point_sequence(self, points: np.ndarray) -> None:
        """geometry_msgs/Point[] from (N, 3) float64: a count, then 3N doubles."""
        self.uint32(len(points))
        if len(points):
            self._add(np.ascontiguousarray(points, dtype="<f8").tobytes(), 8)

    def getvalue(self) -> bytes:
        return b"".join(self._chunks)


def serialize_message(msg) -> bytes:
    """CDR bytes of a generated ROS 2 message object, padding zeroed. Equal to
    rclpy.serialization.serialize_message(msg) wherever that one is defined."""
    writer = CdrWriter()
    write_message(writer, msg)
    return writer.getvalue()


@functools.cache
def _fields(cls) -> tuple[tuple[str, object], ...]:
    """(attribute, rosidl type) per field of a generated message class, in wire order."""
    slots = getattr(cls, "__slots__", None)
    types = getattr(cls, "SLOT_TYPES", None)
    if slots is None or types is None:
        raise TypeError(f"{cls.__name__} is not a generated ROS 2 message class")
    # Generated classes list the fields' slots first, then bookkeeping like _check_fields.
    return tuple(zip(slots[:len(types)], types))


def write_message(writer: CdrWriter, msg) -> None:
    fields = _fields(type(msg))
    if not fields:
        # An empty .msg is generated with one uint8 member (structure_needs_at_least_one_member).
        writer.primitive("B", 1, 0)
    for attribute, field_type in fields:
        _write_value(writer, field_type, getattr(msg, attribute))


def _basic_value(type_name: str, value):
    if type_name == "octet":
        return value[0] if isinstance(value, (bytes, bytearray)) else int(value)
    if type_name == "char" and isinstance(value, str):
        return ord(value)
    return value


def _write_value(writer: CdrWriter, field_type, value) -> None:
    if isinstance(field_type, idl.BasicType):
        code, size = _BASIC[field_type.typename]
        writer.primitive(code, size, _basic_value(field_type.typename, value))
    elif isinstance(field_type, idl.AbstractString):
        if isinstance(field_type, idl.AbstractWString):
            raise TypeError("wstring fields are not supported")
        writer.string(value)
    elif isinstance(field_type, idl.NamespacedType):
        write_message(writer, value)
    elif isinstance(field_type, idl.AbstractNestedType):
        if isinstance(field_type, idl.AbstractSequence):
            writer.uint32(len(value))
        element = field_type.value_type
        if isinstance(element, idl.BasicType):
            code, size = _BASIC[element.typename]
            if element.typename in ("octet", "char") and not isinstance(value, (bytes, bytearray)):
                value = [_basic_value(element.typename, v) for v in value]
            writer.primitives(code, size, value)
        else:
            for item in value:
                _write_value(writer, element, item)
    else:
        raise TypeError(f"unsupported field type {field_type!r}")
