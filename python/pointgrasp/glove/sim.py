"""Simulated glove firmware, and a real-time runner that serves it on a pseudo-terminal.

``SimulatedGlove`` is the reference behaviour of the glove's microcontroller (see
docs/protocol.md): boot, HELLO, the DISARMED/ARMED/CLOSING/HOLDING/OPENING/STOPPED/FAULT
state machine, the host watchdog, the closing timeout, duplicate detection by
(seq, CRC), NAKs for malformed frames and a 50 Hz STATUS stream. It has no I/O and
reads time from an injectable ``clock`` so tests can drive it deterministically: feed bytes
with ``receive``, advance with ``tick``, collect the glove's bytes with ``take_output``.

Physics (two tendon motors working in opposition; positions are normalised tendon
retraction, 0 = paid out, 1 = fully retracted):

* motor 0 (flexion) closes the hand, motor 1 (extension) opens it; the open hand is (0, 1).
* each powered motor moves toward its target at no more than ``speed_limit_per_s``;
* current = ``base_current_ma`` + load; flexion load rises with ``contact_stiffness_ma`` per
  unit of travel past ``contact_position`` (the object), and both motors load with
  ``cocontraction_stiffness_ma`` per unit the tendons overlap (flexion + extension > 1);
* a motor that would exceed its current limit stalls there (the motor driver is current
  limited), so on an object the flexion motor stops where current == limit;
* an unpowered motor holds still and draws nothing.

Integration is exact per sub-step (``max_physics_step_s``); cost is O(1) per sub-step.

``PtySimulator`` runs a ``SimulatedGlove`` in a thread on a pty (``os.openpty``, raw mode),
optionally behind a symlink that it re-points when the simulated cable is re-plugged (the
same thing udev's /dev/serial/by-id links do for a USB glove), with seeded byte corruption
in both directions for fault-injection tests.
"""

from __future__ import annotations

import errno
import math
import os
import queue
import random
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Union

from pointgrasp.glove.protocol import (
    ARMED_STATES,
    HOST_MESSAGE_TYPES,
    LATCHING_FAULTS,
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
    GloveState,
    Grasp,
    Heartbeat,
    HostHello,
    Message,
    Nak,
    NakReason,
    Release,
    Status,
    Stop,
    encode,
)

__all__ = [
    "EXTENSION",
    "FLEXION",
    "MOTOR_COUNT",
    "ExecutedCommand",
    "PtySimulator",
    "SimConfig",
    "SimEvent",
    "SimulatedGlove",
    "contact_position_for_width",
    "sim_pty",
]

FLEXION = 0
EXTENSION = 1
MOTOR_COUNT = 2
OPEN_POSITIONS = (0.0, 1.0)

# Malformed-but-authentic frames (CRC valid, so the seq is trustworthy) are NAKed with:
_NAK_FOR_DECODE_ERROR = {
    DecodeErrorKind.BAD_VERSION: NakReason.BAD_VERSION,
    DecodeErrorKind.UNKNOWN_TYPE: NakReason.UNKNOWN_TYPE,
    DecodeErrorKind.UNEXPECTED_TYPE: NakReason.UNKNOWN_TYPE,
    DecodeErrorKind.BAD_LENGTH: NakReason.BAD_LENGTH,
    DecodeErrorKind.BAD_FIELD: NakReason.BAD_FIELD,
}


def contact_position_for_width(width_m: float, *, max_aperture_m: float = 0.12) -> float:
    """Flexion position at which fingers touch an object ``width_m`` wide, for a hand whose
    fully open aperture is ``max_aperture_m`` (linear model: aperture = max * (1 - flexion))."""
    if not (math.isfinite(width_m) and width_m >= 0.0 and max_aperture_m > 0.0):
        raise ValueError(f"bad width {width_m!r} / aperture {max_aperture_m!r}")
    return min(1.0, max(0.0, 1.0 - width_m / max_aperture_m))


