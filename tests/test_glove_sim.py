"""Simulated glove firmware, driven deterministically with a fake clock (no threads, no I/O),
plus its pty transport and the glove-sim CLI."""

from __future__ import annotations

import argparse
import os
import select
import struct
import time
import tty
from pathlib import Path

import pytest

from pointgrasp.glove.cli import add_parser, main
from pointgrasp.glove.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Arm,
    ClearFault,
    DecodeError,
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
    MsgType,
    Nak,
    NakReason,
    Release,
    Status,
    Stop,
    cobs_encode,
    crc16_ccitt_false,
    encode,
)
from pointgrasp.glove.sim import (
    EXTENSION,
    FLEXION,
    PtySimulator,
    SimConfig,
    SimulatedGlove,
    contact_position_for_width,
    sim_pty,
)


def raw_frame(version: int, msg_type: int, seq: int, payload: bytes) -> bytes:
    """A frame with a valid CRC but arbitrary content."""
    body = struct.pack("<BBH", version, msg_type, seq) + payload
    body += struct.pack("<H", crc16_ccitt_false(body))
    return b"\x00" + cobs_encode(body) + b"\x00"


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


class Bench:
    """A SimulatedGlove on a fake clock, with the host side's encoder/decoder."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.clock = FakeClock()
        self.glove = SimulatedGlove(config or SimConfig(), clock=self.clock)
        self.decoder = FrameDecoder()
        self.received: list[Frame] = []
        self.bad: list[DecodeError] = []
        self.seq = 0
        self.glove.power_on()

    def run(
        self, duration_s: float, *, step_s: float = 0.001, heartbeat_s: float | None = None
    ) -> None:
        """Advance time in ``step_s`` ticks, optionally heartbeating every ``heartbeat_s``."""
        end = self.clock.now_s + duration_s
        next_beat = self.clock.now_s
        while self.clock.now_s < end - 1e-12:
            self.clock.now_s = min(end, self.clock.now_s + step_s)
            if heartbeat_s is not None and self.clock.now_s >= next_beat:
                self.glove.receive(encode(Heartbeat(), 0))
                next_beat += heartbeat_s
            self.glove.tick()
            self.collect()

    def collect(self) -> None:
        for item in self.decoder.feed(self.glove.take_output()):
            if isinstance(item, Frame):
                self.received.append(item)
            else:
                self.bad.append(item)

    def send(self, msg: Message, seq: int | None = None) -> list[Message]:
        """Send one command; return the replies (ACK/NAK/HELLO/STATUS) it produced."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        return self.send_raw(encode(msg, seq))

    def send_raw(self, data: bytes) -> list[Message]:
        self.collect()
        before = len(self.received)
        self.glove.receive(data)
        self.collect()
        return [f.message for f in self.received[before:] if not isinstance(f.message, Status)]

    def statuses(self) -> list[Status]:
        return [f.message for f in self.received if isinstance(f.message, Status)]

    def booted(self) -> Bench:
        self.run(0.1)
        return self

    def armed(self) -> Bench:
        self.booted()
        assert self.send(Arm()) == [Ack(self.seq, MsgType.ARM)]
        return self


def ack(bench: Bench, msg_type: MsgType) -> list[Message]:
    return [Ack(bench.seq, msg_type)]


def nak(bench: Bench, msg_type: MsgType, reason: NakReason) -> list[Message]:
    return [Nak(bench.seq, msg_type, reason)]


# ----------------------------------------------------------------------------- boot, status


def test_boot_then_hello_then_status_at_50_hz() -> None:
    bench = Bench(SimConfig(boot_time_s=0.05))
    bench.run(0.049)
    assert bench.received == [] and bench.glove.state == GloveState.BOOT
    # Frames during boot are not answered (a bootloader would eat them).
    assert bench.send(HostHello()) == []
    bench.run(0.002)
    assert bench.glove.state == GloveState.DISARMED
    (hello,) = [f.message for f in bench.received if isinstance(f.message, GloveHello)]
    assert hello == GloveHello(1, 0, 0, PROTOCOL_VERSION, 2, 300, 1200)
    bench.received.clear()
    bench.run(1.0)
    assert len(bench.statuses()) == 50
    assert all(s.state == GloveState.DISARMED and s.currents_ma == (0, 0) for s in bench.statuses())
    assert bench.bad == []
    # The glove's own frame counter has no gaps.
    seqs = [f.seq for f in bench.received]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_host_hello_is_answered() -> None:
    bench = Bench().booted()
    (reply,) = bench.send(HostHello())
    assert isinstance(reply, GloveHello) and reply.motor_count == 2


