"""Glove wire protocol: encoding, COBS framing, CRC and the streaming decoder's recovery."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pointgrasp.glove.protocol import (
    GLOVE_MESSAGE_TYPES,
    HOST_MESSAGE_TYPES,
    MAX_ENCODED_LEN,
    MAX_MOTORS,
    PROTOCOL_VERSION,
    Ack,
    Arm,
    ClearFault,
    DecodeError,
    DecodeErrorKind,
    Fault,
    Frame,
    FrameDecoder,
    GetStatus,
    GloveHello,
    GloveState,
    Grasp,
    Heartbeat,
    HostHello,
    Message,
    MsgType,
    Nak,
    NakReason,
    Release,
    Status,
    Stop,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    encode,
)

# ----------------------------------------------------------------------------- strategies

unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
u16 = st.integers(0, 0xFFFF)
seqs = u16


@st.composite
def grasps(draw: st.DrawFn) -> Grasp:
    n = draw(st.integers(1, MAX_MOTORS))
    return Grasp(
        tuple(draw(st.lists(unit, min_size=n, max_size=n))),
        tuple(draw(st.lists(u16, min_size=n, max_size=n))),
    )


@st.composite
def statuses(draw: st.DrawFn) -> Status:
    n = draw(st.integers(1, MAX_MOTORS))
    return Status(
        draw(st.sampled_from(GloveState)),
        Fault(draw(st.integers(0, 0x1F))),
        draw(u16),
        draw(st.integers(0, 0xFFFF_FFFF)),
        draw(u16),
        tuple(draw(st.lists(unit, min_size=n, max_size=n))),
        tuple(draw(st.lists(u16, min_size=n, max_size=n))),
    )


u8 = st.integers(0, 0xFF)
messages: st.SearchStrategy[Message] = st.one_of(
    st.sampled_from(
        [HostHello(), Arm(), Heartbeat(), Release(), Stop(), ClearFault(), GetStatus()]
    ),
    grasps(),
    statuses(),
    st.builds(GloveHello, u8, u8, u8, u8, st.integers(1, MAX_MOTORS), u16, u16),
    st.builds(Ack, u16, u8),
    st.builds(Nak, u16, u8, st.sampled_from(NakReason)),
)

# One fixed example per message type, for the exhaustive corruption tests.
EXAMPLES: list[Message] = [
    HostHello(),
    Arm(),
    Heartbeat(),
    Release(),
    Stop(),
    ClearFault(),
    GetStatus(),
    Grasp((0.7, 0.0), (600, 600)),
    GloveHello(1, 2, 3, PROTOCOL_VERSION, 2, 300, 1200),
    Status(GloveState.HOLDING, Fault.HOST_LOST, 0x1234, 123_456, 7, (0.6, 0.0), (600, 50)),
    Ack(0x0102, MsgType.GRASP),
    Nak(0x0102, MsgType.GRASP, NakReason.NOT_ARMED),
]


def frames_of(items: list[Frame | DecodeError]) -> list[tuple[int, Message]]:
    return [(item.seq, item.message) for item in items if isinstance(item, Frame)]


def errors_of(items: list[Frame | DecodeError]) -> list[DecodeError]:
    return [item for item in items if isinstance(item, DecodeError)]


def raw_frame(version: int, msg_type: int, seq: int, payload: bytes) -> bytes:
    """A frame with a valid CRC but arbitrary content (to test semantic checks)."""
    body = struct.pack("<BBH", version, msg_type, seq) + payload
    body += struct.pack("<H", crc16_ccitt_false(body))
    return b"\x00" + cobs_encode(body) + b"\x00"


# ----------------------------------------------------------------------------- basics


def test_crc_is_ccitt_false() -> None:
    # The catalogued check value of CRC-16/CCITT-FALSE.
    assert crc16_ccitt_false(b"123456789") == 0x29B1


@pytest.mark.parametrize(
    ("raw", "encoded"),
    [
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
    ],
)
def test_cobs_reference_vectors(raw: bytes, encoded: bytes) -> None:
    # Vectors from Cheshire & Baker / the Wikipedia COBS article.
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert cobs_decode(encoded) == data


def test_golden_frame_bytes() -> None:
    # The worked example of docs/protocol.md: ARM with seq 0x1234.
    frame = encode(Arm(), 0x1234)
    body = bytes([PROTOCOL_VERSION, MsgType.ARM, 0x34, 0x12])
    crc = crc16_ccitt_false(body)
    assert crc == 0x6736
    assert frame == b"\x00\x07\x01\x02\x34\x12\x36\x67\x00"


def test_direction_split() -> None:
    assert all(t < 0x80 for t in HOST_MESSAGE_TYPES)
    assert all(t >= 0x80 for t in GLOVE_MESSAGE_TYPES)
    assert len(HOST_MESSAGE_TYPES) == 8 and len(GLOVE_MESSAGE_TYPES) == 4


# ----------------------------------------------------------------------------- round trips


@settings(max_examples=400)
@given(messages, seqs)
def test_round_trip_every_message_type(msg: Message, seq: int) -> None:
    frame = encode(msg, seq)
    assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]
    assert len(frame) <= MAX_ENCODED_LEN + 2
    items = FrameDecoder().feed(frame)
    assert frames_of(items) == [(seq, msg)]
    assert errors_of(items) == []
    # Decoded messages re-encode to the same bytes (the glove's duplicate check relies on it).
    decoded = items[0]
    assert isinstance(decoded, Frame)
    assert encode(decoded.message, decoded.seq) == frame


@given(st.lists(st.tuples(messages, seqs), min_size=1, max_size=8), st.data())
def test_any_chunking_gives_the_same_frames(
    sent: list[tuple[Message, int]], data: st.DataObject
) -> None:
    stream = b"".join(encode(m, s) for m, s in sent)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = FrameDecoder()
    items: list[Frame | DecodeError] = []
    for start, end in zip([0, *cuts], [*cuts, len(stream)]):
        items += decoder.feed(stream[start:end])
    assert frames_of(items) == [(s, m) for m, s in sent]
    assert errors_of(items) == []


def test_every_message_class_is_covered() -> None:
    assert {type(m).TYPE for m in EXAMPLES} == set(MsgType)


def test_quantisation_is_applied_on_construction() -> None:
    grasp = Grasp((0.5, 1 / 3), (10, 20))
    assert grasp.targets == (32768 / 65535, 21845 / 65535)


@pytest.mark.parametrize(
    "make",
    [
        lambda: Grasp((1.5,), (100,)),
        lambda: Grasp((-0.1,), (100,)),
        lambda: Grasp((float("nan"),), (100,)),
        lambda: Grasp((0.5,), (70000,)),
        lambda: Grasp((0.5,), (-1,)),
        lambda: Grasp((0.5,), (1.5,)),
        lambda: Grasp((0.5, 0.5), (100,)),
        lambda: Grasp((), ()),
        lambda: Grasp((0.1,) * (MAX_MOTORS + 1), (1,) * (MAX_MOTORS + 1)),
        lambda: Status(GloveState.HOLDING, Fault(0x100), 0, 0, 0, (0.0,), (0,)),
        lambda: Ack(70000, 1),
        lambda: GloveHello(1, 0, 0, 1, 0, 300, 1200),
    ],
)
def test_invalid_messages_are_refused(make: object) -> None:
    with pytest.raises(ValueError):
        make()  # type: ignore[operator]


@pytest.mark.parametrize("seq", [-1, 0x10000])
def test_seq_out_of_range_is_refused(seq: int) -> None:
    with pytest.raises(ValueError):
        encode(Arm(), seq)


# ----------------------------------------------------------------------------- recovery


NEXT = encode(Stop(), 0xBEEF)
PREVIOUS = encode(Heartbeat(), 0x0042)


@pytest.mark.parametrize("victim", EXAMPLES, ids=lambda m: type(m).__name__)
def test_every_single_byte_corruption_is_rejected_and_neighbours_survive(victim: Message) -> None:
    """Each position of the frame (delimiters included), every wrong value: the damaged frame
    is rejected and the frames before and after it are decoded."""
    original = encode(victim, 0x0102)
    for position in range(len(original)):
        for value in range(256):
            if value == original[position]:
                continue
            damaged = bytearray(original)
            damaged[position] = value
            items = FrameDecoder().feed(PREVIOUS + bytes(damaged) + NEXT)
            assert frames_of(items) == [(0x0042, Heartbeat()), (0xBEEF, Stop())], (
                position,
                value,
            )
            assert errors_of(items), (position, value)


@pytest.mark.parametrize("victim", EXAMPLES, ids=lambda m: type(m).__name__)
def test_every_truncation_is_rejected_and_the_next_frame_survives(victim: Message) -> None:
    original = encode(victim, 0x0102)
    # Cutting only the trailing delimiter leaves the content intact: the next frame's
    # leading delimiter closes it, so it decodes. Every shorter cut loses content.
    for cut in range(len(original) - 1):
        for chunked in (False, True):
            decoder = FrameDecoder()
            if chunked:  # the stream stalls mid-frame, then the next frame arrives
                items = decoder.feed(original[:cut]) + decoder.feed(NEXT)
            else:
                items = decoder.feed(original[:cut] + NEXT)
            assert frames_of(items) == [(0xBEEF, Stop())], cut
            assert len(errors_of(items)) == (1 if cut > 1 else 0), cut
    items = FrameDecoder().feed(original[:-1] + NEXT)
    assert frames_of(items) == [(0x0102, victim), (0xBEEF, Stop())]


@settings(max_examples=300)
@given(st.binary(max_size=300), messages, seqs)
def test_garbage_between_frames_is_skipped(garbage: bytes, msg: Message, seq: int) -> None:
    items = FrameDecoder().feed(PREVIOUS + garbage + encode(msg, seq) + NEXT)
    assert frames_of(items)[0] == (0x0042, Heartbeat())
    assert frames_of(items)[-2:] == [(seq, msg), (0xBEEF, Stop())]


def test_oversize_frame_is_rejected_and_next_frame_survives() -> None:
    too_long = raw_frame(PROTOCOL_VERSION, MsgType.GRASP, 5, bytes(range(1, 70)))
    items = FrameDecoder().feed(too_long + NEXT)
    assert [e.kind for e in errors_of(items)] == [DecodeErrorKind.OVERSIZE]
    assert frames_of(items) == [(0xBEEF, Stop())]


def test_endless_garbage_is_not_buffered() -> None:
    decoder = FrameDecoder()
    for _ in range(100):
        decoder.feed(b"\x55" * 1000)
        assert decoder.buffered_len <= MAX_ENCODED_LEN
    items = decoder.feed(NEXT)
    assert [e.kind for e in errors_of(items)] == [DecodeErrorKind.OVERSIZE]
    assert frames_of(items) == [(0xBEEF, Stop())]


def test_largest_legal_frame_is_accepted() -> None:
    status = Status(
        GloveState.CLOSING,
        Fault.NONE,
        1,
        2,
        3,
        (1.0,) * MAX_MOTORS,
        (0xFFFF,) * MAX_MOTORS,
    )
    assert frames_of(FrameDecoder().feed(encode(status, 9))) == [(9, status)]


# ----------------------------------------------------------------------------- semantic checks


@pytest.mark.parametrize(
    ("frame", "kind"),
    [
        (raw_frame(PROTOCOL_VERSION + 1, MsgType.ARM, 77, b""), DecodeErrorKind.BAD_VERSION),
        (raw_frame(PROTOCOL_VERSION, 0x42, 77, b""), DecodeErrorKind.UNKNOWN_TYPE),
        (raw_frame(PROTOCOL_VERSION, MsgType.ARM, 77, b"\x01"), DecodeErrorKind.BAD_LENGTH),
        (
            raw_frame(PROTOCOL_VERSION, MsgType.GRASP, 77, b"\x01\x02\x03"),
            DecodeErrorKind.BAD_LENGTH,
        ),
        (raw_frame(PROTOCOL_VERSION, MsgType.ACK, 77, b"\x01\x02"), DecodeErrorKind.BAD_LENGTH),
        (
            raw_frame(
                PROTOCOL_VERSION,
                MsgType.STATUS,
                77,
                struct.pack("<BHHIHBHH", 99, 0, 0, 0, 0, 1, 0, 0),
            ),
            DecodeErrorKind.BAD_FIELD,
        ),
        (
            raw_frame(
                PROTOCOL_VERSION,
                MsgType.STATUS,
                77,
                struct.pack("<BHHIHBHH", 1, 0x8000, 0, 0, 0, 1, 0, 0),
            ),
            DecodeErrorKind.BAD_FIELD,
        ),
        (
            raw_frame(
                PROTOCOL_VERSION,
                MsgType.STATUS,
                77,
                struct.pack("<BHHIHBHH", 1, 0, 0, 0, 0, 2, 0, 0),
            ),
            DecodeErrorKind.BAD_LENGTH,
        ),
        (
            raw_frame(PROTOCOL_VERSION, MsgType.NAK, 77, b"\x01\x00\x04\xee"),
            DecodeErrorKind.BAD_FIELD,
        ),
    ],
)
def test_authentic_but_malformed_frames_keep_their_seq(frame: bytes, kind: DecodeErrorKind) -> None:
    items = FrameDecoder().feed(frame + NEXT)
    (error,) = errors_of(items)
    assert error.kind == kind
    # The CRC was valid, so the header is trustworthy and the receiver can NAK seq 77.
    assert error.seq == 77
    assert frames_of(items) == [(0xBEEF, Stop())]


def test_crc_failure_hides_the_seq() -> None:
    damaged = bytearray(encode(Arm(), 77))
    damaged[-2] ^= 0x01  # last CRC byte
    (error,) = errors_of(FrameDecoder().feed(bytes(damaged)))
    assert error.kind == DecodeErrorKind.CRC
    assert error.seq is None and error.msg_type is None


def test_accept_filter_rejects_the_wrong_direction() -> None:
    decoder = FrameDecoder(accept=HOST_MESSAGE_TYPES)
    items = decoder.feed(encode(Ack(1, MsgType.ARM), 5) + encode(Arm(), 6))
    (error,) = errors_of(items)
    assert error.kind == DecodeErrorKind.UNEXPECTED_TYPE and error.seq == 5
    assert frames_of(items) == [(6, Arm())]
    assert decoder.frames_ok == 1 and decoder.frames_bad == 1
