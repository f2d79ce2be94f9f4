"""Wire protocol between the PointGrasp host and the glove's microcontroller.

Every message travels as one frame::

    0x00 | COBS( version u8 | type u8 | seq u16 | payload ... | crc u16 ) | 0x00

* COBS (Cheshire & Baker, "Consistent Overhead Byte Stuffing", IEEE/ACM ToN 1999) removes
  every 0x00 from the body, so 0x00 only ever delimits frames and a receiver that lost
  sync recovers at the next 0x00.
* The frame is sent with a *leading and a trailing* delimiter: a corrupted or truncated frame
  is then always closed by the next frame's leading 0x00, so one damaged byte can only ever
  destroy the frame it belongs to, never the next one.
* ``crc`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor;
  ``binascii.crc_hqx(data, 0xFFFF)``) over version..payload. All integers are little-endian.
* The payload length is implied by the frame; each message type has a fixed (or, for
  GRASP/STATUS, motor-count-derived) length and anything else is rejected.

The full specification (byte tables, state machine, timings) is ``docs/protocol.md``.

Cost: encoding and decoding are O(frame length); a frame is at most ``MAX_ENCODED_LEN`` + 2
bytes, so the decoder's buffer is bounded whatever arrives on the wire.
"""

from __future__ import annotations

import binascii
import enum
import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar, Union

__all__ = [
    "DELIMITER",
    "GLOVE_MESSAGE_TYPES",
    "HOST_MESSAGE_TYPES",
    "LATCHING_FAULTS",
    "MAX_BODY_LEN",
    "MAX_ENCODED_LEN",
    "MAX_MOTORS",
    "MAX_PAYLOAD_LEN",
    "PROTOCOL_VERSION",
    "Ack",
    "Arm",
    "ClearFault",
    "DecodeError",
    "DecodeErrorKind",
    "Fault",
    "Frame",
    "FrameDecoder",
    "GetStatus",
    "GloveError",
    "GloveHello",
    "GloveProtocolError",
    "GloveState",
    "Grasp",
    "Heartbeat",
    "HostHello",
    "Message",
    "MsgType",
    "Nak",
    "NakReason",
    "Release",
    "Status",
    "Stop",
    "cobs_decode",
    "cobs_encode",
    "crc16_ccitt_false",
    "encode",
    "q16_from_unit",
    "unit_from_q16",
]

PROTOCOL_VERSION = 1
"""Value of the version byte. The header layout (version, type, seq) is frozen across versions
so that a receiver can always NAK a frame of an unknown version with the right seq."""

DELIMITER = 0x00
MAX_MOTORS = 8
MAX_PAYLOAD_LEN = 64
HEADER_LEN = 4  # version, type, seq (u16)
CRC_LEN = 2
MIN_BODY_LEN = HEADER_LEN + CRC_LEN
MAX_BODY_LEN = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN
MAX_ENCODED_LEN = MAX_BODY_LEN + MAX_BODY_LEN // 254 + 1
"""Longest COBS-encoded body (delimiters excluded) a receiver must accept: 71 bytes."""

_Q16_MAX = 0xFFFF
_U16_MAX = 0xFFFF
_U32_MAX = 0xFFFF_FFFF


class GloveError(Exception):
    """Base class of every error raised by the glove link (protocol, driver, simulator)."""


class GloveProtocolError(GloveError):
    """The peer sent something that is valid on the wire but breaks the protocol's rules
    (wrong protocol version, reply of the wrong type, ...)."""


class MsgType(enum.IntEnum):
    """Message type byte. Host -> glove types are < 0x80, glove -> host types are >= 0x80."""

    HELLO = 0x01
    ARM = 0x02
    HEARTBEAT = 0x03
    GRASP = 0x04
    RELEASE = 0x05
    STOP = 0x06
    CLEAR_FAULT = 0x07
    GET_STATUS = 0x08
    GLOVE_HELLO = 0x81
    STATUS = 0x82
    ACK = 0x83
    NAK = 0x84