def test_link_up_announces_or_reboots() -> None:
    bench = Bench().armed()
    bench.glove.link_down()
    bench.glove.link_up()
    bench.collect()
    assert isinstance(bench.received[-1].message, GloveHello)
    assert bench.glove.state == GloveState.ARMED_IDLE  # no reboot by default
    rebooting = Bench(SimConfig(reboot_on_replug=True)).armed()
    rebooting.glove.link_up()
    assert rebooting.glove.state == GloveState.BOOT
    assert not rebooting.glove.motor_powered
    rebooting.run(0.1)
    assert rebooting.glove.state == GloveState.DISARMED


# ----------------------------------------------------------------------------- commands


def test_motion_while_disarmed_is_refused() -> None:
    bench = Bench().booted()
    assert bench.send(Grasp((0.5, 0.0), (500, 500))) == nak(
        bench, MsgType.GRASP, NakReason.NOT_ARMED
    )
    assert bench.send(Release()) == nak(bench, MsgType.RELEASE, NakReason.NOT_ARMED)
    assert bench.glove.state == GloveState.DISARMED and not bench.glove.motor_powered


def test_arm_is_idempotent() -> None:
    bench = Bench().armed()
    assert bench.glove.motor_powered
    assert bench.send(Arm()) == ack(bench, MsgType.ARM)
    assert bench.glove.state == GloveState.ARMED_IDLE


def test_grasp_on_object_stalls_at_the_current_limit() -> None:
    config = SimConfig(contact_position=0.5)
    bench = Bench(config).armed()
    assert bench.send(Grasp((0.9, 0.0), (600, 600))) == ack(bench, MsgType.GRASP)
    assert bench.glove.state == GloveState.CLOSING
    trace: list[tuple[float, tuple[float, ...], tuple[float, ...]]] = []
    for _ in range(1500):
        bench.run(0.001, heartbeat_s=0.05)
        trace.append((bench.clock.now_s, bench.glove.positions, bench.glove.currents_ma))
    assert bench.glove.state == GloveState.HOLDING
    flexion, extension = bench.glove.positions
    # Stall where base + stiffness * (p - contact) == limit.
    expected = 0.5 + (600 - config.base_current_ma) / config.contact_stiffness_ma
    assert flexion == pytest.approx(expected, abs=1e-6)
    assert bench.glove.currents_ma[FLEXION] == pytest.approx(600, abs=0.5)
    assert extension == pytest.approx(0.0)
    # Speed limit respected at every step; extension paid out while flexion pulled.
    for (t0, p0, _), (t1, p1, _) in zip(trace, trace[1:]):
        for motor in (FLEXION, EXTENSION):
            assert abs(p1[motor] - p0[motor]) <= config.speed_limit_per_s * (t1 - t0) + 1e-9
    # Free motion draws the base current; after contact it rises steeply.
    free = [c[FLEXION] for _, p, c in trace if p[FLEXION] < 0.45]
    assert free and max(free) == pytest.approx(config.base_current_ma)
    contact = [(p[FLEXION], c[FLEXION]) for _, p, c in trace if 0.5 < p[FLEXION] < 0.55]
    assert contact
    for position, current in contact:
        assert current == pytest.approx(
            config.base_current_ma + config.contact_stiffness_ma * (position - 0.5), abs=1e-6
        )
    # The reported STATUS agrees with the physics.
    last = bench.statuses()[-1]
    assert last.state == GloveState.HOLDING and last.currents_ma[FLEXION] == 600


