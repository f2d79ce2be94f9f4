"""Serial link to the glove's microcontroller: protocol, host driver and a simulated glove.

* ``protocol`` -- COBS/CRC-16 framing and the message types (spec: docs/protocol.md);
* ``driver`` -- ``Glove``: handshake, heartbeat, ACKed commands with safe retries,
  reconnect, STOP on exit;
* ``sim`` -- ``SimulatedGlove`` (the firmware's behaviour) and ``PtySimulator`` (serves it on
  a pseudo-terminal); ``cli`` -- the ``glove-sim`` subcommand.

Nothing here depends on the rest of pointgrasp (no geometry, no native core).
"""

from __future__ import annotations

from pointgrasp.glove.driver import (
    CommandRecord,
    EventKind,
    Glove,
    GloveConfigError,
    GloveDisconnectedError,
    GloveEvent,
    GloveNakError,
    GloveTimeoutError,
    LinkStats,
    StatusSample,
)
from pointgrasp.glove.protocol import (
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
    GloveError,
    GloveHello,
    GloveProtocolError,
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
    encode,
)
from pointgrasp.glove.sim import PtySimulator, SimConfig, SimulatedGlove, sim_pty

__all__ = [
    "PROTOCOL_VERSION",
    "Ack",
    "Arm",
    "ClearFault",
    "CommandRecord",
    "DecodeError",
    "DecodeErrorKind",
    "EventKind",
    "Fault",
    "Frame",
    "FrameDecoder",
    "GetStatus",
    "Glove",
    "GloveConfigError",
    "GloveDisconnectedError",
    "GloveError",
    "GloveEvent",
    "GloveHello",
    "GloveNakError",
    "GloveProtocolError",
    "GloveState",
    "GloveTimeoutError",
    "Grasp",
    "Heartbeat",
    "HostHello",
    "LinkStats",
    "Message",
    "MsgType",
    "Nak",
    "NakReason",
    "PtySimulator",
    "Release",
    "SimConfig",
    "SimulatedGlove",
    "Status",
    "StatusSample",
    "Stop",
    "encode",
    "sim_pty",
]