class GloveState(enum.IntEnum):
    """Glove state machine (see docs/protocol.md, "State machine")."""

    BOOT = 0
    DISARMED = 1
    ARMED_IDLE = 2
    CLOSING = 3
    HOLDING = 4
    OPENING = 5
    STOPPED = 6
    FAULT = 7


ARMED_STATES = frozenset(
    {GloveState.ARMED_IDLE, GloveState.CLOSING, GloveState.HOLDING, GloveState.OPENING}
)


class Fault(enum.IntFlag):
    """Fault bitfield carried by STATUS (u16). Bits 5..15 are reserved and must be zero."""

    NONE = 0
    HOST_LOST = 0x0001  # watchdog expired while armed; latched
    OVERCURRENT = 0x0002  # a motor exceeded the hardware trip current; latched
    CLOSE_TIMEOUT = 0x0004  # closing took longer than the maximum closing time; latched
    STOP_LATCHED = 0x0008  # a STOP was received; latched
    BAD_FRAME_RATE = 0x0010  # more bad frames per second than allowed; live warning only


LATCHING_FAULTS = Fault.HOST_LOST | Fault.OVERCURRENT | Fault.CLOSE_TIMEOUT | Fault.STOP_LATCHED
_ALL_FAULT_BITS = int(LATCHING_FAULTS | Fault.BAD_FRAME_RATE)


class NakReason(enum.IntEnum):
    """Why the glove refused a command (NAK payload)."""

    BAD_LENGTH = 1  # payload length wrong for the message type
    UNKNOWN_TYPE = 2  # type byte not a host message type
    BAD_VERSION = 3  # version byte is not the glove's protocol version
    BAD_FIELD = 4  # a field holds a value outside its range
    NOT_ARMED = 5  # motion command while DISARMED (or BOOT)
    STOP_LATCHED = 6  # motion/arm command while STOPPED; send CLEAR_FAULT first
    FAULT_ACTIVE = 7  # motion/arm command while FAULT, or CLEAR_FAULT while the cause persists
    BAD_TARGET = 8  # GRASP targets would make flexion and extension pull against each other
    LIMIT_OUT_OF_RANGE = 9  # GRASP current limit above the glove's maximum
    BAD_MOTOR_COUNT = 10  # GRASP motor count differs from the glove's


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value for b"123456789" is 0x29B1)."""
    return binascii.crc_hqx(data, 0xFFFF)


def q16_from_unit(value: float) -> int:
    """Fixed-point encoding of a normalised position: 0.0 -> 0, 1.0 -> 65535.

    Raises ValueError for NaN or values outside [0, 1] (a bad target is a bug, not
    something to clamp silently).
    """
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"normalised position must be a finite number in [0, 1], got {value!r}")
    return round(value * _Q16_MAX)


def unit_from_q16(raw: int) -> float:
    """Inverse of ``q16_from_unit``."""
    return raw / _Q16_MAX


def _check_uint(name: str, value: object, max_value: int) -> int:
    # bool is an int subclass; True as a current limit is certainly a bug.
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= max_value:
        raise ValueError(f"{name} must be an integer in [0, {max_value}], got {value!r}")
    return value


def _quantised(name: str, values: Iterable[float]) -> tuple[float, ...]:
    try:
        return tuple(unit_from_q16(q16_from_unit(v)) for v in values)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None


class _PayloadError(Exception):
    """Internal: payload does not parse; carries the DecodeErrorKind to report."""

    def __init__(self, kind: DecodeErrorKind, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind
        self.detail = detail


def _expect_len(payload: bytes, expected: int, what: str) -> None:
    if len(payload) != expected:
        raise _PayloadError(
            DecodeErrorKind.BAD_LENGTH,
            f"{what} payload is {len(payload)} bytes, expected {expected}",
        )


class _EmptyMessage:
    """Mixin for messages without payload."""

    TYPE: ClassVar[MsgType]

    def _payload(self) -> bytes:
        return b""

    @classmethod
    def _parse(cls, payload: bytes) -> _EmptyMessage:
        _expect_len(payload, 0, cls.TYPE.name)
        return cls()


# ----------------------------------------------------------------------------- host -> glove


@dataclass(frozen=True)
class HostHello(_EmptyMessage):
    """Host opens a session: the glove answers with GLOVE_HELLO and forgets its duplicate
    history (a new session starts its own sequence numbers)."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO


@dataclass(frozen=True)
class Arm(_EmptyMessage):
    """DISARMED -> ARMED_IDLE (motor power on). Idempotent in the armed states."""

    TYPE: ClassVar[MsgType] = MsgType.ARM


@dataclass(frozen=True)
class Heartbeat(_EmptyMessage):
    """Keeps the glove's watchdog fed. Not acknowledged."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT


@dataclass(frozen=True)
class Release(_EmptyMessage):
    """Open the hand (flexion pays out, extension pulls) -> OPENING -> ARMED_IDLE."""

    TYPE: ClassVar[MsgType] = MsgType.RELEASE


@dataclass(frozen=True)
class Stop(_EmptyMessage):
    """Cut motor power at once; latched (state STOPPED) until CLEAR_FAULT. Never refused."""

    TYPE: ClassVar[MsgType] = MsgType.STOP


@dataclass(frozen=True)
class ClearFault(_EmptyMessage):
    """Clear latched faults / STOP -> DISARMED (the host must ARM again)."""

    TYPE: ClassVar[MsgType] = MsgType.CLEAR_FAULT


@dataclass(frozen=True)
class GetStatus(_EmptyMessage):
    """Ask for an immediate STATUS (sent right after the ACK)."""

    TYPE: ClassVar[MsgType] = MsgType.GET_STATUS


@dataclass(frozen=True)
class Grasp:
    """Move each motor to ``targets[i]`` (normalised tendon position, 0 = paid out,
    1 = fully retracted) with its current limited to ``current_limits_ma[i]``.

    Targets are quantised to the wire's u16 fixed point on construction, so a message
    compares equal to its decoded copy.
    """

    TYPE: ClassVar[MsgType] = MsgType.GRASP
    targets: tuple[float, ...]
    current_limits_ma: tuple[int, ...]

    def __post_init__(self) -> None:
        targets = _quantised("targets", self.targets)
        limits = tuple(
            _check_uint("current limit (mA)", v, _U16_MAX) for v in self.current_limits_ma
        )
        if not 1 <= len(targets) <= MAX_MOTORS:
            raise ValueError(f"GRASP needs 1..{MAX_MOTORS} motors, got {len(targets)}")
        if len(limits) != len(targets):
            raise ValueError(f"GRASP has {len(targets)} targets but {len(limits)} current limits")
        object.__setattr__(self, "targets", targets)
        object.__setattr__(self, "current_limits_ma", limits)

    def _payload(self) -> bytes:
        out = bytearray()
        for target, limit in zip(self.targets, self.current_limits_ma):
            out += struct.pack("<HH", q16_from_unit(target), limit)
        return bytes(out)

    @classmethod
    def _parse(cls, payload: bytes) -> Grasp:
        if len(payload) == 0 or len(payload) % 4 or len(payload) // 4 > MAX_MOTORS:
            raise _PayloadError(
                DecodeErrorKind.BAD_LENGTH,
                f"GRASP payload is {len(payload)} bytes, expected 4 per motor (1..{MAX_MOTORS})",
            )
        pairs = list(struct.iter_unpack("<HH", payload))
        return cls(tuple(unit_from_q16(t) for t, _ in pairs), tuple(lim for _, lim in pairs))


# ----------------------------------------------------------------------------- glove -> host


@dataclass(frozen=True)
class GloveHello:
    """The glove announces itself: at boot, when a host connects, and in answer to HELLO."""

    TYPE: ClassVar[MsgType] = MsgType.GLOVE_HELLO
    _FORMAT: ClassVar[str] = "<BBBBBHH"
    fw_major: int
    fw_minor: int
    fw_patch: int
    protocol_version: int
    motor_count: int
    watchdog_ms: int
    max_current_ma: int

    def __post_init__(self) -> None:
        for name in ("fw_major", "fw_minor", "fw_patch", "protocol_version"):
            _check_uint(name, getattr(self, name), 0xFF)
        _check_uint("motor_count", self.motor_count, MAX_MOTORS)
        if self.motor_count < 1:
            raise ValueError("motor_count must be at least 1")
        _check_uint("watchdog_ms", self.watchdog_ms, _U16_MAX)
        _check_uint("max_current_ma", self.max_current_ma, _U16_MAX)

    @property
    def firmware_version(self) -> str:
        return f"{self.fw_major}.{self.fw_minor}.{self.fw_patch}"

    def _payload(self) -> bytes:
        return struct.pack(
            self._FORMAT,
            self.fw_major,
            self.fw_minor,
            self.fw_patch,
            self.protocol_version,
            self.motor_count,
            self.watchdog_ms,
            self.max_current_ma,
        )

    @classmethod
    def _parse(cls, payload: bytes) -> GloveHello:
        _expect_len(payload, struct.calcsize(cls._FORMAT), "GLOVE_HELLO")
        fields = struct.unpack(cls._FORMAT, payload)
        try:
            return cls(*fields)
        except ValueError as exc:
            raise _PayloadError(DecodeErrorKind.BAD_FIELD, str(exc)) from None


@dataclass(frozen=True)
class Status:
    """Periodic glove state report (50 Hz), also sent right after a GET_STATUS is ACKed.

    ``last_cmd_seq`` is the seq of the last command the glove processed (ACKed or NAKed,
    duplicates excluded); ``uptime_ms`` wraps at 2**32 and ``rx_bad_frames`` at 2**16.
    """

    TYPE: ClassVar[MsgType] = MsgType.STATUS
    _HEAD: ClassVar[str] = "<BHHIHB"
    state: GloveState
    faults: Fault
    last_cmd_seq: int
    uptime_ms: int
    rx_bad_frames: int
    positions: tuple[float, ...]
    currents_ma: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "state", GloveState(self.state))
        faults = _check_uint("faults", int(self.faults), _U16_MAX)
        if faults & ~_ALL_FAULT_BITS:
            raise ValueError(f"reserved fault bits set: {faults:#06x}")
        object.__setattr__(self, "faults", Fault(faults))
        _check_uint("last_cmd_seq", self.last_cmd_seq, _U16_MAX)
        _check_uint("uptime_ms", self.uptime_ms, _U32_MAX)
        _check_uint("rx_bad_frames", self.rx_bad_frames, _U16_MAX)
        positions = _quantised("positions", self.positions)
        currents = tuple(_check_uint("current (mA)", c, _U16_MAX) for c in self.currents_ma)
        if not 1 <= len(positions) <= MAX_MOTORS or len(currents) != len(positions):
            raise ValueError(
                f"STATUS needs 1..{MAX_MOTORS} motors with one current each, got "
                f"{len(positions)} positions and {len(currents)} currents"
            )
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "currents_ma", currents)

    def _payload(self) -> bytes:
        out = bytearray(
            struct.pack(
                self._HEAD,
                self.state,
                int(self.faults),
                self.last_cmd_seq,
                self.uptime_ms,
                self.rx_bad_frames,
                len(self.positions),
            )
        )
        for position, current in zip(self.positions, self.currents_ma):
            out += struct.pack("<HH", q16_from_unit(position), current)
        return bytes(out)

    @classmethod
    def _parse(cls, payload: bytes) -> Status:
        head = struct.calcsize(cls._HEAD)
        if len(payload) < head:
            raise _PayloadError(
                DecodeErrorKind.BAD_LENGTH, f"STATUS payload is {len(payload)} bytes"
            )
        state, faults, last_seq, uptime, bad, count = struct.unpack_from(cls._HEAD, payload)
        _expect_len(payload, head + 4 * count, f"STATUS with {count} motors")
        pairs = list(struct.iter_unpack("<HH", payload[head:]))
        try:
            return cls(
                GloveState(state),
                Fault(faults),
                last_seq,
                uptime,
                bad,
                tuple(unit_from_q16(p) for p, _ in pairs),
                tuple(c for _, c in pairs),
            )
        except ValueError as exc:
            raise _PayloadError(DecodeErrorKind.BAD_FIELD, str(exc)) from None


@dataclass(frozen=True)
class Ack:
    """Command ``acked_seq`` (of type ``acked_type``) was accepted (or is a duplicate of an
    accepted one). Acceptance, not completion: completion shows in STATUS."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    _FORMAT: ClassVar[str] = "<HB"
    acked_seq: int
    acked_type: int

    def __post_init__(self) -> None:
        _check_uint("acked_seq", self.acked_seq, _U16_MAX)
        _check_uint("acked_type", self.acked_type, 0xFF)

    def _payload(self) -> bytes:
        return struct.pack(self._FORMAT, self.acked_seq, self.acked_type)

    @classmethod
    def _parse(cls, payload: bytes) -> Ack:
        _expect_len(payload, struct.calcsize(cls._FORMAT), "ACK")
        return cls(*struct.unpack(cls._FORMAT, payload))