def test_grasp_without_object_reaches_the_target() -> None:
    bench = Bench(SimConfig(contact_position=None)).armed()
    bench.send(Grasp((0.7, 0.3), (600, 600)))
    bench.run(0.5, heartbeat_s=0.05)
    assert bench.glove.state == GloveState.CLOSING  # 0.7 at 0.8/s takes 0.875 s
    bench.run(0.5, heartbeat_s=0.05)
    assert bench.glove.state == GloveState.HOLDING
    assert bench.glove.positions == pytest.approx((0.7, 0.3), abs=1e-4)  # u16 targets
    assert bench.glove.currents_ma == pytest.approx((50.0, 50.0))


def test_release_opens_the_hand() -> None:
    bench = Bench().armed()
    bench.send(Grasp((0.8, 0.0), (600, 600)))
    bench.run(1.5, heartbeat_s=0.05)
    assert bench.send(Release()) == ack(bench, MsgType.RELEASE)
    assert bench.glove.state == GloveState.OPENING
    bench.run(1.5, heartbeat_s=0.05)
    assert bench.glove.state == GloveState.ARMED_IDLE
    assert bench.glove.positions == pytest.approx((0.0, 1.0))


def test_close_timeout_faults_and_cuts_power() -> None:
    bench = Bench(SimConfig(speed_limit_per_s=0.3, contact_position=None)).armed()
    bench.send(Grasp((0.9, 0.0), (600, 600)))
    start = bench.clock.now_s
    bench.run(2.5, heartbeat_s=0.05)
    assert bench.glove.state == GloveState.FAULT
    assert bench.glove.faults == Fault.CLOSE_TIMEOUT
    assert not bench.glove.motor_powered and bench.glove.currents_ma == (0.0, 0.0)
    (fault,) = [e for e in bench.glove.events() if e.kind == "fault"]
    assert fault.time_s - start == pytest.approx(2.0, abs=0.002)


@pytest.mark.parametrize(
    ("grasp", "reason"),
    [
        (Grasp((0.8, 0.5), (600, 600)), NakReason.BAD_TARGET),  # tendons would fight
        (Grasp((0.8, 0.0), (1300, 600)), NakReason.LIMIT_OUT_OF_RANGE),
        (Grasp((0.8, 0.0, 0.0), (600, 600, 600)), NakReason.BAD_MOTOR_COUNT),
    ],
)
def test_unsafe_grasps_are_refused(grasp: Grasp, reason: NakReason) -> None:
    bench = Bench().armed()
    assert bench.send(grasp) == nak(bench, MsgType.GRASP, reason)
    assert bench.glove.state == GloveState.ARMED_IDLE


def test_stop_is_latched_until_clear_fault_and_rearm() -> None:
    bench = Bench().armed()
    bench.send(Grasp((0.8, 0.0), (600, 600)))
    bench.run(0.3, heartbeat_s=0.05)
    assert bench.send(Stop()) == ack(bench, MsgType.STOP)
    assert bench.glove.state == GloveState.STOPPED and not bench.glove.motor_powered
    assert bench.glove.faults & Fault.STOP_LATCHED
    frozen = bench.glove.positions
    bench.run(0.5, heartbeat_s=0.05)
    assert bench.glove.positions == frozen
    for msg, msg_type in (
        (Grasp((0.8, 0.0), (600, 600)), MsgType.GRASP),
        (Release(), MsgType.RELEASE),
        (Arm(), MsgType.ARM),
    ):
        assert bench.send(msg) == nak(bench, msg_type, NakReason.STOP_LATCHED)
    assert bench.send(Stop()) == ack(bench, MsgType.STOP)  # STOP is never refused
    assert bench.send(ClearFault()) == ack(bench, MsgType.CLEAR_FAULT)
    assert bench.glove.state == GloveState.DISARMED and bench.glove.faults == Fault.NONE
    assert bench.send(Grasp((0.8, 0.0), (600, 600))) == nak(
        bench, MsgType.GRASP, NakReason.NOT_ARMED
    )
    bench.send(Arm())
    assert bench.send(Grasp((0.8, 0.0), (600, 600))) == ack(bench, MsgType.GRASP)


def test_get_status_is_acked_then_answered() -> None:
    bench = Bench().armed()
    bench.collect()
    before = len(bench.received)
    bench.glove.receive(encode(GetStatus(), 77))
    bench.collect()
    reply, status = (f.message for f in bench.received[before:])
    assert reply == Ack(77, MsgType.GET_STATUS)
    assert isinstance(status, Status) and status.last_cmd_seq == 77