@dataclass
class SimConfig:
    """Firmware and plant parameters of the simulated glove (defaults match docs/protocol.md)."""

    firmware_version: tuple[int, int, int] = (1, 0, 0)
    watchdog_s: float = 0.300
    status_period_s: float = 0.020  # 50 Hz
    boot_time_s: float = 0.050
    max_close_time_s: float = 2.0
    speed_limit_per_s: float = 0.8
    contact_position: float | None = 0.6  # None: empty hand, nothing to touch
    contact_stiffness_ma: float = 8000.0  # mA per unit of flexion past contact
    cocontraction_stiffness_ma: float = 4000.0  # mA per unit of tendon overlap
    base_current_ma: float = 50.0  # powered motor, no load
    max_command_current_ma: int = 1200  # GRASP limits above this are NAKed
    overcurrent_trip_ma: int = 1500  # hardware trip, independent of the commanded limit
    release_current_limit_ma: int = 400
    cocontraction_tolerance: float = 0.02  # GRASP with flexion + extension > 1 + this is NAKed
    position_tolerance: float = 0.002  # a motor this close to its target has arrived
    bad_frame_rate_limit_per_s: int = 20
    duplicate_history: int = 8
    reboot_on_replug: bool = False  # True: a bus-powered board that resets on replug
    max_physics_step_s: float = 0.005
    initial_positions: tuple[float, float] = OPEN_POSITIONS

    def __post_init__(self) -> None:
        for name in ("watchdog_s", "status_period_s", "max_close_time_s", "speed_limit_per_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if not 0.001 <= self.watchdog_s <= 65.535:
            raise ValueError("watchdog_s must fit the HELLO's u16 milliseconds")
        if self.contact_position is not None and not 0.0 <= self.contact_position <= 1.0:
            raise ValueError("contact_position must be in [0, 1] or None")


@dataclass(frozen=True)
class SimEvent:
    """Something the firmware did, stamped with the simulator's clock."""

    time_s: float
    kind: str  # boot, hello, state, fault, fault_cleared, power_on, power_cut, link_up, ...
    detail: str


@dataclass(frozen=True)
class ExecutedCommand:
    """A command the glove processed (executed or refused) -- duplicates are not in here."""

    time_s: float
    seq: int
    message: Message
    response: Union[Ack, Nak]


@dataclass
class _HistoryEntry:
    seq: int
    crc: int
    response: Union[Ack, Nak]
    is_get_status: bool


@dataclass
class _Motor:
    position: float
    target: float
    limit_ma: float = 0.0
    current_ma: float = 0.0
    external_load_ma: float = 0.0


class SimulatedGlove:
    """The glove firmware, without I/O. Thread-safe (one lock around every public method).

    Use: ``power_on()``, then repeatedly ``receive(bytes)`` / ``tick()`` / ``take_output()``.
    ``on_event`` (optional) is called for every SimEvent as it is logged, with the glove's
    lock held. The logs keep the last ``log_limit`` entries.
    """

    def __init__(
        self,
        config: SimConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        on_event: Callable[[SimEvent], None] | None = None,
        log_limit: int = 100_000,
    ) -> None:
        self.config = config if config is not None else SimConfig()
        self._clock = clock
        self._on_event = on_event
        self._lock = threading.RLock()
        self._decoder = FrameDecoder(accept=HOST_MESSAGE_TYPES)
        self._tx = bytearray()
        self._tx_seq = 0
        self._state = GloveState.BOOT
        self._faults = Fault.NONE
        self._powered = False
        self._motors = [
            _Motor(position=p, target=p) for p in self.config.initial_positions[:MOTOR_COUNT]
        ]
        self._contact_position = self.config.contact_position
        self._powered_on = False
        self._boot_started_s = 0.0
        self._physics_s = 0.0
        self._next_status_s = math.inf
        self._closing_since_s = 0.0
        self._last_host_frame_s: float | None = None
        self._last_cmd_seq = 0
        self._rx_bad_frames = 0
        self._bad_frame_times: deque[float] = deque()
        self._history: deque[_HistoryEntry] = deque(maxlen=self.config.duplicate_history)
        # Bounded so a long-running simulator does not grow without limit.
        self._executed: deque[ExecutedCommand] = deque(maxlen=log_limit)
        self._duplicates: deque[ExecutedCommand] = deque(maxlen=log_limit)
        self._events: deque[SimEvent] = deque(maxlen=log_limit)
        self._link_up = True

    # ------------------------------------------------------------------ lifecycle / link

    def power_on(self) -> None:
        """(Re)boot: state BOOT for ``boot_time_s``, then HELLO and DISARMED."""
        with self._lock:
            now = self._clock()
            self._powered_on = True
            self._boot(now)

    def link_down(self) -> None:
        """The host connection went away (cable unplugged): drop any partial frame."""
        with self._lock:
            self._decoder.reset()
            self._tx.clear()
            self._link_up = False
            self._log(self._clock(), "link_down", "host link lost")

    def link_up(self) -> None:
        """A host connection appeared: announce with HELLO (or reboot, if configured)."""
        with self._lock:
            now = self._clock()
            self._link_up = True
            self._log(now, "link_up", "host link up")
            if self.config.reboot_on_replug:
                self._boot(now)
            elif self._state != GloveState.BOOT:
                self._send(self._hello())

    # ------------------------------------------------------------------ I/O

    def receive(self, data: bytes) -> None:
        """Bytes from the host, processed at the current clock time."""
        with self._lock:
            now = self._clock()
            self._advance(now)
            # Judge the silence that ended with these bytes before they feed the watchdog.
            self._check_watchdog(now)
            for item in self._decoder.feed(data):
                if isinstance(item, DecodeError):
                    self._on_bad_frame(item, now)
                else:
                    self._on_frame(item, now)

    def tick(self) -> None:
        """Advance physics, watchdog, timeouts and the STATUS schedule to the clock's time."""
        with self._lock:
            now = self._clock()
            self._advance(now)
            if self._state == GloveState.BOOT:
                return
            self._update_bad_frame_rate(now)
            self._check_watchdog(now)
            if now >= self._next_status_s:
                self._send(self._status_message(now))
                self._next_status_s += self.config.status_period_s
                if self._next_status_s <= now:
                    # We fell behind (paused process); resume the steady rate from now.
                    self._next_status_s = now + self.config.status_period_s

    def take_output(self) -> bytes:
        """Bytes the glove wants to send (and forget them)."""
        with self._lock:
            out = bytes(self._tx)
            self._tx.clear()
            return out

    # ------------------------------------------------------------------ fault injection

    def set_external_load_ma(self, motor: int, current_ma: float) -> None:
        """Add a load current to a motor (e.g. spasticity, a jammed tendon) -- above
        ``overcurrent_trip_ma`` this trips OVERCURRENT."""
        with self._lock:
            self._advance(self._clock())
            self._motors[motor].external_load_ma = float(current_ma)

    def set_contact_position(self, position: float | None) -> None:
        """Put an object in the hand (flexion position of contact) or remove it (None)."""
        with self._lock:
            self._advance(self._clock())
            self._contact_position = position

    # ------------------------------------------------------------------ observation

    @property
    def state(self) -> GloveState:
        with self._lock:
            return self._state

    @property
    def faults(self) -> Fault:
        with self._lock:
            return self._faults

    @property
    def motor_powered(self) -> bool:
        with self._lock:
            return self._powered

    @property
    def positions(self) -> tuple[float, ...]:
        with self._lock:
            return tuple(m.position for m in self._motors)

    @property
    def currents_ma(self) -> tuple[float, ...]:
        with self._lock:
            return tuple(m.current_ma for m in self._motors)

    @property
    def last_host_frame_s(self) -> float | None:
        """Clock time of the last valid host frame (what the watchdog measures from)."""
        with self._lock:
            return self._last_host_frame_s

    def executed_commands(self) -> list[ExecutedCommand]:
        with self._lock:
            return list(self._executed)

    def duplicate_commands(self) -> list[ExecutedCommand]:
        """Retries recognised as duplicates and answered without executing again."""
        with self._lock:
            return list(self._duplicates)

    def events(self) -> list[SimEvent]:
        with self._lock:
            return list(self._events)

    # ------------------------------------------------------------------ internals

    def _log(self, now: float, kind: str, detail: str) -> None:
        event = SimEvent(now, kind, detail)
        self._events.append(event)
        if self._on_event is not None:
            self._on_event(event)  # called with the glove's lock held: keep it short

    def _boot(self, now: float) -> None:
        self._cut_power(now, "boot")
        self._state = GloveState.BOOT
        self._faults = Fault.NONE
        self._boot_started_s = now
        self._physics_s = now
        self._history.clear()
        self._last_host_frame_s = None
        self._next_status_s = math.inf
        self._decoder.reset()
        self._log(now, "boot", "booting")

    def _hello(self) -> GloveHello:
        major, minor, patch = self.config.firmware_version
        return GloveHello(
            major,
            minor,
            patch,
            PROTOCOL_VERSION,
            MOTOR_COUNT,
            round(self.config.watchdog_s * 1000),
            self.config.max_command_current_ma,
        )

    def _send(self, msg: Message) -> None:
        if self._link_up:
            self._tx += encode(msg, self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF

    def _status_message(self, now: float) -> Status:
        uptime_ms = int((now - self._boot_started_s) * 1000) & 0xFFFF_FFFF
        return Status(
            self._state,
            self._faults,
            self._last_cmd_seq,
            uptime_ms,
            self._rx_bad_frames & 0xFFFF,
            tuple(m.position for m in self._motors),
            tuple(min(0xFFFF, round(m.current_ma)) for m in self._motors),
        )

    def _set_state(self, state: GloveState, now: float) -> None:
        if state != self._state:
            self._log(now, "state", f"{self._state.name} -> {state.name}")
            self._state = state

    def _power_on_motors(self, now: float) -> None:
        if not self._powered:
            self._powered = True
            for motor in self._motors:
                motor.target = motor.position
                motor.limit_ma = self.config.release_current_limit_ma
            self._log(now, "power_on", "motor power on")

    def _cut_power(self, now: float, reason: str) -> None:
        if self._powered:
            self._log(now, "power_cut", reason)
        self._powered = False
        for motor in self._motors:
            motor.target = motor.position
            motor.current_ma = 0.0

    def _raise_fault(self, fault: Fault, now: float, detail: str) -> None:
        self._faults |= fault
        self._log(now, "fault", f"{fault.name}: {detail}")
        self._cut_power(now, fault.name or "fault")
        self._set_state(GloveState.FAULT, now)

    def _check_watchdog(self, now: float) -> None:
        if (
            self._state in ARMED_STATES
            and self._last_host_frame_s is not None
            and now - self._last_host_frame_s > self.config.watchdog_s
        ):
            self._raise_fault(
                Fault.HOST_LOST,
                now,
                f"no valid host frame for {now - self._last_host_frame_s:.3f} s",
            )

    def _on_bad_frame(self, err: DecodeError, now: float) -> None:
        if self._state == GloveState.BOOT:
            return
        self._rx_bad_frames += 1
        self._bad_frame_times.append(now)
        self._update_bad_frame_rate(now)
        reason = _NAK_FOR_DECODE_ERROR.get(err.kind)
        # Only frames whose CRC checked can be NAKed: otherwise the seq may itself be damaged.
        if reason is not None and err.seq is not None and err.msg_type is not None:
            self._send(Nak(err.seq, err.msg_type, reason))

    def _update_bad_frame_rate(self, now: float) -> None:
        while self._bad_frame_times and now - self._bad_frame_times[0] > 1.0:
            self._bad_frame_times.popleft()
        too_many = len(self._bad_frame_times) > self.config.bad_frame_rate_limit_per_s
        if too_many and not self._faults & Fault.BAD_FRAME_RATE:
            self._faults |= Fault.BAD_FRAME_RATE
            self._log(now, "warning", f"BAD_FRAME_RATE: {len(self._bad_frame_times)} in 1 s")
        elif not too_many and self._faults & Fault.BAD_FRAME_RATE:
            self._faults &= ~Fault.BAD_FRAME_RATE
            self._log(now, "warning_cleared", "BAD_FRAME_RATE")

    def _on_frame(self, frame: Frame, now: float) -> None:
        if self._state == GloveState.BOOT:
            return  # the application is not running yet (bootloader); nothing is answered
        # Every valid host frame proves the host and the link are alive: feed the watchdog.
        self._last_host_frame_s = now
        msg = frame.message
        if isinstance(msg, Heartbeat):
            return
        if isinstance(msg, HostHello):
            self._history.clear()  # new session, new sequence numbers
            self._log(now, "hello", f"host HELLO seq {frame.seq}")
            self._send(self._hello())
            return
        for entry in self._history:
            if entry.seq == frame.seq and entry.crc == frame.crc:
                self._duplicates.append(ExecutedCommand(now, frame.seq, msg, entry.response))
                self._send(entry.response)
                if entry.is_get_status and isinstance(entry.response, Ack):
                    self._send(self._status_message(now))
                return
        response = self._execute(msg, frame.seq, now)
        self._last_cmd_seq = frame.seq
        self._history.append(
            _HistoryEntry(frame.seq, frame.crc, response, isinstance(msg, GetStatus))
        )
        self._executed.append(ExecutedCommand(now, frame.seq, msg, response))
        self._send(response)
        if isinstance(msg, GetStatus):
            self._send(self._status_message(now))

    def _refusal(self, msg_type: int, seq: int) -> Nak | None:
        """NAK for a motion/arm command in a state that forbids it, else None."""
        if self._state == GloveState.STOPPED:
            return Nak(seq, msg_type, NakReason.STOP_LATCHED)
        if self._state == GloveState.FAULT:
            return Nak(seq, msg_type, NakReason.FAULT_ACTIVE)
        if self._state not in ARMED_STATES:
            return Nak(seq, msg_type, NakReason.NOT_ARMED)
        return None

    def _execute(self, msg: Message, seq: int, now: float) -> Union[Ack, Nak]:
        cfg = self.config
        ack = Ack(seq, msg.TYPE)
        if isinstance(msg, Stop):
            self._faults |= Fault.STOP_LATCHED
            self._cut_power(now, "STOP")
            self._set_state(GloveState.STOPPED, now)
            return ack
        if isinstance(msg, GetStatus):
            return ack
        if isinstance(msg, ClearFault):
            if self._state not in (GloveState.STOPPED, GloveState.FAULT):
                return ack  # nothing latched: idempotent no-op
            if self._overcurrent_present():
                return Nak(seq, msg.TYPE, NakReason.FAULT_ACTIVE)
            self._faults &= ~LATCHING_FAULTS
            self._log(now, "fault_cleared", "latched faults cleared")
            self._set_state(GloveState.DISARMED, now)
            return ack
        if isinstance(msg, Arm):
            if self._state in ARMED_STATES:
                return ack
            if self._state == GloveState.DISARMED:
                self._power_on_motors(now)
                self._set_state(GloveState.ARMED_IDLE, now)
                return ack
            refusal = self._refusal(msg.TYPE, seq)
            assert refusal is not None  # STOPPED or FAULT here
            return refusal
        if isinstance(msg, Grasp):
            refusal = self._refusal(msg.TYPE, seq)
            if refusal is not None:
                return refusal
            if len(msg.targets) != MOTOR_COUNT:
                return Nak(seq, msg.TYPE, NakReason.BAD_MOTOR_COUNT)
            if max(msg.current_limits_ma) > cfg.max_command_current_ma:
                return Nak(seq, msg.TYPE, NakReason.LIMIT_OUT_OF_RANGE)
            if msg.targets[FLEXION] + msg.targets[EXTENSION] > 1.0 + cfg.cocontraction_tolerance:
                return Nak(seq, msg.TYPE, NakReason.BAD_TARGET)
            self._set_targets(msg.targets, msg.current_limits_ma)
            self._closing_since_s = now
            self._set_state(GloveState.CLOSING, now)
            return ack
        if isinstance(msg, Release):
            refusal = self._refusal(msg.TYPE, seq)
            if refusal is not None:
                return refusal
            limit = cfg.release_current_limit_ma
            self._set_targets(OPEN_POSITIONS, (limit, limit))
            self._set_state(GloveState.OPENING, now)
            return ack
        # HostHello and Heartbeat are handled before; glove-side types are filtered by the
        # decoder. Anything else is a programming error in this simulator.
        raise GloveError(f"simulator cannot execute {msg!r}")

    def _set_targets(self, targets: tuple[float, ...], limits_ma: tuple[int, ...]) -> None:
        for motor, target, limit in zip(self._motors, targets, limits_ma):
            motor.target = target
            motor.limit_ma = float(limit)

    def _overcurrent_present(self) -> bool:
        trip = self.config.overcurrent_trip_ma
        return any(m.external_load_ma + self.config.base_current_ma > trip for m in self._motors)

    # ------------------------------------------------------------------ physics

    def _advance(self, now: float) -> None:
        if not self._powered_on:
            return
        if self._state == GloveState.BOOT and now - self._boot_started_s >= self.config.boot_time_s:
            booted_s = self._boot_started_s + self.config.boot_time_s
            self._set_state(GloveState.DISARMED, booted_s)
            self._physics_s = booted_s
            self._send(self._hello())
            self._next_status_s = booted_s
        while self._physics_s < now:
            dt = min(self.config.max_physics_step_s, now - self._physics_s)
            self._physics_s += dt
            self._step(dt, self._physics_s)

    def _load_ma(self, motor_index: int, flexion: float, extension: float) -> float:
        cfg = self.config
        overlap = max(0.0, flexion + extension - 1.0)
        load = cfg.cocontraction_stiffness_ma * overlap
        if motor_index == FLEXION and self._contact_position is not None:
            load += cfg.contact_stiffness_ma * max(0.0, flexion - self._contact_position)
        return load

    def _stall_position(self, motor_index: int, other_position: float) -> float:
        """Highest position at which this motor's current stays within its limit."""
        cfg = self.config
        motor = self._motors[motor_index]
        if motor.limit_ma <= cfg.base_current_ma:
            return motor.position  # cannot even overcome its own friction: no pulling
        headroom = motor.limit_ma - cfg.base_current_ma
        # Loads are piecewise linear and increasing in the motor's own position: solve each.
        limit = 1.0 - other_position + headroom / cfg.cocontraction_stiffness_ma
        if motor_index == FLEXION and self._contact_position is not None:
            # Both terms can act at once; bisect the (monotone) total load for robustness.
            low, high = 0.0, 1.0
            for _ in range(40):
                mid = 0.5 * (low + high)
                if self._load_ma(FLEXION, mid, other_position) <= headroom:
                    low = mid
                else:
                    high = mid
            return low
        return min(1.0, max(0.0, limit))

    def _step(self, dt: float, now: float) -> None:
        cfg = self.config
        if self._powered:
            max_move = cfg.speed_limit_per_s * dt
            # Motors paying out move first: easing tension never needs current headroom.
            order = sorted(
                range(MOTOR_COUNT),
                key=lambda i: self._motors[i].target >= self._motors[i].position,
            )
            for index in order:
                motor = self._motors[index]
                other = self._motors[1 - index].position
                goal = min(motor.target, self._stall_position(index, other))
                delta = max(-max_move, min(max_move, goal - motor.position))
                motor.position = min(1.0, max(0.0, motor.position + delta))
            flexion = self._motors[FLEXION].position
            extension = self._motors[EXTENSION].position
            for index, motor in enumerate(self._motors):
                motor.current_ma = (
                    cfg.base_current_ma
                    + self._load_ma(index, flexion, extension)
                    + motor.external_load_ma
                )
            worst = max(m.current_ma for m in self._motors)
            if worst > cfg.overcurrent_trip_ma:
                self._raise_fault(Fault.OVERCURRENT, now, f"{worst:.0f} mA")
                return
        if self._state == GloveState.CLOSING:
            if self._all_arrived():
                self._set_state(GloveState.HOLDING, now)
            elif now - self._closing_since_s > cfg.max_close_time_s:
                self._raise_fault(
                    Fault.CLOSE_TIMEOUT, now, f"still closing after {cfg.max_close_time_s} s"
                )
        elif self._state == GloveState.OPENING and self._all_arrived():
            self._set_state(GloveState.ARMED_IDLE, now)

    def _all_arrived(self) -> bool:
        tol = self.config.position_tolerance
        for index, motor in enumerate(self._motors):
            goal = min(motor.target, self._stall_position(index, self._motors[1 - index].position))
            if abs(motor.position - goal) > tol:
                return False
        return True


# ============================================================================ pty transport


class PtySimulator:
    """Serve a ``SimulatedGlove`` on a pseudo-terminal from a background thread.

    ``path`` is what a driver should open: the symlink ``link_path`` if given (re-pointed to
    the new pty on every ``replug``), else the pty's slave device. ``unplug`` closes the pty
    (the driver's reads/writes fail exactly as for a pulled USB cable); ``replug`` creates a
    new one. The glove keeps running while unplugged (its watchdog fires as on real hardware).

    ``corrupt_probability`` replaces each byte, in both directions independently, by a
    different random value with that probability (``random.Random(seed)``).

    Use as a context manager; ``close`` stops the thread and removes the pty and symlink.
    """

    def __init__(
        self,
        glove: SimulatedGlove | None = None,
        *,
        config: SimConfig | None = None,
        link_path: str | os.PathLike[str] | None = None,
        corrupt_probability: float = 0.0,
        seed: int = 0,
        tick_s: float = 0.002,
    ) -> None:
        if glove is not None and config is not None:
            raise ValueError("pass either a glove or a config, not both")
        if not 0.0 <= corrupt_probability <= 1.0:
            raise ValueError("corrupt_probability must be in [0, 1]")
        self.glove = glove if glove is not None else SimulatedGlove(config)
        self._link_path = Path(link_path) if link_path is not None else None
        self._corrupt_probability = corrupt_probability
        self._rng = random.Random(seed)
        self._tick_s = tick_s
        self._master: int | None = None
        self._slave: int | None = None
        self._device_path: str | None = None
        self._tx_backlog = bytearray()
        self._requests: queue.Queue[tuple[str, threading.Event]] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._tx_muted = False
        self.bytes_corrupted = 0
        self.bytes_dropped = 0

    # ------------------------------------------------------------------ public

    @property
    def device_path(self) -> str:
        """Current pty slave device (changes on replug)."""
        if self._device_path is None:
            raise GloveError("simulator is not plugged in")
        return self._device_path

    @property
    def path(self) -> str:
        """What to open: the symlink if one was requested, else the device."""
        return str(self._link_path) if self._link_path is not None else self.device_path

    def start(self) -> PtySimulator:
        if self._thread is not None:
            raise GloveError("simulator already started")
        link = self._link_path
        if link is not None and link.exists() and not link.is_symlink():
            # The link is re-pointed with os.replace and removed on close: never do that
            # to a file someone else put there.
            raise GloveError(f"{link} exists and is not a symlink: pick another --link path")
        try:
            self._open_pty()
        except OSError:
            self._close_pty()  # no descriptor outlives a failed start
            raise
        self.glove.power_on()
        self._thread = threading.Thread(target=self._run, name="glove-sim", daemon=True)
        self._thread.start()
        return self

    def unplug(self, *, timeout_s: float = 1.0) -> None:
        """Close the pty, as if the cable were pulled."""
        self._request("unplug", timeout_s)

    def replug(self, *, timeout_s: float = 1.0) -> None:
        """Create a new pty (re-pointing the symlink) and announce with HELLO."""
        self._request("replug", timeout_s)

    def set_tx_muted(self, muted: bool) -> None:
        """Fault injection: drop everything the glove sends (a one-way link) while True."""
        self._tx_muted = muted

    def close(self) -> None:
        """Stop the thread, remove the pty and symlink; re-raises a crash of the sim thread
        (as GloveError) so a broken simulator cannot pass silently."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_pty()
        if self._link_path is not None and self._link_path.is_symlink():
            self._link_path.unlink()
        if self._error is not None:
            raise GloveError(f"simulator thread crashed: {self._error!r}") from self._error

    def __enter__(self) -> PtySimulator:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _request(self, action: str, timeout_s: float) -> None:
        if self._thread is None or not self._thread.is_alive():
            raise GloveError(f"simulator thread is not running ({self._error!r})")
        done = threading.Event()
        self._requests.put((action, done))
        if not done.wait(timeout_s):
            raise GloveError(f"simulator did not {action} within {timeout_s} s")

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        try:
            # Raw on both ends (the termios is shared): no echo, no CR/LF translation, no
            # line buffering, even for bytes written before the driver opens the port.
            tty.setraw(master)
            tty.setraw(slave)
            os.set_blocking(master, False)
            device_path = os.ttyname(slave)
        except OSError:
            os.close(master)
            os.close(slave)
            raise
        self._master, self._slave = master, slave
        self._device_path = device_path
        self._tx_backlog.clear()
        if self._link_path is not None:
            # Atomic re-point: a driver never sees a missing link, only the old or new target.
            tmp = self._link_path.with_name(self._link_path.name + ".tmp")
            if tmp.is_symlink():
                tmp.unlink()
            elif tmp.exists():
                raise OSError(f"{tmp} exists and is not a symlink")
            os.symlink(self._device_path, tmp)
            os.replace(tmp, self._link_path)

    def _close_pty(self) -> None:
        # We hold the slave open ourselves (so the master never reads EIO while no driver is
        # attached); closing both ends hangs up the driver's descriptor.
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        self._device_path = None

    def _corrupt(self, data: bytes) -> bytes:
        p = self._corrupt_probability
        if p <= 0.0 or not data:
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self._rng.random() < p:
                out[i] ^= self._rng.randrange(1, 256)
                self.bytes_corrupted += 1
        return bytes(out)

    def _serve_requests(self) -> None:
        while True:
            try:
                action, done = self._requests.get_nowait()
            except queue.Empty:
                return
            if action == "unplug" and self._master is not None:
                self._close_pty()
                self.glove.link_down()
            elif action == "replug" and self._master is None:
                self._open_pty()
                self.glove.link_up()
            done.set()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._serve_requests()
                master = self._master
                if master is None:
                    self.glove.tick()
                    self.glove.take_output()  # nobody to hear it
                    self._stop.wait(self._tick_s)
                    continue
                readable, _, _ = select.select([master], [], [], self._tick_s)
                if readable:
                    try:
                        data = os.read(master, 4096)
                    except OSError as exc:
                        if exc.errno not in (errno.EAGAIN, errno.EIO):
                            raise
                        data = b""
                    if data:
                        self.glove.receive(self._corrupt(data))
                self.glove.tick()
                out = self.glove.take_output()
                if not self._tx_muted:
                    self._write(master, self._corrupt(out))
        except Exception as exc:  # surfaced by close() and _request()
            self._error = exc

    def _write(self, master: int, data: bytes) -> None:
        self._tx_backlog += data
        if not self._tx_backlog:
            return
        try:
            written = os.write(master, self._tx_backlog)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise
            written = 0
        del self._tx_backlog[:written]
        # A UART with nobody reading drops bytes; keep at most 4 KiB (the decoder resyncs).
        excess = len(self._tx_backlog) - 4096
        if excess > 0:
            del self._tx_backlog[:excess]
            self.bytes_dropped += excess


@contextmanager
def sim_pty(
    config: SimConfig | None = None,
    *,
    link_path: str | os.PathLike[str] | None = None,
    corrupt_probability: float = 0.0,
    seed: int = 0,
) -> Iterator[str]:
    """Run a simulated glove on a pty for the duration of the block; yields the path to open."""
    with PtySimulator(
        config=config, link_path=link_path, corrupt_probability=corrupt_probability, seed=seed
    ) as sim:
        yield sim.path