@dataclass(frozen=True)
class Nak:
    """Command ``acked_seq`` was refused (not executed) for ``reason``."""

    TYPE: ClassVar[MsgType] = MsgType.NAK
    _FORMAT: ClassVar[str] = "<HBB"
    acked_seq: int
    acked_type: int
    reason: NakReason

    def __post_init__(self) -> None:
        _check_uint("acked_seq", self.acked_seq, _U16_MAX)
        _check_uint("acked_type", self.acked_type, 0xFF)
        object.__setattr__(self, "reason", NakReason(self.reason))

    def _payload(self) -> bytes:
        return struct.pack(self._FORMAT, self.acked_seq, self.acked_type, self.reason)

    @classmethod
    def _parse(cls, payload: bytes) -> Nak:
        _expect_len(payload, struct.calcsize(cls._FORMAT), "NAK")
        seq, msg_type, reason = struct.unpack(cls._FORMAT, payload)
        try:
            return cls(seq, msg_type, NakReason(reason))
        except ValueError as exc:
            raise _PayloadError(DecodeErrorKind.BAD_FIELD, str(exc)) from None


Message = Union[
    HostHello,
    Arm,
    Heartbeat,
    Grasp,
    Release,
    Stop,
    ClearFault,
    GetStatus,
    GloveHello,
    Status,
    Ack,
    Nak,
]

