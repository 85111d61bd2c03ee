"""DroneCAN serialisation compiled at import from the ``dronecan`` package's parsed DSDL.

For a message type, :func:`compile_message` walks the type definition the ``dronecan`` package
parsed from its DSDL files (field names, bit lengths, signedness, cast modes, float widths,
arrays and their sizes) and generates, as Python source compiled once, a packer and an
unpacker with every shift and mask a constant (the way ``dronecan_dsdlc`` generates C for
ArduPilot, and libcanard's ``canardEncodeScalar`` / ``canardDecodeScalar`` lay the bits out).
:func:`transfer_frames` cuts a payload into CAN frames; :func:`transfer_crc` is the transfer CRC.

Nothing of a message's layout is written here; only the DSDL rules are (UAVCAN v0 / DroneCAN
specification, "Data structure serialization" and "CAN bus transport layer"):

- fields in order, bit-packed, no padding between them; a value of n bits goes out as its
  little-endian bytes, the last byte holding only the n mod 8 high bits; bits enter the stream
  most significant first; the payload is padded with zero bits to a whole byte;
- integers two's complement; ``saturated`` casts clamp to the type's range, ``truncated`` ones
  keep the low bits (a truncated float beyond its range becomes ±inf);
- float16 from a float through float32, rounded as libcanard's
  ``canardConvertNativeFloatToFloat16`` does (ties away from zero, NaN → 0x7FFF), which is what
  ``dronecan`` and ArduPilot put on the wire; ``struct``'s ``e`` format rounds ties to even and
  writes NaN as 0x7E00, so it serves only the decoding side, where both agree exactly;
- a dynamic array is its element count in ``max_size.bit_length()`` bits, then the elements;
  tail array optimisation: the count is left out when the array is the last field of the
  message and its elements are at least 8 bits long (the receiver counts them from the length);
- transfer CRC: CRC-16-CCITT (polynomial 0x1021, initial 0xFFFF, no reflection) over the data
  type signature (8 bytes, little-endian) and then the payload: ``binascii.crc_hqx``;
- a transfer of at most 7 payload bytes is one frame; a longer one starts with its CRC
  (little-endian) and takes 7 bytes a frame; every frame ends in a tail byte: start of transfer
  0x80, end of transfer 0x40, toggle 0x20 (0 on the first frame, alternating), transfer id
  (5 bits); the 29-bit CAN id of a message is priority << 24 | data type id << 8 | source node.

Supported: booleans, integers, float16/32/64, void padding, static and dynamic arrays of those.
A type with a nested compound field or a union raises :class:`DsdlCodecError` when compiled.

Imports third-party packages only (dronecan, python-can), nothing of ours.
"""

from __future__ import annotations

import binascii
import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import dronecan
from dronecan.dsdl import ArrayType, CompoundType, PrimitiveType, VoidType

FRAME_PAYLOAD_BYTES = 7
"""Payload bytes per classic CAN frame (8 data bytes, one of them the tail byte)."""

TAIL_START, TAIL_END, TAIL_TOGGLE, TAIL_TRANSFER_ID = 0x80, 0x40, 0x20, 0x1F
"""Tail byte bits: start of transfer, end of transfer, toggle, transfer id mask."""

_F16_BITS_NAN, _F16_BITS_INF = 0x7FFF, 0x7C00
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
_BYTES = tuple(bytes((i,)) for i in range(256))


class DsdlCodecError(ValueError):
    """A DSDL type this compiler does not handle (nested compound, union, service)."""


class DsdlDecodeError(ValueError):
    """A payload that is not a valid serialisation of its type (too short, too long, an array
    longer than its maximum)."""