# ----------------------------------------------------------------------------- watchdog


def test_watchdog_cuts_power_after_silence() -> None:
    bench = Bench(SimConfig(watchdog_s=0.3)).armed()
    bench.send(Grasp((0.8, 0.0), (600, 600)))
    bench.run(2.0, heartbeat_s=0.1)  # heartbeats keep it alive indefinitely
    assert bench.glove.state == GloveState.HOLDING
    last = bench.glove.last_host_frame_s
    assert last is not None
    bench.run(0.299)
    assert bench.glove.state == GloveState.HOLDING and bench.glove.motor_powered
    bench.run(0.01)
    assert bench.glove.state == GloveState.FAULT and bench.glove.faults == Fault.HOST_LOST
    assert not bench.glove.motor_powered
    (cut,) = [e for e in bench.glove.events() if e.kind == "power_cut"]
    assert 0.3 < cut.time_s - last <= 0.3 + 0.001 + 1e-9
    # Motion is refused until the fault is cleared; clearing needs a re-ARM.
    assert bench.send(Release()) == nak(bench, MsgType.RELEASE, NakReason.FAULT_ACTIVE)
    assert bench.send(ClearFault()) == ack(bench, MsgType.CLEAR_FAULT)
    assert bench.glove.state == GloveState.DISARMED


def test_watchdog_is_fed_by_any_valid_frame_and_not_by_bad_ones() -> None:
    bench = Bench().armed()
    broken = bytearray(encode(Heartbeat(), 1))
    broken[3] ^= 0xFF
    for _ in range(10):  # 1 s of corrupted heartbeats: they prove nothing
        bench.glove.receive(bytes(broken))
        bench.run(0.1)
    assert bench.glove.faults & Fault.HOST_LOST
    bench = Bench().armed()
    for _ in range(10):  # 1 s of refused commands: the host is alive
        bench.send(Grasp((0.8, 0.0), (5000, 600)))
        bench.run(0.1)
    assert bench.glove.state == GloveState.ARMED_IDLE


def test_watchdog_is_inactive_while_disarmed() -> None:
    bench = Bench().booted()
    bench.send(ClearFault())
    bench.run(2.0)
    assert bench.glove.state == GloveState.DISARMED and bench.glove.faults == Fault.NONE


# ----------------------------------------------------------------------------- duplicates, bad frames


def test_retried_frame_is_acked_but_not_executed_again() -> None:
    bench = Bench().armed()
    grasp = encode(Grasp((0.8, 0.0), (600, 600)), 50)
    assert bench.send_raw(grasp) == [Ack(50, MsgType.GRASP)]
    bench.run(1.5, heartbeat_s=0.05)
    assert bench.send(Release()) == ack(bench, MsgType.RELEASE)
    # A late retry of the GRASP (its ACK was lost) must not close the hand again.
    assert bench.send_raw(grasp) == [Ack(50, MsgType.GRASP)]
    assert bench.glove.state == GloveState.OPENING
    executed = [(c.seq, type(c.message)) for c in bench.glove.executed_commands()]
    assert executed.count((50, Grasp)) == 1
    assert [(c.seq, type(c.message)) for c in bench.glove.duplicate_commands()] == [(50, Grasp)]
    # A refused command's retry gets the same refusal.
    refused = encode(Grasp((0.8, 0.5), (600, 600)), 60)
    assert (
        bench.send_raw(refused)
        == bench.send_raw(refused)
        == [Nak(60, MsgType.GRASP, NakReason.BAD_TARGET)]
    )


def test_same_seq_different_content_is_a_new_command() -> None:
    bench = Bench().armed()
    bench.send(Grasp((0.8, 0.0), (600, 600)), seq=9)
    bench.send(Release(), seq=9)
    assert [type(c.message) for c in bench.glove.executed_commands()][-2:] == [Grasp, Release]


def test_host_hello_starts_a_new_session() -> None:
    bench = Bench().armed()
    stop = encode(Stop(), 3)
    bench.send_raw(stop)
    bench.send(ClearFault(), seq=4)
    bench.send(HostHello(), seq=5)
    bench.send_raw(stop)  # after HELLO, seq 3 is a new command: executed
    assert [c.seq for c in bench.glove.executed_commands() if isinstance(c.message, Stop)] == [3, 3]
    assert bench.glove.state == GloveState.STOPPED