_MESSAGE_CLASSES: dict[int, type] = {
    cls.TYPE: cls
    for cls in (
        HostHello,
        Arm,
        Heartbeat,
        Grasp,
        Release,
        Stop,
        ClearFault,
        GetStatus,
        GloveHello,
        Status,
        Ack,
        Nak,
    )
}
HOST_MESSAGE_TYPES = frozenset(t for t in MsgType if t < 0x80)
GLOVE_MESSAGE_TYPES = frozenset(t for t in MsgType if t >= 0x80)


# ----------------------------------------------------------------------------- framing


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data``; the result contains no 0x00 and is len(data) + 1 bytes for
    inputs up to 254 bytes."""
    out = bytearray(b"\x00")
    code_index = 0
    code = 1
    for byte in data:
        if byte == 0:
            out[code_index] = code
            code_index = len(out)
            out.append(0)
            code = 1
        else:
            out.append(byte)
            code += 1
            if code == 0xFF:
                out[code_index] = code
                code_index = len(out)
                out.append(0)
                code = 1
    out[code_index] = code
    return bytes(out)


class CobsError(ValueError):
    """Input is not a valid COBS encoding."""


def cobs_decode(data: bytes) -> bytes:
    """Inverse of ``cobs_encode``. Strict: a code byte that points past the end, or a 0x00
    inside the data, raises CobsError (both mean the frame was damaged)."""
    out = bytearray()
    index = 0
    length = len(data)
    while index < length:
        code = data[index]
        if code == 0:
            raise CobsError(f"0x00 inside COBS data at offset {index}")
        block_end = index + code
        if block_end > length:
            raise CobsError(f"COBS code {code} at offset {index} overruns the frame")
        block = data[index + 1 : block_end]
        if 0 in block:
            raise CobsError("0x00 inside COBS data")
        out += block
        index = block_end
        if code != 0xFF and index < length:
            out.append(0)
    return bytes(out)


def encode(msg: Message, seq: int) -> bytes:
    """Serialise ``msg`` with sequence number ``seq`` into a complete frame, delimiters
    included, ready to be written to the port."""
    _check_uint("seq", seq, _U16_MAX)
    payload = msg._payload()
    if len(payload) > MAX_PAYLOAD_LEN:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_LEN}")
    body = struct.pack("<BBH", PROTOCOL_VERSION, msg.TYPE, seq) + payload
    body += struct.pack("<H", crc16_ccitt_false(body))
    return b"\x00" + cobs_encode(body) + b"\x00"


@dataclass(frozen=True)
class Frame:
    """A successfully decoded frame: the message, its header seq and its CRC (the CRC plus
    the seq identify a frame byte-for-byte; the glove uses the pair to spot retries)."""

    seq: int
    message: Message
    crc: int


class DecodeErrorKind(enum.Enum):
    OVERSIZE = "oversize"  # more than MAX_ENCODED_LEN bytes before a delimiter
    COBS = "cobs"  # invalid COBS encoding
    TOO_SHORT = "too_short"  # body shorter than header + CRC
    CRC = "crc"  # CRC mismatch
    BAD_VERSION = "bad_version"  # CRC valid, version byte unknown
    UNKNOWN_TYPE = "unknown_type"  # CRC valid, type byte unknown
    UNEXPECTED_TYPE = "unexpected_type"  # CRC valid, known type from the wrong direction
    BAD_LENGTH = "bad_length"  # CRC valid, payload length wrong for the type
    BAD_FIELD = "bad_field"  # CRC valid, a field is out of range (unknown enum value, ...)


@dataclass(frozen=True)
class DecodeError:
    """A rejected frame. ``seq`` and ``msg_type`` are set only when the CRC was valid (the
    header can be trusted and the glove may NAK it); otherwise they are None."""

    kind: DecodeErrorKind
    detail: str
    raw: bytes
    seq: int | None = None
    msg_type: int | None = None


_RAW_KEEP = 32  # bytes of a bad frame kept for diagnostics


class FrameDecoder:
    """Streaming frame decoder: ``feed`` any chunking of the byte stream and get the decoded
    frames and rejected frames in order.

    Resynchronises at every 0x00, so a damaged frame costs exactly that frame. Input bytes
    beyond ``max_encoded_len`` without a delimiter are discarded (not buffered) until the next
    0x00, which yields one OVERSIZE error. ``accept`` restricts the message types (e.g. the
    glove accepts only HOST_MESSAGE_TYPES); others give UNEXPECTED_TYPE.
    """

    def __init__(
        self,
        accept: Iterable[MsgType] | None = None,
        *,
        max_encoded_len: int = MAX_ENCODED_LEN,
    ) -> None:
        self._accept = None if accept is None else frozenset(int(t) for t in accept)
        self._max_encoded_len = max_encoded_len
        self._buffer = bytearray()
        self._oversize = False
        self.frames_ok = 0
        self.frames_bad = 0

    @property
    def buffered_len(self) -> int:
        """Bytes currently held waiting for a delimiter (never above max_encoded_len)."""
        return len(self._buffer)

    def reset(self) -> None:
        """Forget any partial frame (e.g. after the port was reopened)."""
        self._buffer.clear()
        self._oversize = False

    def feed(self, data: bytes) -> list[Frame | DecodeError]:
        results: list[Frame | DecodeError] = []
        start = 0
        length = len(data)
        while start < length:
            end = data.find(DELIMITER, start)
            chunk_end = length if end < 0 else end
            if not self._oversize:
                self._buffer += data[start:chunk_end]
                if len(self._buffer) > self._max_encoded_len:
                    # Keep a prefix for diagnostics only; the rest is dropped, not buffered.
                    self._buffer = self._buffer[:_RAW_KEEP]
                    self._oversize = True
            if end < 0:
                break
            if self._oversize:
                results.append(
                    self._bad(
                        DecodeErrorKind.OVERSIZE,
                        f"frame longer than {self._max_encoded_len} bytes",
                        bytes(self._buffer),
                    )
                )
            elif self._buffer:
                results.append(self._decode_body(bytes(self._buffer)))
            self._buffer.clear()
            self._oversize = False
            start = end + 1
        return results

    def _bad(
        self,
        kind: DecodeErrorKind,
        detail: str,
        raw: bytes,
        seq: int | None = None,
        msg_type: int | None = None,
    ) -> DecodeError:
        self.frames_bad += 1
        return DecodeError(kind, detail, raw[:_RAW_KEEP], seq, msg_type)

    def _decode_body(self, encoded: bytes) -> Frame | DecodeError:
        try:
            body = cobs_decode(encoded)
        except CobsError as exc:
            return self._bad(DecodeErrorKind.COBS, str(exc), encoded)
        if len(body) < MIN_BODY_LEN:
            return self._bad(DecodeErrorKind.TOO_SHORT, f"body of {len(body)} bytes", encoded)
        if len(body) > MAX_BODY_LEN:
            return self._bad(DecodeErrorKind.OVERSIZE, f"body of {len(body)} bytes", encoded)
        (crc_received,) = struct.unpack_from("<H", body, len(body) - CRC_LEN)
        crc_computed = crc16_ccitt_false(body[:-CRC_LEN])
        if crc_received != crc_computed:
            return self._bad(
                DecodeErrorKind.CRC,
                f"CRC {crc_received:#06x} != computed {crc_computed:#06x}",
                encoded,
            )
        version, msg_type, seq = struct.unpack_from("<BBH", body)
        if version != PROTOCOL_VERSION:
            return self._bad(
                DecodeErrorKind.BAD_VERSION,
                f"protocol version {version}, expected {PROTOCOL_VERSION}",
                encoded,
                seq,
                msg_type,
            )
        cls = _MESSAGE_CLASSES.get(msg_type)
        if cls is None:
            return self._bad(
                DecodeErrorKind.UNKNOWN_TYPE, f"type {msg_type:#04x}", encoded, seq, msg_type
            )
        if self._accept is not None and msg_type not in self._accept:
            return self._bad(
                DecodeErrorKind.UNEXPECTED_TYPE,
                f"{MsgType(msg_type).name} not accepted here",
                encoded,
                seq,
                msg_type,
            )
        try:
            message = cls._parse(body[HEADER_LEN:-CRC_LEN])
        except _PayloadError as exc:
            return self._bad(exc.kind, exc.detail, encoded, seq, msg_type)
        self.frames_ok += 1
        return Frame(seq, message, crc_received)