def float16_bits(value: float) -> int:
    """The float16 bits (0…0xFFFF) that libcanard, libuavcan and ``dronecan`` send for ``value``.

    The float is first rounded to float32; the low 12 mantissa bits are then dropped and half of
    the last float16 place added (rounding ties away from zero); subnormal halves go through a
    float32 multiply by 2⁻¹¹², as the C code does. Beyond 65504 the result is ±inf.
    """
    u: int = _U32.unpack(_F32.pack(value))[0]
    sign: int = (u >> 16) & 0x8000
    u &= 0x7FFFFFFF
    if u >= 0x7F800000:
        return sign | (_F16_BITS_NAN if u > 0x7F800000 else _F16_BITS_INF)
    u &= ~0xFFF
    if u >= 0x38800000:
        u -= 0x38000000
    else:
        u = _U32.unpack(_F32.pack(_F32.unpack(_U32.pack(u))[0] * 2.0 ** -112))[0]
    u += 0x1000
    return sign | (_F16_BITS_INF if u > 0x0F800000 else u >> 13)


def transfer_crc(payload: bytes, base_crc: int) -> int:
    """CRC of a multi-frame transfer; ``base_crc`` is :func:`signature_crc` of its type."""
    return binascii.crc_hqx(payload, base_crc)


def signature_crc(signature: int) -> int:
    """The transfer CRC's starting value for a type: CRC-16-CCITT of its 64-bit signature."""
    return binascii.crc_hqx(signature.to_bytes(8, "little"), 0xFFFF)


def message_can_id(priority: int, data_type_id: int, source_node_id: int) -> int:
    """29-bit CAN id of a (non-anonymous) message frame."""
    return (priority & 0x1F) << 24 | (data_type_id & 0xFFFF) << 8 | (source_node_id & 0x7F)


def _generate_frame_functions() -> tuple[Callable[[int, bytearray], can.Message],
                                         Callable[[can.Message], can.Message]]:
    """Two functions generated from ``can.Message``'s slots, for :class:`CanFrame`:

    - ``make(can_id, data)``: a data frame with an extended id, every other slot at the value
      ``can.Message``'s own constructor gives it (read from a frame it built, not written here);
      ``data`` (a bytearray) is kept, not copied;
    - ``copy(frame)``: every slot assigned (they hold immutable values) except ``data``, which
      gets its own bytearray.
    """
    template = can.Message(arbitration_id=0, is_extended_id=True)
    slots = sorted(set(can.Message.__slots__) - {"__weakref__", "data"})
    defaults = [f"    new.{name} = {getattr(template, name)!r}\n" for name in slots
                if name not in ("arbitration_id", "dlc")]
    source = ("def make(can_id, data):\n    new = _new(_CanFrame)\n"
              + "".join(defaults)
              + "    new.arbitration_id = can_id\n    new.data = data\n"
              + "    new.dlc = len(data)\n    return new\n\n"
              + "def copy(frame):\n    new = _new(type(frame))\n"
              + "".join(f"    new.{name} = frame.{name}\n" for name in slots)
              + "    new.data = bytearray(frame.data)\n    return new\n")
    names: dict[str, Any] = {"_new": object.__new__, "_CanFrame": CanFrame}
    exec(compile(source, "<CanFrame functions>", "exec"), names)  # noqa: S102 (generated)
    return names["make"], names["copy"]