def test_malformed_but_authentic_frames_are_nakked() -> None:
    bench = Bench().booted()
    cases = [
        (raw_frame(PROTOCOL_VERSION + 1, MsgType.ARM, 11, b""), NakReason.BAD_VERSION, MsgType.ARM),
        (raw_frame(PROTOCOL_VERSION, 0x42, 12, b""), NakReason.UNKNOWN_TYPE, 0x42),
        (
            raw_frame(PROTOCOL_VERSION, MsgType.ACK, 13, b"\x01\x00\x02"),
            NakReason.UNKNOWN_TYPE,
            MsgType.ACK,
        ),
        (raw_frame(PROTOCOL_VERSION, MsgType.ARM, 14, b"\x00"), NakReason.BAD_LENGTH, MsgType.ARM),
    ]
    for frame, reason, msg_type in cases:
        seq = 11 + cases.index((frame, reason, msg_type))
        assert bench.send_raw(frame) == [Nak(seq, msg_type, reason)]
    assert bench.glove.state == GloveState.DISARMED
    assert bench.glove.executed_commands() == []


def test_corrupted_frame_is_dropped_and_the_next_one_executes() -> None:
    bench = Bench().booted()
    broken = bytearray(encode(Arm(), 20))
    broken[4] ^= 0x10
    replies = bench.send_raw(bytes(broken) + b"\x13\x37garbage" + encode(Arm(), 21))
    assert replies == [Ack(21, MsgType.ARM)]
    assert bench.glove.state == GloveState.ARMED_IDLE
    bench.run(0.05)
    assert bench.statuses()[-1].rx_bad_frames == 2


def test_bad_frame_rate_is_a_live_warning() -> None:
    bench = Bench(SimConfig(bad_frame_rate_limit_per_s=20)).armed()
    for _ in range(25):
        bench.glove.receive(b"\x00\x05\x01\x02\x03\x04\x00")
        bench.run(0.01, heartbeat_s=0.005)
    assert bench.glove.faults & Fault.BAD_FRAME_RATE
    assert bench.glove.state == GloveState.ARMED_IDLE  # a warning, not a reason to drop things
    bench.run(1.1, heartbeat_s=0.05)
    assert not bench.glove.faults & Fault.BAD_FRAME_RATE


def test_overcurrent_trips_and_cannot_be_cleared_while_present() -> None:
    bench = Bench().armed()
    bench.glove.set_external_load_ma(FLEXION, 2000)
    bench.run(0.01, heartbeat_s=0.005)
    assert bench.glove.state == GloveState.FAULT and bench.glove.faults == Fault.OVERCURRENT
    assert not bench.glove.motor_powered
    assert bench.send(ClearFault()) == nak(bench, MsgType.CLEAR_FAULT, NakReason.FAULT_ACTIVE)
    bench.glove.set_external_load_ma(FLEXION, 0)
    assert bench.send(ClearFault()) == ack(bench, MsgType.CLEAR_FAULT)
    assert bench.glove.state == GloveState.DISARMED


def test_a_stop_first_is_no_way_around_a_fault_whose_cause_persists() -> None:
    """STOP in FAULT goes to STOPPED with the fault still latched; CLEAR_FAULT there is
    refused while the overcurrent lasts, as in FAULT (protocol §6)."""
    bench = Bench().armed()
    bench.glove.set_external_load_ma(FLEXION, 2000)
    bench.run(0.01, heartbeat_s=0.005)
    assert bench.send(Stop()) == ack(bench, MsgType.STOP)
    assert bench.glove.state == GloveState.STOPPED and bench.glove.faults & Fault.OVERCURRENT
    assert bench.send(ClearFault()) == nak(bench, MsgType.CLEAR_FAULT, NakReason.FAULT_ACTIVE)
    bench.glove.set_external_load_ma(FLEXION, 0)
    assert bench.send(ClearFault()) == ack(bench, MsgType.CLEAR_FAULT)
    assert bench.glove.state == GloveState.DISARMED


