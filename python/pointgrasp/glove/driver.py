"""Host-side driver for the glove link (protocol in docs/protocol.md).

``Glove`` opens a serial port or any pyserial URL, waits for the glove's HELLO (boards
reset when the port opens, so it waits for the firmware to speak rather than sleeping),
then runs two daemon threads:

* the reader: decodes frames, keeps the latest STATUS (``glove.status``), resolves pending
  ACK/NAKs, emits events on state and fault changes, and on a vanished port (SerialException
  or OSError) drops the link and reconnects by reopening the same port name -- a
  /dev/serial/by-id symlink for real hardware -- and re-handshaking. It never re-arms or
  re-sends a command after a reconnect: it reports (events) and the application decides.
* the heartbeat: one HEARTBEAT every ``heartbeat_period_s`` to feed the glove's watchdog --
  only while the driver hears the glove (a frame within HEARTBEAT_REQUIRES_RX_S, reader
  alive) and, with ``liveness_timeout_s``, while the application calls ``keepalive()`` (or any
  command): a hung application or a one-way link then lets the glove cut motor power.

Commands are stop-and-wait: each one gets a fresh sequence number, is re-sent unchanged
(same seq, same bytes) up to ``retries`` times while no ACK/NAK arrives within
``ack_timeout_s``, and the glove recognises a re-sent frame it already executed and only
re-acknowledges it; so a retry can never execute a command twice. ``stop()`` does not queue
behind another command's retries (STOP is idempotent and is never refused).

Leaving ``with Glove(...) as g:`` -- normally or by an exception -- sends STOP (best effort,
never masking the original exception), stops the threads and closes the port.

Timing: every timestamp is ``time.monotonic()``; worst-case command time is
(retries + 1) * ack_timeout_s (0.3 s by default); ``command_log`` records, per command, the
latency from the call to the frame being written and to the reply.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import random
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Callable, Union

import serial

from pointgrasp.glove.protocol import (
    GLOVE_MESSAGE_TYPES,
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

__all__ = [
    "CommandRecord",
    "EventKind",
    "Glove",
    "GloveConfigError",
    "GloveDisconnectedError",
    "GloveError",
    "GloveEvent",
    "GloveNakError",
    "GloveProtocolError",
    "GloveTimeoutError",
    "LinkStats",
    "StatusSample",
]

logger = logging.getLogger(__name__)

try:  # pyserial's POSIX port raises termios.error (neither OSError nor SerialException)
    import termios  # e.g. from reset_input_buffer() on a pty or adapter that just hung up

    _TERMIOS_ERRORS: tuple[type[BaseException], ...] = (termios.error,)
except ImportError:  # pragma: no cover - not POSIX
    _TERMIOS_ERRORS = ()
#: What a failing port raises: each is a lost link, never a crash of a driver thread.
PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, *_TERMIOS_ERRORS)

HELLO_RESEND_S = 0.25  # a booting board ignores frames; say HELLO again until it answers
# Reconnect HELLOs are at least this many of the glove's watchdog periods apart (see
# Glove._hello_spacing_s): a HELLO feeds the watchdog, and a host that cannot hear the
# glove must not keep it armed.
HELLO_WATCHDOG_SPACING = 1.5
STATUS_STALE_AFTER_S = 0.25  # > 12 STATUS periods at 50 Hz without one: the link is silent
# Heartbeats vouch for a working link, so they stop when the glove has not been heard for this
# long (or the reader thread died): a one-way link then trips the glove's watchdog.
HEARTBEAT_REQUIRES_RX_S = 1.0
WRITE_TIMEOUT_S = 0.5  # a write blocked this long means the device stopped reading
READ_TIMEOUT_S = 0.01  # reader poll granularity (also bounds close() latency)
THREAD_JOIN_TIMEOUT_S = 2.0


class GloveTimeoutError(GloveError):
    """No reply in time (HELLO at connect, or ACK/NAK after all retries). For a command the
    glove may or may not have executed it: consult ``Glove.status``."""


class GloveNakError(GloveError):
    """The glove refused a command; it was not executed."""

    def __init__(self, reason: NakReason, seq: int, msg_type: MsgType) -> None:
        super().__init__(f"glove refused {msg_type.name} (seq {seq}): {reason.name}")
        self.reason = reason
        self.seq = seq
        self.msg_type = msg_type


class GloveDisconnectedError(GloveError):
    """The link is down (port vanished, or the driver is closed). A command in flight when
    the link dropped may or may not have been executed; it is never re-sent automatically."""


class GloveConfigError(GloveError):
    """Driver settings that cannot work with this port or this glove."""


#: While a reconnect keeps failing for the same reason, it is reported again this often.
RECONNECT_REMINDER_S = 60.0


class EventKind(enum.Enum):
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    RECONNECTED = "reconnected"
    RECONNECT_FAILED = "reconnect_failed"
    GLOVE_HELLO = "glove_hello"  # unsolicited HELLO while connected (glove saw a new link)
    GLOVE_REBOOTED = "glove_rebooted"  # STATUS uptime went backwards
    STATE_CHANGED = "state_changed"
    FAULT_RAISED = "fault_raised"
    FAULT_CLEARED = "fault_cleared"
    STATUS_STALE = "status_stale"  # connected but no STATUS for STATUS_STALE_AFTER_S
    STOP_FAILED = "stop_failed"  # the STOP sent on close could not be confirmed


@dataclass(frozen=True)
class GloveEvent:
    time_s: float
    kind: EventKind
    message: str
    status: Status | None = None
    faults: Fault = Fault.NONE  # for FAULT_RAISED / FAULT_CLEARED: the bits that changed


@dataclass(frozen=True)
class StatusSample:
    """A STATUS as received: ``received_s`` is time.monotonic() at decode, ``seq`` the glove's
    frame counter."""

    received_s: float
    seq: int
    status: Status


@dataclass(frozen=True)
class CommandRecord:
    """One command's round trip. ``outcome`` is "ack", "nak", "timeout", "disconnected" or
    "protocol_error"."""

    seq: int
    message: Message
    called_s: float
    written_s: float | None
    finished_s: float
    attempts: int
    outcome: str

    @property
    def write_latency_s(self) -> float | None:
        """From the call to the first frame being handed to the OS."""
        return None if self.written_s is None else self.written_s - self.called_s

    @property
    def round_trip_s(self) -> float:
        return self.finished_s - self.called_s


@dataclass(frozen=True)
class LinkStats:
    frames_received: int
    bad_frames: int  # rejected by the decoder (corruption, garbage, ...)
    missed_glove_frames: int  # gaps in the glove's frame counter
    retries: int  # command re-sends
    late_replies: int  # ACK/NAK for no pending command (e.g. re-ACK of a retry)
    reconnects: int


class _Pending:
    __slots__ = ("error", "event", "msg_type", "reply", "seq", "status_count_at_reply")

    def __init__(self, seq: int, msg_type: MsgType) -> None:
        self.seq = seq
        self.msg_type = msg_type
        self.event = threading.Event()
        self.reply: Union[Ack, Nak, None] = None
        self.error: GloveError | None = None
        self.status_count_at_reply = 0


class Glove:
    """A connected glove. See the module docstring; all methods are thread-safe.

    ``on_event`` is called from the reader thread for every event (also appended to
    ``events``); it must return quickly and must not issue glove commands (that would wait
    for replies only the reader thread can deliver -- such calls raise GloveError).
    """

    def __init__(
        self,
        port_or_url: str,
        *,
        baudrate: int = 115200,
        hello_timeout_s: float = 3.0,
        ack_timeout_s: float = 0.05,
        retries: int = 5,
        heartbeat_period_s: float = 0.1,
        reconnect: bool = True,
        reconnect_period_s: float = 0.25,
        on_event: Callable[[GloveEvent], None] | None = None,
        max_events: int = 1000,
        liveness_timeout_s: float | None = None,
    ) -> None:
        for name, value in (
            ("hello_timeout_s", hello_timeout_s),
            ("ack_timeout_s", ack_timeout_s),
            ("heartbeat_period_s", heartbeat_period_s),
            ("reconnect_period_s", reconnect_period_s),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value!r}")
        if liveness_timeout_s is not None and not liveness_timeout_s > 0:
            raise ValueError(f"liveness_timeout_s must be positive, got {liveness_timeout_s!r}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self._url = port_or_url
        self._baudrate = baudrate
        self._hello_timeout_s = hello_timeout_s
        self._ack_timeout_s = ack_timeout_s
        self._retries = retries
        self._heartbeat_period_s = heartbeat_period_s
        self._reconnect = reconnect
        self._reconnect_period_s = reconnect_period_s
        self._on_event = on_event
        self._liveness_timeout_s = liveness_timeout_s
        self._last_keepalive_s = time.monotonic()
        self._last_rx_s = time.monotonic()

        self.events: deque[GloveEvent] = deque(maxlen=max_events)
        self.command_log: deque[CommandRecord] = deque(maxlen=10_000)

        self._write_lock = threading.Lock()  # serialises writes and port swaps
        self._cmd_lock = threading.Lock()  # stop-and-wait for ordinary commands
        self._seq_lock = threading.Lock()
        self._pending_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._status_cond = threading.Condition()
        self._close_lock = threading.Lock()
        self._closing = threading.Event()
        self._closed = False
        self._close_started = False

        self._port: serial.SerialBase | None = None
        self._link_broken: str | None = None  # set by a failed write; reader drops the link
        self._decoder = FrameDecoder(accept=GLOVE_MESSAGE_TYPES)
        self._pending: dict[int, _Pending] = {}
        # Where a previous process left off is unknown: if its HELLO is lost, the glove's
        # duplicate history still holds that session's (seq, CRC) pairs, and a command of
        # this one with the same seq and bytes (the same start-up order) would be answered
        # from it instead of executed. A random start makes such a match a 1 in 65536 event.
        self._cmd_seq = random.SystemRandom().randrange(0x10000)
        self._heartbeat_seq = 0
        self._heartbeat_enabled = True
        self._hello: GloveHello | None = None
        # When the last HELLO went out with no glove frame heard since (monotonic), or
        # None: the wide spacing of _hello_spacing_s applies only while unheard.
        self._last_hello_sent_s: float | None = None
        self._status: StatusSample | None = None
        self._status_count = 0
        self._stale_reported = False
        self._connected_s = 0.0
        self._last_glove_seq: int | None = None
        self._next_reconnect_s = 0.0
        # Per way a reconnect fails this outage ("open", "handshake"): the message last
        # reported and when (monotonic s).
        self._reconnect_failures_reported: dict[str, tuple[str, float]] = {}
        self._frames_received = 0
        self._bad_frames = 0
        self._missed_frames = 0
        self._retries_total = 0
        self._late_replies = 0
        self._reconnects = 0

        port = self._open_port()
        try:
            self._hello, early = self._handshake(port)
        except BaseException:
            with contextlib.suppress(Exception):
                port.close()
            raise
        self._port = port
        self._connected_s = self._last_rx_s = time.monotonic()
        self._emit(EventKind.CONNECTED, f"connected to {port_or_url}: {self._describe_hello()}")
        for item in early:
            self._dispatch(item)
        self._reader = threading.Thread(target=self._reader_loop, name="glove-reader", daemon=True)
        self._heartbeat = threading.Thread(
            target=self._heartbeat_loop, name="glove-heartbeat", daemon=True
        )
        self._reader.start()
        self._heartbeat.start()

    # ------------------------------------------------------------------ properties

    @property
    def hello(self) -> GloveHello:
        """The glove's last HELLO (firmware version, motor count, watchdog, ...)."""
        assert self._hello is not None  # set before __init__ returns
        return self._hello

    @property
    def motor_count(self) -> int:
        return self.hello.motor_count

    @property
    def status(self) -> StatusSample | None:
        """Latest STATUS with its receive time, or None before the first one."""
        return self._status

    @property
    def connected(self) -> bool:
        return self._port is not None and self._link_broken is None

    @property
    def heartbeat_enabled(self) -> bool:
        return self._heartbeat_enabled

    def set_heartbeat_enabled(self, enabled: bool) -> None:
        """Pause or resume heartbeats (for watchdog tests: the glove faults HOST_LOST after its
        watchdog period without any host frame)."""
        self._heartbeat_enabled = enabled

    def keepalive(self) -> None:
        """Tell the driver the application's control loop is alive. Only matters with
        ``liveness_timeout_s``: heartbeats then stop when the loop has not called this (or any
        command) for that long, and the glove's watchdog cuts power -- so a hung application
        cannot keep the hand closed."""
        self._last_keepalive_s = time.monotonic()

    @property
    def stats(self) -> LinkStats:
        with self._stats_lock:
            return LinkStats(
                self._frames_received,
                self._bad_frames,
                self._missed_frames,
                self._retries_total,
                self._late_replies,
                self._reconnects,
            )

    def pop_events(self) -> list[GloveEvent]:
        """Remove and return the queued events, oldest first."""
        out = []
        while True:
            try:
                out.append(self.events.popleft())
            except IndexError:
                return out

    # ------------------------------------------------------------------ commands

    def arm(self) -> CommandRecord:
        """DISARMED -> ARMED_IDLE. Raises GloveNakError (STOP_LATCHED / FAULT_ACTIVE) if a
        fault or STOP is latched."""
        return self._command(Arm())[0]

    def grasp(self, targets: Sequence[float], current_limits_ma: Sequence[int]) -> CommandRecord:
        """Move motor i to ``targets[i]`` (normalised, 0..1) with current limit
        ``current_limits_ma[i]``; one entry per motor. Returns once ACKed (closing started);
        watch ``status`` for HOLDING."""
        targets = tuple(targets)
        limits = tuple(current_limits_ma)
        if len(targets) != self.motor_count or len(limits) != self.motor_count:
            raise ValueError(
                f"glove has {self.motor_count} motors; got {len(targets)} targets and "
                f"{len(limits)} current limits"
            )
        return self._command(Grasp(targets, limits))[0]

    def release(self) -> CommandRecord:
        """Open the hand (-> OPENING -> ARMED_IDLE)."""
        return self._command(Release())[0]

    def stop(self) -> CommandRecord:
        """Cut motor power now; latched until ``clear_fault``. Does not wait behind another
        thread's command."""
        return self._command(Stop(), serialize=False)[0]

    def clear_fault(self) -> CommandRecord:
        """Clear latched faults and STOP (-> DISARMED; ``arm`` again to move)."""
        return self._command(ClearFault())[0]

    def get_status(self) -> StatusSample:
        """Ask the glove for a STATUS and return it (fresher than waiting for the 50 Hz one)."""
        _, pending = self._command(GetStatus())
        deadline = time.monotonic() + max(4 * self._ack_timeout_s, 0.1)
        with self._status_cond:
            while self._status_count <= pending.status_count_at_reply or self._status is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise GloveTimeoutError("GET_STATUS was ACKed but no STATUS followed")
                self._status_cond.wait(remaining)
            return self._status

    def wait_for_status(
        self, predicate: Callable[[Status], bool], timeout_s: float
    ) -> StatusSample:
        """Block until a STATUS satisfying ``predicate`` arrives (the current one counts)."""
        deadline = time.monotonic() + timeout_s
        with self._status_cond:
            while self._status is None or not predicate(self._status.status):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    last = None if self._status is None else self._status.status
                    raise GloveTimeoutError(
                        f"no matching STATUS within {timeout_s} s (last: {last})"
                    )
                self._status_cond.wait(remaining)
            return self._status

    def wait_for_state(self, state: GloveState, timeout_s: float) -> StatusSample:
        return self.wait_for_status(lambda s: s.state == state, timeout_s)

    # ------------------------------------------------------------------ lifecycle

    def close(self, *, send_stop: bool = True) -> None:
        """Send STOP (unless ``send_stop`` is False; best effort, never raises), stop the
        threads and close the port. Idempotent."""
        with self._close_lock:
            if self._close_started:
                return
            self._close_started = True
        try:
            if send_stop:
                try:
                    self.stop()
                except GloveError as exc:
                    self._emit(EventKind.STOP_FAILED, f"STOP on close not confirmed: {exc}")
                except Exception as exc:  # never mask the caller's exception
                    logger.exception("unexpected error sending STOP on close")
                    self._emit(EventKind.STOP_FAILED, f"STOP on close failed: {exc!r}")
        finally:
            self._closed = True
            self._closing.set()
            current = threading.current_thread()
            for thread in (self._reader, self._heartbeat):
                if thread is not current:
                    thread.join(THREAD_JOIN_TIMEOUT_S)
            with self._write_lock:
                port, self._port = self._port, None
            if port is not None:
                with contextlib.suppress(Exception):
                    port.close()
            self._fail_pending(GloveDisconnectedError("glove driver closed"))

    def __enter__(self) -> Glove:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ------------------------------------------------------------------ command machinery

    def _alloc_cmd_seq(self) -> int:
        with self._seq_lock:
            self._cmd_seq = (self._cmd_seq + 1) & 0xFFFF
            return self._cmd_seq

    def _command(self, msg: Message, *, serialize: bool = True) -> tuple[CommandRecord, _Pending]:
        if threading.current_thread() is getattr(self, "_reader", None):
            raise GloveError(
                "glove commands cannot be issued from the reader thread (event callback); "
                "hand the event to another thread"
            )
        if self._closed:
            raise GloveDisconnectedError("glove driver closed")
        reader = getattr(self, "_reader", None)
        if reader is not None and not reader.is_alive():
            raise GloveDisconnectedError("driver reader thread is dead; close and reconnect")
        self._last_keepalive_s = time.monotonic()
        lock = self._cmd_lock if serialize else contextlib.nullcontext()
        with lock:
            seq = self._alloc_cmd_seq()
            frame = encode(msg, seq)
            msg_type = MsgType(msg.TYPE)
            pending = _Pending(seq, msg_type)
            with self._pending_lock:
                self._pending[seq] = pending
            called_s = time.monotonic()
            written_s: float | None = None
            attempts = 0
            outcome = "timeout"
            try:
                while attempts <= self._retries:
                    attempts += 1
                    sent_s = self._send_frame(frame)
                    if written_s is None:
                        written_s = sent_s
                    else:
                        with self._stats_lock:
                            self._retries_total += 1
                    if pending.event.wait(self._ack_timeout_s):
                        break
                else:
                    raise GloveTimeoutError(
                        f"no reply to {msg_type.name} (seq {seq}) after {attempts} attempts "
                        f"over {time.monotonic() - called_s:.3f} s; it may or may not have "
                        "executed -- check the glove's status"
                    )
                if pending.error is not None:
                    raise pending.error
                reply = pending.reply
                if isinstance(reply, Nak):
                    outcome = "nak"
                    raise GloveNakError(reply.reason, seq, msg_type)
                outcome = "ack"
            except GloveDisconnectedError:
                outcome = "disconnected"
                raise
            except GloveProtocolError:
                outcome = "protocol_error"
                raise
            finally:
                with self._pending_lock:
                    self._pending.pop(seq, None)
                record = CommandRecord(
                    seq, msg, called_s, written_s, time.monotonic(), attempts, outcome
                )
                self.command_log.append(record)
        return record, pending

    def _send_frame(self, frame: bytes) -> float:
        """Write one frame; returns the time it was handed to the OS."""
        with self._write_lock:
            port = self._port
            if port is None or self._link_broken is not None:
                raise GloveDisconnectedError(f"glove link is down ({self._url})")
            try:
                port.write(frame)
            except PORT_ERRORS as exc:
                # Only the reader thread closes ports (closing under a blocked read is unsafe);
                # flag it and let the reader drop and reconnect.
                self._link_broken = f"write failed: {exc}"
                raise GloveDisconnectedError(f"glove link lost: {exc}") from exc
            return time.monotonic()

    def _fail_pending(self, error: GloveError) -> None:
        with self._pending_lock:
            pendings = list(self._pending.values())
        for pending in pendings:
            if not pending.event.is_set():
                pending.error = error
                pending.event.set()

    # ------------------------------------------------------------------ connection

    def _open_port(self) -> serial.SerialBase:
        try:
            return serial.serial_for_url(
                self._url,
                baudrate=self._baudrate,
                timeout=READ_TIMEOUT_S,
                write_timeout=WRITE_TIMEOUT_S,
            )
        except ValueError as exc:
            raise GloveConfigError(f"cannot open {self._url!r}: {exc}") from exc
        except PORT_ERRORS as exc:
            raise GloveDisconnectedError(f"cannot open {self._url!r}: {exc}") from exc

    def _handshake(self, port: serial.SerialBase) -> tuple[GloveHello, list[Frame | DecodeError]]:
        """Say HELLO until the glove's HELLO arrives (it may be booting after the port opened
        and reset it). Returns it with the other frames received meanwhile, for the caller to
        dispatch once it has reported the connection (so events come in a readable order)."""
        try:
            return self._handshake_io(port)
        except PORT_ERRORS as exc:
            raise GloveDisconnectedError(f"port failed during handshake: {exc}") from exc

    def _handshake_io(
        self, port: serial.SerialBase
    ) -> tuple[GloveHello, list[Frame | DecodeError]]:
        port.reset_input_buffer()  # bytes queued before we opened are stale
        decoder = FrameDecoder(accept=GLOVE_MESSAGE_TYPES)
        start_s = time.monotonic()
        deadline_s = start_s + self._hello_timeout_s
        next_hello_s = start_s
        hello: GloveHello | None = None
        early: list[Frame | DecodeError] = []
        while hello is None:
            if self._closing.is_set():
                raise GloveDisconnectedError("glove driver closed")
            now = time.monotonic()
            if now >= deadline_s:
                raise GloveTimeoutError(
                    f"no HELLO from the glove on {self._url} within {self._hello_timeout_s} s"
                )
            unheard_s = self._last_hello_sent_s
            if now >= next_hello_s and (
                unheard_s is None or now - unheard_s >= self._hello_spacing_s()
            ):
                port.write(encode(HostHello(), self._alloc_cmd_seq()))
                self._last_hello_sent_s = now
                next_hello_s = now + HELLO_RESEND_S
            waiting = port.in_waiting
            data = port.read(waiting if waiting > 0 else 1)
            for item in decoder.feed(data):
                if isinstance(item, Frame):
                    self._last_hello_sent_s = None  # heard: the link works both ways
                if isinstance(item, DecodeError) and item.kind == DecodeErrorKind.BAD_VERSION:
                    raise GloveProtocolError(
                        f"glove speaks another protocol version: {item.detail}"
                    )
                if isinstance(item, Frame) and isinstance(item.message, GloveHello):
                    hello = item.message
                    self._check_hello(hello)
                else:
                    early.append(item)
        self._decoder = decoder
        return hello, early

    def _hello_spacing_s(self) -> float:
        """Least time between two HELLOs with no glove frame heard in between, across
        reconnect attempts too.

        The glove counts a HELLO as a sign of life (protocol §7). A driver that cannot
        hear the glove (the link may be one-way) must not keep a glove that may still be
        armed alive with them: once a glove has told its watchdog, unanswered HELLOs are
        spaced wider than it, and the glove trips HOST_LOST between them as it would
        without a host (the loop clears that on reconnect). Any glove frame heard ends
        the wait: the link works both ways, and HELLOs go every ``HELLO_RESEND_S``.
        """
        if self._hello is None:
            return HELLO_RESEND_S
        return max(HELLO_RESEND_S, HELLO_WATCHDOG_SPACING * self._hello.watchdog_ms / 1000)

    def _check_hello(self, hello: GloveHello) -> None:
        if hello.protocol_version != PROTOCOL_VERSION:
            raise GloveProtocolError(
                f"glove protocol version {hello.protocol_version}, driver speaks {PROTOCOL_VERSION}"
            )
        # Two heartbeats per watchdog period at least, so one lost frame cannot trip it.
        if 2 * self._heartbeat_period_s > hello.watchdog_ms / 1000:
            raise GloveConfigError(
                f"heartbeat period {self._heartbeat_period_s} s is too long for the glove's "
                f"{hello.watchdog_ms} ms watchdog (needs <= half of it)"
            )

    def _describe_hello(self) -> str:
        hello = self._hello
        if hello is None:
            return "no HELLO"
        return (
            f"firmware {hello.firmware_version}, {hello.motor_count} motors, "
            f"watchdog {hello.watchdog_ms} ms, max current {hello.max_current_ma} mA"
        )

    def _drop_link(self, reason: str) -> None:
        """Reader thread only: close the dead port, fail what was in flight, report."""
        with self._write_lock:
            port, self._port = self._port, None
            self._link_broken = None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()
        self._fail_pending(GloveDisconnectedError(f"glove link lost: {reason}"))
        self._next_reconnect_s = time.monotonic() + self._reconnect_period_s
        self._reconnect_failures_reported.clear()
        self._emit(
            EventKind.DISCONNECTED,
            f"glove link lost ({reason})"
            + ("; reconnecting" if self._reconnect else "; reconnect disabled"),
        )

    def _report_reconnect_failure(self, stage: str, message: str) -> None:
        # A port that stays away, or a device that opens but never says HELLO, fails
        # every attempt: a new reason is news, the same one again every 250 ms would
        # flood the log, so it is repeated only as a reminder while the outage lasts.
        now = time.monotonic()
        last = self._reconnect_failures_reported.get(stage)
        if last is None or last[0] != message or now - last[1] >= RECONNECT_REMINDER_S:
            self._reconnect_failures_reported[stage] = (message, now)
            self._emit(EventKind.RECONNECT_FAILED, message)

    def _try_reconnect(self) -> None:
        now = time.monotonic()
        if now < self._next_reconnect_s:
            self._closing.wait(min(self._next_reconnect_s - now, 0.05))
            return
        self._next_reconnect_s = now + self._reconnect_period_s
        try:
            port = self._open_port()
        except GloveError as exc:
            self._report_reconnect_failure("open", str(exc))
            return
        try:
            hello, early = self._handshake(port)
        except GloveError as exc:
            with contextlib.suppress(Exception):
                port.close()
            if not self._closing.is_set():
                self._report_reconnect_failure("handshake", f"handshake failed: {exc}")
            return
        self._hello = hello
        self._last_glove_seq = None
        self._last_rx_s = time.monotonic()
        with self._write_lock:
            self._port = port
        self._connected_s = time.monotonic()
        self._stale_reported = False
        with self._stats_lock:
            self._reconnects += 1
        last = self._status
        known = (
            "no STATUS yet"
            if last is None
            else f"last STATUS ({time.monotonic() - last.received_s:.2f} s old): "
            f"{last.status.state.name}"
        )
        self._emit(
            EventKind.RECONNECTED,
            f"reconnected to {self._url}: {self._describe_hello()}; {known}. "
            "Nothing was re-armed or re-sent; fresh STATUS events follow.",
            None if last is None else last.status,
        )
        for item in early:
            self._dispatch(item)

    # ------------------------------------------------------------------ threads

    def _reader_loop(self) -> None:
        try:
            self._reader_loop_body()
        except BaseException as exc:
            # A driver bug must not leave the glove armed with nobody listening: the heartbeat
            # thread stops once this thread is dead, so the glove's watchdog takes over.
            logger.exception("glove reader thread crashed")
            self._emit(EventKind.DISCONNECTED, f"driver reader thread crashed: {exc!r}")
            self._fail_pending(GloveDisconnectedError(f"driver reader thread crashed: {exc!r}"))
            raise

    def _reader_loop_body(self) -> None:
        while not self._closing.is_set():
            port = self._port
            if port is None:
                if self._reconnect:
                    self._try_reconnect()
                else:
                    self._closing.wait(0.05)
                continue
            if self._link_broken is not None:
                self._drop_link(self._link_broken)
                continue
            try:
                waiting = port.in_waiting
                data = port.read(waiting if waiting > 0 else 1)
            except PORT_ERRORS as exc:
                if not self._closing.is_set():
                    self._drop_link(f"read failed: {exc}")
                continue
            if data:
                for item in self._decoder.feed(data):
                    self._dispatch(item)
            self._check_status_stale()

    def _check_status_stale(self) -> None:
        """Reader thread: report a connected glove whose STATUS stopped coming.

        Here and not on the heartbeat thread: events (and the application's callback)
        run on the reader thread only, and a slow callback must never delay a heartbeat.
        The read timeout (``READ_TIMEOUT_S``) bounds how late it is noticed.
        """
        if self._stale_reported or self._port is None:
            return
        last = self._status
        last_s = self._connected_s if last is None else max(last.received_s, self._connected_s)
        now = time.monotonic()
        if now - last_s > STATUS_STALE_AFTER_S:
            self._stale_reported = True
            self._emit(EventKind.STATUS_STALE, f"no STATUS for {now - last_s:.2f} s")

    def _heartbeat_loop(self) -> None:
        period = self._heartbeat_period_s
        next_s = time.monotonic()
        while not self._closing.wait(max(0.0, next_s - time.monotonic())):
            now = time.monotonic()
            next_s += period
            if next_s < now:
                next_s = now + period  # we were starved: skip, don't burst
            if not self.connected:
                continue
            if self._heartbeat_allowed(now):
                self._heartbeat_seq = (self._heartbeat_seq + 1) & 0xFFFF
                with contextlib.suppress(GloveDisconnectedError):
                    self._send_frame(encode(Heartbeat(), self._heartbeat_seq))

    def _heartbeat_allowed(self, now: float) -> bool:
        if not self._heartbeat_enabled or not self._reader.is_alive():
            return False
        if now - self._last_rx_s > HEARTBEAT_REQUIRES_RX_S:
            return False
        return self._liveness_timeout_s is None or (
            now - self._last_keepalive_s <= self._liveness_timeout_s
        )

    # ------------------------------------------------------------------ dispatch

    def _dispatch(self, item: Frame | DecodeError) -> None:
        if isinstance(item, DecodeError):
            with self._stats_lock:
                self._bad_frames += 1
            logger.debug("bad frame from glove: %s %s", item.kind.value, item.detail)
            return
        self._last_rx_s = time.monotonic()
        self._last_hello_sent_s = None  # the glove is heard: a HELLO needs no wide spacing
        with self._stats_lock:
            self._frames_received += 1
            if self._last_glove_seq is not None:
                gap = (item.seq - self._last_glove_seq - 1) & 0xFFFF
                if gap < 0x8000:
                    self._missed_frames += gap
            self._last_glove_seq = item.seq
        msg = item.message
        if isinstance(msg, (Ack, Nak)):
            with self._pending_lock:
                pending = self._pending.get(msg.acked_seq)
            if pending is None or pending.event.is_set():
                with self._stats_lock:
                    self._late_replies += 1
                return
            if msg.acked_type != pending.msg_type:
                pending.error = GloveProtocolError(
                    f"reply for seq {msg.acked_seq} names type {msg.acked_type:#04x}, "
                    f"expected {pending.msg_type.name}"
                )
            else:
                pending.reply = msg
                pending.status_count_at_reply = self._status_count
            pending.event.set()
        elif isinstance(msg, Status):
            sample = StatusSample(time.monotonic(), item.seq, msg)
            with self._status_cond:
                previous = self._status
                self._status = sample
                self._status_count += 1
                self._status_cond.notify_all()
            self._stale_reported = False
            self._report_changes(None if previous is None else previous.status, msg)
        elif isinstance(msg, GloveHello):
            try:
                # The same checks as the handshake's: a glove that restarted with other
                # firmware or settings must not be driven as if it were the old one.
                self._check_hello(msg)
            except GloveError as e:
                self._hello = msg
                self._drop_link(f"glove announced settings the driver cannot use: {e}")
                return
            self._hello = msg
            self._emit(EventKind.GLOVE_HELLO, f"glove announced itself: {self._describe_hello()}")

    def _report_changes(self, previous: Status | None, current: Status) -> None:
        if previous is None or previous.state != current.state:
            before = "unknown" if previous is None else previous.state.name
            self._emit(EventKind.STATE_CHANGED, f"state {before} -> {current.state.name}", current)
        before_faults = Fault.NONE if previous is None else previous.faults
        raised = current.faults & ~before_faults
        cleared = before_faults & ~current.faults
        if raised:
            self._emit(EventKind.FAULT_RAISED, f"fault raised: {raised!r}", current, raised)
        if cleared:
            self._emit(EventKind.FAULT_CLEARED, f"fault cleared: {cleared!r}", current, cleared)
        # uptime_ms wraps after ~49.7 days; a drop far from the wrap point is a reboot.
        if previous is not None and current.uptime_ms < previous.uptime_ms:
            if previous.uptime_ms - current.uptime_ms < 0x8000_0000:
                self._emit(
                    EventKind.GLOVE_REBOOTED,
                    f"glove rebooted (uptime {previous.uptime_ms} -> {current.uptime_ms} ms)",
                    current,
                )

    def _emit(
        self,
        kind: EventKind,
        message: str,
        status: Status | None = None,
        faults: Fault = Fault.NONE,
    ) -> None:
        event = GloveEvent(time.monotonic(), kind, message, status, faults)
        self.events.append(event)
        level = logging.WARNING if kind in _WARNING_EVENTS else logging.INFO
        logger.log(level, "glove %s: %s", kind.value, message)
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:  # a broken callback must not kill the reader thread
                logger.exception("glove event callback failed")


_WARNING_EVENTS = frozenset(
    {
        EventKind.DISCONNECTED,
        EventKind.RECONNECT_FAILED,
        EventKind.GLOVE_REBOOTED,
        EventKind.FAULT_RAISED,
        EventKind.STATUS_STALE,
        EventKind.STOP_FAILED,
    }
)