class CanFrame(can.Message):
    """A python-can frame that is made and copied cheaply: the frames of :func:`transfer_frames`.

    python-can's ``virtual`` bus deep-copies every frame for every receiver; ``can.Message``'s
    own ``__deepcopy__`` rebuilds the frame through its constructor and deep-copies the data
    (≈ 9 µs a copy here, the largest single cost of an in-process lockstep frame); this one
    assigns the slots and copies the data bytes (≈ 3 µs). A frame is made in ≈ 0.7 µs against
    the constructor's 1.2. Copies are ``CanFrame`` s equal to the original in every field, with
    data of their own.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> can.Message:
        return _copy_frame(self)


_make_frame, _copy_frame = _generate_frame_functions()

_TAILS = tuple(tuple((TAIL_START if i == 0 else 0) | (TAIL_END if i == count - 1 else 0)
                     | (TAIL_TOGGLE if i & 1 else 0) for i in range(count))
               for count in range(64))
"""The tail bytes of a transfer of ``count`` frames, transfer id 0 (a transfer of a type we
compile takes far fewer than 64 frames)."""


def transfer_frames(can_id: int, payload: bytes, transfer_id: int,
                    base_crc: int) -> list[can.Message]:
    """Classic CAN frames (extended id, :class:`CanFrame`) of one transfer of ``payload``."""
    tid = transfer_id & TAIL_TRANSFER_ID
    if len(payload) <= FRAME_PAYLOAD_BYTES:
        data = bytearray(payload)
        data.append(TAIL_START | TAIL_END | tid)
        return [_make_frame(can_id, data)]
    crc = binascii.crc_hqx(payload, base_crc)
    buffer = _BYTES[crc & 0xFF] + _BYTES[crc >> 8] + payload
    frames: list[can.Message] = []
    start = 0
    for tail in _TAILS[(len(buffer) + FRAME_PAYLOAD_BYTES - 1) // FRAME_PAYLOAD_BYTES]:
        data = bytearray(buffer[start:start + FRAME_PAYLOAD_BYTES])
        data.append(tail | tid)
        frames.append(_make_frame(can_id, data))
        start += FRAME_PAYLOAD_BYTES
    return frames


@dataclass(frozen=True)
class MessageCodec:
    """Packer and unpacker of one DSDL message type, generated from its definition.

    ``pack(*values)`` takes one value per field (void fields excepted) in DSDL order (arrays as
    sequences) and returns the payload; ``unpack(payload)`` returns the tuple of field values
    (arrays as tuples) or raises :class:`DsdlDecodeError`. ``source`` is the generated code.
    """

    dsdl_type: Any
    full_name: str
    data_type_id: int
    signature: int
    base_crc: int
    field_names: tuple[str, ...]
    fixed_bytes: int | None
    pack: Callable[..., bytes]
    unpack: Callable[[bytes], tuple[Any, ...]]
    source: str

    def field_type(self, name: str) -> Any:
        """The parsed DSDL type of field ``name`` (``dronecan.dsdl`` PrimitiveType, ArrayType)."""
        for field in self.dsdl_type.fields:
            if field.name == name:
                return field.type
        raise KeyError(f"{self.full_name} has no field {name!r}")

    def field_range(self, name: str) -> tuple[Any, Any]:
        """The (min, max) of primitive field ``name`` (or of an array field's elements)."""
        kind = self.field_type(name)
        if isinstance(kind, ArrayType):
            kind = kind.value_type
        low, high = kind.value_range
        return low, high


class _Source:
    """Lines of generated Python with indentation."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.depth = 1

    def add(self, line: str) -> None:
        self.lines.append("    " * self.depth + line)


def _stream_bits(x: str, bitlen: int) -> str:
    """Expression: the n-bit unsigned ``x`` rearranged in stream order (LE bytes, MSB first)."""
    if bitlen <= 8:
        return x
    whole, rest = divmod(bitlen, 8)
    terms = []
    for i in range(whole):
        byte = f"{x} & 0xFF" if i == 0 else f"({x} >> {8 * i}) & 0xFF"
        shift = bitlen - 8 * (i + 1)
        terms.append(f"(({byte}) << {shift})" if shift else f"({byte})")
    if rest:
        terms.append(f"({x} >> {8 * whole})")
    return " | ".join(terms)


def _read_bits(bits_after: int | str, bitlen: int) -> str:
    """Expression: the n-bit unsigned value whose stream position leaves ``bits_after`` (bits, a
    constant or an expression) to the end of the big-endian integer ``P``."""
    terms = []
    for i in range(0, bitlen, 8):
        width = min(8, bitlen - i)
        shift = (str(bits_after - i - width) if isinstance(bits_after, int)
                 else f"({bits_after} - {i + width})")
        chunk = f"((P >> {shift}) & {hex((1 << width) - 1)})"
        terms.append(f"({chunk} << {i})" if i else chunk)
    return " | ".join(terms)


_FLOAT_STRUCTS = {16: "e", 32: "f", 64: "d"}
_UINT_STRUCTS = {8: "B", 16: "H", 32: "I", 64: "Q"}
_INT_STRUCTS = {8: "b", 16: "h", 32: "i", 64: "q"}


def _to_unsigned(t: PrimitiveType, x: str, out: _Source, names: dict[str, Any]) -> None:
    """Statements turning the value in variable ``x`` into its unsigned wire bits (in ``x``)."""
    bits, mask = t.bitlen, (1 << t.bitlen) - 1
    low, high = t.value_range
    saturated = t.cast_mode == PrimitiveType.CAST_MODE_SATURATED
    if t.kind == PrimitiveType.KIND_BOOLEAN:
        out.add(f"{x} = 1 if {x} else 0")
    elif t.kind in (PrimitiveType.KIND_UNSIGNED_INT, PrimitiveType.KIND_SIGNED_INT):
        out.add(f"{x} = _index({x})")
        if saturated:
            out.add(f"{x} = {low} if {x} < {low} else {high} if {x} > {high} else {x}")
        if low < 0 or not saturated:
            out.add(f"{x} &= {hex(mask)}")
    else:
        if saturated:
            out.add(f"{x} = {low!r} if {x} < {low!r} else {high!r} if {x} > {high!r} else {x}")
        else:
            out.add(f"{x} = {x} if _isnan({x}) else _ninf if {x} < {low!r} "
                    f"else _inf if {x} > {high!r} else {x}")
        if bits == 16:
            out.add(f"{x} = _float16_bits({x})")
        else:
            fmt, ufmt = _FLOAT_STRUCTS[bits], _UINT_STRUCTS[bits]
            names[f"_pack_{fmt}"] = struct.Struct("<" + fmt).pack
            names[f"_unpack_{ufmt}"] = struct.Struct("<" + ufmt).unpack
            out.add(f"{x} = _unpack_{ufmt}(_pack_{fmt}({x}))[0]")


def _from_unsigned(t: PrimitiveType, u: str, names: dict[str, Any]) -> str:
    """Expression: the field value from its unsigned wire bits (expression ``u``)."""
    if t.kind == PrimitiveType.KIND_BOOLEAN:
        return f"bool({u})"
    if t.kind == PrimitiveType.KIND_UNSIGNED_INT:
        return u
    if t.kind == PrimitiveType.KIND_SIGNED_INT:
        half = 1 << (t.bitlen - 1)
        return f"((({u}) ^ {half}) - {half})"
    fmt, ufmt = _FLOAT_STRUCTS[t.bitlen], _UINT_STRUCTS[t.bitlen]
    names[f"_pack_{ufmt}"] = struct.Struct("<" + ufmt).pack
    names[f"_unpack_{fmt}"] = struct.Struct("<" + fmt).unpack
    return f"_unpack_{fmt}(_pack_{ufmt}({u}))[0]"


def _aligned_struct(t: PrimitiveType) -> str | None:
    """The ``struct`` format of a primitive that can be read straight from whole bytes."""
    if t.kind == PrimitiveType.KIND_FLOAT:
        return _FLOAT_STRUCTS[t.bitlen]
    if t.kind == PrimitiveType.KIND_UNSIGNED_INT:
        return _UINT_STRUCTS.get(t.bitlen)
    if t.kind == PrimitiveType.KIND_SIGNED_INT:
        return _INT_STRUCTS.get(t.bitlen)
    return None


def _check_supported(t: Any) -> None:
    if t.kind != CompoundType.KIND_MESSAGE:
        raise DsdlCodecError(f"{t.full_name}: only message types are compiled")
    if t.union:
        raise DsdlCodecError(f"{t.full_name}: unions are not supported")
    for field in t.fields:
        kind = field.type.value_type if isinstance(field.type, ArrayType) else field.type
        if not isinstance(kind, PrimitiveType | VoidType) or (
                isinstance(field.type, ArrayType) and isinstance(kind, VoidType)):
            raise DsdlCodecError(f"{t.full_name}.{field.name}: {field.type} is not supported "
                                 "(only primitives, void and arrays of primitives)")


def _generate_pack(t: Any, names: dict[str, Any]) -> str:
    """Source of ``pack(*fields) -> bytes``: the stream built as one big-endian integer."""
    args = [f"f_{f.name}" for f in t.fields if not isinstance(f.type, VoidType)]
    out = _Source()
    out.add("P = 0")
    out.add("n = 0")
    fixed_bits = 0

    def flush() -> None:
        nonlocal fixed_bits
        if fixed_bits:
            out.add(f"n += {fixed_bits}")
            fixed_bits = 0

    for position, field in enumerate(t.fields):
        ft, last = field.type, position == len(t.fields) - 1
        if isinstance(ft, VoidType):
            out.add(f"P <<= {ft.bitlen}")
            fixed_bits += ft.bitlen
            continue
        x = f"f_{field.name}"
        if isinstance(ft, PrimitiveType):
            _to_unsigned(ft, x, out, names)
            out.add(f"P = (P << {ft.bitlen}) | {_stream_bits(x, ft.bitlen)}")
            fixed_bits += ft.bitlen
            continue
        element, size = ft.value_type, ft.max_size
        if ft.mode == ArrayType.MODE_STATIC:
            out.add(f"{x} = tuple({x}[:{size}])")
            out.add(f"{x} += ({'0.0' if element.kind == PrimitiveType.KIND_FLOAT else '0'},)"
                    f" * ({size} - len({x}))")
        else:
            out.add(f"if len({x}) > {size}:")
            out.add(f"    raise ValueError(f'{t.full_name}.{field.name}: at most {size} "
                    f"elements, got {{len({x})}}')")
            if not (last and element.get_min_bitlen() >= 8):
                width = size.bit_length()
                out.add(f"c = len({x})")
                out.add(f"P = (P << {width}) | {_stream_bits('c', width)}")
                fixed_bits += width
        flush()
        out.add(f"for x in {x}:")
        out.depth += 1
        _to_unsigned(element, "x", out, names)
        out.add(f"P = (P << {element.bitlen}) | {_stream_bits('x', element.bitlen)}")
        out.depth -= 1
        out.add(f"n += {element.bitlen} * len({x})")
    flush()
    out.add("pad = -n & 7")
    out.add("return (P << pad).to_bytes((n + pad) >> 3, 'big')")
    return f"def pack({', '.join(args)}):\n" + "\n".join(out.lines) + "\n"


def _generate_unpack(t: Any, fixed_bytes: int | None, names: dict[str, Any]) -> str:
    """Source of ``unpack(payload) -> tuple``: reads from one big-endian integer ``P``."""
    out = _Source()
    out.add("L = len(payload) << 3")
    if fixed_bytes is not None:
        out.add(f"if L != {fixed_bytes * 8}:")
        out.add(f"    raise _DecodeError(f'{t.full_name}: {fixed_bytes} bytes expected, "
                f"got {{L >> 3}}')")
    out.add("P = int.from_bytes(payload, 'big')")
    values = []
    position: int | None = 0  # constant bit position while the layout is still fixed

    def at(offset: int) -> int | str:
        """Bits (constant or expression) from stream position (current + offset) to the end."""
        if position is not None:
            if fixed_bytes is not None:
                return fixed_bytes * 8 - position - offset
            return f"L - {position + offset}"
        return f"L - p - {offset}"

    for index, field in enumerate(t.fields):
        ft, last = field.type, index == len(t.fields) - 1
        if isinstance(ft, VoidType):
            if position is not None:
                position += ft.bitlen
            else:
                out.add(f"p += {ft.bitlen}")
            continue
        v = f"v{index}"
        values.append(v)
        if isinstance(ft, PrimitiveType):
            fmt = _aligned_struct(ft)
            if fixed_bytes is None:
                out.add(f"if {at(ft.bitlen)} < 0:")
                out.add(f"    raise _DecodeError('{t.full_name}.{field.name}: payload too short')")
            if position is not None and position % 8 == 0 and fmt is not None:
                names[f"_from_{fmt}"] = struct.Struct("<" + fmt).unpack_from
                out.add(f"{v} = _from_{fmt}(payload, {position // 8})[0]")
            else:
                out.add(f"{v} = {_from_unsigned(ft, _read_bits(at(0), ft.bitlen), names)}")
            if position is not None:
                position += ft.bitlen
            else:
                out.add(f"p += {ft.bitlen}")
            continue
        element, size, bits = ft.value_type, ft.max_size, ft.value_type.bitlen
        if position is not None:
            out.add(f"p = {position}")
            position = None
        if ft.mode == ArrayType.MODE_STATIC:
            out.add(f"c = {size}")
        elif last and element.get_min_bitlen() >= 8:
            out.add(f"c, rest = divmod(L - p, {bits})")
            out.add("if rest >= 8 or c < 0:")
            out.add(f"    raise _DecodeError(f'{t.full_name}.{field.name}: "
                    f"{{rest}} bits left over')")
        else:
            width = size.bit_length()
            out.add(f"if {at(width)} < 0:")
            out.add(f"    raise _DecodeError('{t.full_name}.{field.name}: payload too short')")
            out.add(f"c = {_read_bits(at(0), width)}")
            out.add(f"p += {width}")
        out.add(f"if c > {size} or L - p - c * {bits} < 0:")
        out.add(f"    raise _DecodeError(f'{t.full_name}.{field.name}: {{c}} elements do not "
                f"fit (at most {size})')")
        read = _from_unsigned(element, _read_bits("s", bits), names)
        out.add(f"{v} = tuple([{read} for s in range(L - p, L - p - c * {bits}, -{bits})])")
        out.add(f"p += c * {bits}")
    if fixed_bytes is None:
        end = str(position) if position is not None else "p"
        out.add(f"if ({end} + 7) >> 3 != L >> 3:")
        out.add(f"    raise _DecodeError(f'{t.full_name}: {{L >> 3}} bytes hold more than "
                f"the fields')")
    out.add(f"return ({', '.join(values)}{',' if len(values) == 1 else ''})")
    return "def unpack(payload):\n" + "\n".join(out.lines) + "\n"


def compile_message(dronecan_type: Any) -> MessageCodec:
    """Generate and compile the codec of a message type (``dronecan.uavcan...`` class)."""
    t = dronecan_type
    _check_supported(t)
    fixed = t.get_min_bitlen() == t.get_max_bitlen()
    fixed_bytes = (t.get_max_bitlen() + 7) // 8 if fixed else None
    names: dict[str, Any] = {
        "_index": operator.index, "_isnan": math.isnan, "_inf": math.inf, "_ninf": -math.inf,
        "_float16_bits": float16_bits, "_DecodeError": DsdlDecodeError}
    source = _generate_pack(t, names) + "\n" + _generate_unpack(t, fixed_bytes, names)
    exec(compile(source, f"<dsdl {t.full_name}>", "exec"), names)  # noqa: S102 (generated)
    signature = t.get_data_type_signature()
    return MessageCodec(
        dsdl_type=t, full_name=t.full_name, data_type_id=t.default_dtid, signature=signature,
        base_crc=signature_crc(signature),
        field_names=tuple(f.name for f in t.fields if not isinstance(f.type, VoidType)),
        fixed_bytes=fixed_bytes, pack=names["pack"], unpack=names["unpack"], source=source)


def is_message_type(data_type_id: int) -> bool:
    """True if the DSDL ``dronecan`` loaded defines a message with this data type id."""
    return (data_type_id, CompoundType.KIND_MESSAGE) in dronecan.DATATYPES