def test_contact_position_for_width() -> None:
    assert contact_position_for_width(0.06, max_aperture_m=0.12) == pytest.approx(0.5)
    assert contact_position_for_width(0.2) == 0.0
    with pytest.raises(ValueError):
        contact_position_for_width(-1.0)


# ----------------------------------------------------------------------------- pty + CLI


def read_frames(fd: int, timeout_s: float) -> list[Frame]:
    decoder = FrameDecoder()
    frames: list[Frame] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        readable, _, _ = select.select([fd], [], [], 0.01)
        if readable:
            frames += [i for i in decoder.feed(os.read(fd, 4096)) if isinstance(i, Frame)]
    return frames


def open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    return fd


def test_pty_simulator_serves_and_replugs(tmp_path: Path) -> None:
    link = tmp_path / "glove"
    with PtySimulator(link_path=link) as sim:
        first = sim.device_path
        assert os.path.realpath(link) == first and sim.path == str(link)
        fd = open_raw(sim.path)
        try:
            os.write(fd, encode(HostHello(), 1))
            frames = read_frames(fd, 0.2)
        finally:
            os.close(fd)
        assert any(isinstance(f.message, GloveHello) for f in frames)
        assert sum(isinstance(f.message, Status) for f in frames) >= 5
        sim.unplug()
        with pytest.raises(Exception):  # noqa: B017 - ENOENT or EIO, both mean "gone"
            fd = open_raw(first)
            try:
                os.write(fd, b"\x00")
                os.read(fd, 1)
            finally:
                os.close(fd)
        sim.replug()
        assert os.path.realpath(link) == sim.device_path
        fd = open_raw(sim.path)
        try:
            assert any(isinstance(f.message, Status) for f in read_frames(fd, 0.1))
        finally:
            os.close(fd)
    assert not link.is_symlink()


def test_pty_simulator_corrupts_when_asked() -> None:
    with PtySimulator(corrupt_probability=0.2, seed=3) as sim:
        fd = open_raw(sim.path)
        try:
            time.sleep(0.05)
            decoder = FrameDecoder()
            items = decoder.feed(os.read(fd, 65536))
        finally:
            os.close(fd)
        assert sim.bytes_corrupted > 0
        assert any(isinstance(i, DecodeError) for i in items)


def test_sim_pty_context_manager_yields_a_path() -> None:
    with sim_pty() as path:
        assert os.path.exists(path)


def test_cli_registers_glove_sim(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        [
            "glove-sim",
            "--watchdog-ms",
            "250",
            "--corrupt",
            "0.01",
            "--seed",
            "4",
            "--duration-s",
            "0.15",
            "--link",
            str(tmp_path / "g"),
        ]
    )
    assert args.watchdog_ms == 250 and args.corrupt == 0.01 and args.seed == 4
    assert args.func(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("glove-sim listening on /dev/")
    assert any("BOOT -> DISARMED" in line for line in out)
    with pytest.raises(SystemExit):
        parser.parse_args(["glove-sim", "--corrupt", "2"])


@pytest.mark.parametrize(
    "bad",
    [
        ["--status-hz", "0"],  # was "bad configuration: float division by zero"
        ["--duration-s", "nan"],  # exited at once with 0
        ["--duration-s", "-1"],
        ["--boot-ms", "-5"],  # booted "at -0.005 s"
    ],
)
def test_cli_rejects_meaningless_numbers(bad: list[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["glove-sim", *bad])
    assert exit_info.value.code == 2


def test_cli_main_rejects_bad_config(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["glove-sim", "--watchdog-ms", "0", "--duration-s", "0"]) == 2
    assert "bad configuration" in capsys.readouterr().err


def test_a_link_path_that_is_a_regular_file_is_refused_and_kept(tmp_path) -> None:
    precious = tmp_path / "notes.txt"
    precious.write_text("user data\n")
    with pytest.raises(GloveError, match="not a symlink"):
        PtySimulator(link_path=precious).start()
    assert precious.read_text() == "user data\n"


def test_a_failed_start_leaves_no_descriptor_open(tmp_path) -> None:
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(5):
        with pytest.raises(OSError):
            PtySimulator(link_path=tmp_path / "missing-dir" / "glove").start()
    assert len(os.listdir("/proc/self/fd")) == before
