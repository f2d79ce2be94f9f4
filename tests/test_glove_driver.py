"""Host driver against the simulated glove over a real pty: handshake, commands, STOP latch,
watchdog, unplug/reconnect, and exactly-once execution over a corrupting link.

Every wait here is bounded (driver timeouts, wait_for_* with timeouts, joins with timeouts):
a regression fails, it does not hang.
"""

from __future__ import annotations

import os
import random
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from pointgrasp.glove.driver import (
    EventKind,
    Glove,
    GloveConfigError,
    GloveDisconnectedError,
    GloveError,
    GloveEvent,
    GloveNakError,
    GloveTimeoutError,
)
from pointgrasp.glove.protocol import (
    HOST_MESSAGE_TYPES,
    Arm,
    ClearFault,
    Fault,
    Frame,
    FrameDecoder,
    GetStatus,
    GloveState,
    Grasp,
    HostHello,
    NakReason,
    Release,
    Stop,
    encode,
)
from pointgrasp.glove.sim import PtySimulator, SimConfig

GRASP_TARGETS = (0.8, 0.0)
GRASP_LIMITS_MA = (600, 600)


@pytest.fixture
def sim(tmp_path: Path) -> Iterator[PtySimulator]:
    with PtySimulator(link_path=tmp_path / "glove") as simulator:
        yield simulator


def connect(sim: PtySimulator, **kwargs: object) -> Glove:
    kwargs.setdefault("hello_timeout_s", 2.0)
    return Glove(sim.path, **kwargs)  # type: ignore[arg-type]


def kinds(glove: Glove) -> list[EventKind]:
    return [e.kind for e in glove.events]


def wait_until(predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.005)
    return bool(predicate())  # type: ignore[operator]


def executed(sim: PtySimulator, *types: type) -> list[tuple[int, object]]:
    return [
        (c.seq, c.message)
        for c in sim.glove.executed_commands()
        if not types or isinstance(c.message, types)
    ]


# ----------------------------------------------------------------------------- handshake


def test_handshake(sim: PtySimulator) -> None:
    with connect(sim) as glove:
        assert glove.hello.motor_count == 2
        assert glove.hello.watchdog_ms == 300
        assert glove.connected
        sample = glove.wait_for_state(GloveState.DISARMED, 1.0)
        assert sample.received_s <= time.monotonic()
        assert EventKind.CONNECTED in kinds(glove)
        # The STATUS stream keeps coming at ~50 Hz.
        first = glove.status
        assert first is not None
        time.sleep(0.2)
        later = glove.status
        assert later is not None and 5 <= later.seq - first.seq <= 15
    assert not glove.connected


def test_handshake_waits_for_a_booting_glove(tmp_path: Path) -> None:
    # The board is still booting when the port opens: the driver must wait for its HELLO,
    # not give up and not assume a fixed delay.
    with PtySimulator(config=SimConfig(boot_time_s=0.6)) as sim:
        start = time.monotonic()
        with connect(sim) as glove:
            elapsed = time.monotonic() - start
            assert elapsed >= 0.5
            assert glove.get_status().status.state == GloveState.DISARMED
        # HELLOs sent while booting went unanswered; the connection came only after boot.
        (booted,) = [e for e in sim.glove.events() if e.detail == "BOOT -> DISARMED"]
        connected = [e for e in glove.events if e.kind == EventKind.CONNECTED]
        assert booted.time_s <= connected[0].time_s


def test_handshake_times_out_on_a_silent_port() -> None:
    master, slave = os.openpty()
    tty.setraw(master)
    try:
        start = time.monotonic()
        with pytest.raises(GloveTimeoutError, match="no HELLO"):
            Glove(os.ttyname(slave), hello_timeout_s=0.3)
        assert 0.3 <= time.monotonic() - start < 1.0
    finally:
        os.close(master)
        os.close(slave)


def test_unopenable_port_is_reported() -> None:
    with pytest.raises(GloveDisconnectedError, match="cannot open"):
        Glove("/dev/does-not-exist-glove", hello_timeout_s=0.2)


def test_heartbeat_too_slow_for_the_watchdog_is_refused(sim: PtySimulator) -> None:
    with pytest.raises(GloveConfigError, match="watchdog"):
        connect(sim, heartbeat_period_s=0.2)  # watchdog is 300 ms: needs <= 150 ms


# ----------------------------------------------------------------------------- commands


def test_arm_grasp_release(sim: PtySimulator) -> None:
    with connect(sim) as glove:
        with pytest.raises(GloveNakError) as refused:
            glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        assert refused.value.reason == NakReason.NOT_ARMED
        glove.arm()
        record = glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        assert record.outcome == "ack" and record.attempts == 1
        holding = glove.wait_for_state(GloveState.HOLDING, 3.0).status
        # Stalled on the object at the current limit (contact at 0.6 by default).
        assert 0.6 < holding.positions[0] < 0.7
        assert holding.currents_ma[0] == pytest.approx(600, abs=5)
        glove.release()
        opened = glove.wait_for_state(GloveState.ARMED_IDLE, 3.0).status
        assert opened.positions == pytest.approx((0.0, 1.0), abs=1e-3)
        assert glove.get_status().status.last_cmd_seq == glove.command_log[-1].seq
        with pytest.raises(ValueError, match="2 motors"):
            glove.grasp((0.5,), (100,))
        with pytest.raises(GloveNakError) as too_strong:
            glove.grasp((0.5, 0.0), (5000, 100))
        assert too_strong.value.reason == NakReason.LIMIT_OUT_OF_RANGE
    commands = executed(sim, Arm, Grasp, Release, Stop)
    assert [type(m) for _, m in commands] == [Grasp, Arm, Grasp, Release, Grasp, Stop]
    assert commands[2][1] == Grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
    # Latency bookkeeping: written almost at once, answered within the ACK timeout.
    for record in glove.command_log:
        assert record.write_latency_s is not None and 0 <= record.write_latency_s < 0.05
        assert record.round_trip_s < 0.05


def test_stop_is_latched_until_clear_fault(sim: PtySimulator) -> None:
    with connect(sim) as glove:
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.wait_for_state(GloveState.CLOSING, 1.0)
        glove.stop()
        stopped = glove.wait_for_state(GloveState.STOPPED, 1.0).status
        assert stopped.faults & Fault.STOP_LATCHED and stopped.currents_ma == (0, 0)
        assert not sim.glove.motor_powered
        for command in (
            lambda: glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA),
            glove.arm,
            glove.release,
        ):
            with pytest.raises(GloveNakError) as refused:
                command()
            assert refused.value.reason == NakReason.STOP_LATCHED
        glove.clear_fault()
        glove.wait_for_state(GloveState.DISARMED, 1.0)
        with pytest.raises(GloveNakError, match="NOT_ARMED"):
            glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.wait_for_state(GloveState.HOLDING, 3.0)


def test_stop_does_not_wait_behind_a_retrying_command(sim: PtySimulator) -> None:
    # A command waiting for its ACK can hold the command lock for (retries + 1) * ack_timeout;
    # a STOP from another thread must not queue behind it, i.e. must not need that lock.
    with connect(sim, ack_timeout_s=0.05) as glove:
        glove.arm()
        with glove._cmd_lock:  # another command in flight
            start = time.monotonic()
            glove.stop()
            assert time.monotonic() - start < 0.05
        assert glove.wait_for_state(GloveState.STOPPED, 1.0)


def test_commands_from_many_threads(sim: PtySimulator) -> None:
    errors: list[BaseException] = []

    with connect(sim) as glove:
        glove.arm()

        def worker() -> None:
            try:
                for _ in range(10):
                    glove.get_status()
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=worker) for _ in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(10.0)
        assert not any(t.is_alive() for t in threads)
    assert errors == []
    seqs = [seq for seq, _ in executed(sim, GetStatus)]
    assert len(seqs) == 40 and len(set(seqs)) == 40


def test_event_callback_cannot_issue_commands(sim: PtySimulator) -> None:
    seen: list[BaseException] = []

    def on_event(event: GloveEvent) -> None:
        if event.kind == EventKind.STATE_CHANGED and not seen:
            try:
                glove.stop()
            except GloveError as exc:
                seen.append(exc)

    glove = connect(sim, on_event=on_event)
    with glove:
        glove.arm()
        assert wait_until(lambda: seen, 1.0)
    assert "reader thread" in str(seen[0])


# ----------------------------------------------------------------------------- context manager


def test_exit_by_exception_sends_stop_and_closes(sim: PtySimulator) -> None:
    with pytest.raises(RuntimeError, match="application bug"):
        with connect(sim) as glove:
            glove.arm()
            glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
            raise RuntimeError("application bug")
    assert sim.glove.state == GloveState.STOPPED and not sim.glove.motor_powered
    assert isinstance(sim.glove.executed_commands()[-1].message, Stop)
    assert not any(
        t.name.startswith("glove-") and t.is_alive()
        for t in threading.enumerate()
        if t.name != "glove-sim"
    )
    with pytest.raises(GloveDisconnectedError):
        glove.arm()


def test_exit_while_unplugged_reports_and_never_masks(sim: PtySimulator) -> None:
    with pytest.raises(KeyError):
        with connect(sim, reconnect=False) as glove:
            glove.arm()
            sim.unplug()
            assert wait_until(lambda: not glove.connected, 1.0)
            raise KeyError("original")
    assert EventKind.STOP_FAILED in kinds(glove)


# ----------------------------------------------------------------------------- watchdog


def test_heartbeat_loss_cuts_power_within_watchdog(sim: PtySimulator) -> None:
    watchdog_s = sim.glove.config.watchdog_s
    with connect(sim) as glove:
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.wait_for_state(GloveState.HOLDING, 3.0)
        time.sleep(3 * watchdog_s)  # heartbeats alone keep it holding
        assert sim.glove.state == GloveState.HOLDING
        glove.set_heartbeat_enabled(False)
        faulted = glove.wait_for_state(GloveState.FAULT, watchdog_s + 1.0).status
        assert faulted.faults & Fault.HOST_LOST and faulted.currents_ma == (0, 0)
        last_frame_s = sim.glove.last_host_frame_s
        assert last_frame_s is not None
        (cut,) = [e for e in sim.glove.events() if e.kind == "power_cut"]
        assert "HOST_LOST" in cut.detail
        # Measured with the simulator's own clock: not early, and within watchdog + 50 ms.
        assert watchdog_s < cut.time_s - last_frame_s <= watchdog_s + 0.05
        assert wait_until(lambda: EventKind.FAULT_RAISED in kinds(glove), 1.0)
        raised = [e for e in glove.events if e.kind == EventKind.FAULT_RAISED]
        assert raised[0].faults == Fault.HOST_LOST
        glove.set_heartbeat_enabled(True)
        glove.clear_fault()
        glove.wait_for_state(GloveState.DISARMED, 1.0)


def test_hung_application_lets_the_watchdog_fire(sim: PtySimulator) -> None:
    with connect(sim, liveness_timeout_s=0.2) as glove:
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        for _ in range(20):  # a live control loop: 0.6 s, no fault
            glove.keepalive()
            time.sleep(0.03)
        assert sim.glove.state in (GloveState.CLOSING, GloveState.HOLDING)
        # The loop hangs: no keepalive, no command. The heartbeat thread alone must not keep
        # the hand closed.
        assert wait_until(lambda: sim.glove.state == GloveState.FAULT, 0.2 + 0.3 + 0.5)
        assert sim.glove.faults & Fault.HOST_LOST


def test_glove_that_cannot_be_heard_is_not_kept_alive(sim: PtySimulator) -> None:
    with connect(sim) as glove:
        glove.arm()
        sim.set_tx_muted(True)  # one-way link: the glove hears us, we do not hear it
        assert wait_until(lambda: EventKind.STATUS_STALE in kinds(glove), 1.0)
        # After HEARTBEAT_REQUIRES_RX_S without a glove frame the driver stops vouching.
        assert wait_until(lambda: sim.glove.state == GloveState.FAULT, 1.0 + 0.3 + 0.5)
        assert sim.glove.faults & Fault.HOST_LOST
        sim.set_tx_muted(False)


def test_status_stale_is_reported_on_the_reader_thread_and_never_delays_heartbeats(
    sim: PtySimulator,
) -> None:
    """A slow event callback (a log sink, a UI) reacting to STATUS_STALE: run on the
    heartbeat thread it held heartbeats back, and the glove faulted HOST_LOST although
    host and link were alive."""
    threads: list[str] = []

    def on_event(event: GloveEvent) -> None:
        if event.kind is EventKind.STATUS_STALE:
            threads.append(threading.current_thread().name)
            time.sleep(0.3)  # longer than the watchdog

    with connect(sim, on_event=on_event) as glove:
        glove.arm()
        time.sleep(0.1)
        sim.set_tx_muted(True)  # 0.35 s without a glove frame: stale, not lost
        time.sleep(0.35)
        sim.set_tx_muted(False)
        time.sleep(0.5)
        assert threads == ["glove-reader"]
        assert sim.glove.state == GloveState.ARMED_IDLE and not sim.glove.faults


# ----------------------------------------------------------------------------- unplug


def test_port_vanishes_then_driver_reconnects_without_rearming(sim: PtySimulator) -> None:
    with connect(sim, reconnect_period_s=0.05) as glove:
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.wait_for_state(GloveState.HOLDING, 3.0)
        sim.unplug()
        assert wait_until(lambda: EventKind.DISCONNECTED in kinds(glove), 1.0)
        assert not glove.connected
        with pytest.raises(GloveDisconnectedError):
            glove.get_status()
        time.sleep(0.5)  # longer than the watchdog: the glove must have cut power by itself
        assert sim.glove.state == GloveState.FAULT and not sim.glove.motor_powered
        commands_before = len(executed(sim, Arm, Grasp, Release, Stop, ClearFault, GetStatus))
        sim.replug()
        assert wait_until(lambda: EventKind.RECONNECTED in kinds(glove), 2.0)
        assert glove.connected
        status = glove.wait_for_state(GloveState.FAULT, 1.0).status
        assert status.faults & Fault.HOST_LOST
        assert wait_until(lambda: EventKind.FAULT_RAISED in kinds(glove), 1.0)
        time.sleep(0.2)
        # The driver re-handshook (HELLO) but re-armed nothing and re-sent no grasp.
        after = executed(sim, Arm, Grasp, Release, Stop, ClearFault, GetStatus)
        assert len(after) == commands_before
        assert glove.stats.reconnects == 1
        # The application decides: clear, arm, grasp again.
        glove.clear_fault()
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.wait_for_state(GloveState.HOLDING, 3.0)
    order = [k for k in kinds(glove) if k in (EventKind.DISCONNECTED, EventKind.RECONNECTED)]
    assert order == [EventKind.DISCONNECTED, EventKind.RECONNECTED]


def test_reconnect_hellos_do_not_keep_an_unheard_glove_armed(sim: PtySimulator) -> None:
    """The port drops and comes back with the glove's transmit line dead: the driver
    keeps saying HELLO and hears nothing. The glove counts a HELLO as a sign of life,
    so HELLOs closer than its watchdog would keep it holding forever; they must not."""
    with connect(sim, reconnect_period_s=0.05) as glove:
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.wait_for_state(GloveState.HOLDING, 3.0)
        sim.set_tx_muted(True)
        sim.unplug()
        time.sleep(0.05)
        sim.replug()
        assert wait_until(lambda: sim.glove.state == GloveState.FAULT, 3.0)
        assert sim.glove.faults & Fault.HOST_LOST and not sim.glove.motor_powered
        sim.set_tx_muted(False)
        assert wait_until(lambda: EventKind.RECONNECTED in kinds(glove), 3.0)


def test_two_drops_in_quick_succession_keep_a_glove_that_is_heard_holding(
    sim: PtySimulator,
) -> None:
    """The wide HELLO spacing is for a glove that cannot be heard: after a reconnect
    whose glove talks, a second drop a moment later must reconnect at once, before the
    glove's watchdog runs out and drops the held object."""
    with connect(sim, reconnect_period_s=0.05) as glove:
        glove.arm()
        glove.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        glove.wait_for_state(GloveState.HOLDING, 3.0)
        for k in (1, 2):
            sim.unplug()
            sim.replug()
            assert wait_until(lambda k=k: glove.stats.reconnects == k, 3.0)
            time.sleep(0.1)
        time.sleep(0.2)
        assert sim.glove.state == GloveState.HOLDING and not sim.glove.faults


def test_a_port_error_outside_oserror_during_reconnect_is_a_failed_attempt(
    sim: PtySimulator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """pyserial's POSIX port raises termios.error (neither OSError nor SerialException)
    from reset_input_buffer() on a port that hung up right after opening: one failed
    attempt, not a dead reader thread that never reconnects."""
    import termios

    import pointgrasp.glove.driver as driver

    real_open, opened = driver.serial.serial_for_url, []

    def flaky_open(*args: object, **kwargs: object) -> object:
        port = real_open(*args, **kwargs)
        opened.append(port)
        if len(opened) == 2:  # the first reconnect: the plug bounces

            def hung_up() -> None:
                raise termios.error(5, "Input/output error")

            port.reset_input_buffer = hung_up
        return port

    monkeypatch.setattr(driver.serial, "serial_for_url", flaky_open)
    with connect(sim, reconnect_period_s=0.05) as glove:
        sim.unplug()
        sim.replug()
        assert wait_until(lambda: EventKind.RECONNECTED in kinds(glove), 3.0)
        assert glove.connected and glove.stats.reconnects == 1
        failures = [e.message for e in glove.events if e.kind == EventKind.RECONNECT_FAILED]
        assert any("Input/output error" in m for m in failures), failures
        glove.arm()


def test_a_new_session_whose_hello_is_lost_is_not_answered_from_the_old_history(
    tmp_path: Path,
) -> None:
    """A process crashes; the next one's HELLO is lost, so the glove's duplicate history
    of the old session stays. Had both numbered their commands from 1, the new
    session's RELEASE (the same seq and bytes as the old one's) would be ACKed from that
    history and never executed: the hand would stay closed."""
    with PtySimulator(link_path=tmp_path / "glove") as sim:
        first = connect(sim)
        first.arm()
        first.release()
        first.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        first.release()
        first.close(send_stop=False)  # the crash: no STOP
        # The new session's first HELLO is lost on the wire; the glove's own link-up
        # HELLO (protocol §4) completes the handshake, and its history is never cleared.
        glove, real_receive, dropped = sim.glove, sim.glove.receive, []

        def receive(data: bytes) -> None:
            frames = FrameDecoder(accept=HOST_MESSAGE_TYPES).feed(data)
            if not dropped and any(
                isinstance(f, Frame) and isinstance(f.message, HostHello) for f in frames
            ):
                dropped.append(data)
                glove.link_up()
                return
            real_receive(data)

        glove.receive = receive  # type: ignore[method-assign]
        second = connect(sim)
        second.clear_fault()
        second.arm()
        second.grasp(GRASP_TARGETS, GRASP_LIMITS_MA)
        second.wait_for_state(GloveState.HOLDING, 3.0)
        second.release()
        assert wait_until(lambda: sim.glove.state != GloveState.HOLDING, 2.0)
        assert dropped and sim.glove.duplicate_commands() == []
        second.close()
    # Sessions start at random command numbers: the two overlap with odds of 1e-4.
    seqs = [c.seq for c in sim.glove.executed_commands()]
    assert len(set(seqs)) == len(seqs)


def test_a_failing_reconnect_is_reported_once_per_kind_and_outage(sim: PtySimulator) -> None:
    # Unplugged: every reopen fails. Replugged but mute (a device that never says
    # HELLO): every handshake fails. Each is news once per outage, not every 50 ms.
    with connect(sim, reconnect_period_s=0.05, hello_timeout_s=0.3) as glove:
        for outage in range(2):
            sim.unplug()
            assert wait_until(lambda: not glove.connected, 1.0)
            time.sleep(0.5)  # about ten failed reopens
            sim.set_tx_muted(True)
            sim.replug()
            time.sleep(1.5)  # about four failed handshakes
            failures = [
                e.message for e in glove.pop_events() if e.kind is EventKind.RECONNECT_FAILED
            ]
            assert len(failures) == 2, failures
            assert "handshake failed" not in failures[0]
            assert "handshake failed" in failures[1]
            sim.set_tx_muted(False)
            assert wait_until(lambda: glove.connected, 2.0), f"outage {outage}"


def test_a_reconnect_that_keeps_failing_is_reminded_of_now_and_then(
    sim: PtySimulator, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pointgrasp.glove.driver as driver

    monkeypatch.setattr(driver, "RECONNECT_REMINDER_S", 0.4)
    with connect(sim, reconnect_period_s=0.05) as glove:
        sim.unplug()
        assert wait_until(lambda: not glove.connected, 1.0)
        time.sleep(1.0)  # about 20 failed reopens, 2-3 reminder periods
        failures = [e for e in glove.pop_events() if e.kind is EventKind.RECONNECT_FAILED]
        assert 2 <= len(failures) <= 4, [e.message for e in failures]
        sim.replug()
        assert wait_until(lambda: glove.connected, 2.0)


def test_glove_that_reboots_on_replug_is_reported(tmp_path: Path) -> None:
    config = SimConfig(reboot_on_replug=True)
    with PtySimulator(config=config, link_path=tmp_path / "glove") as sim:
        with connect(sim, reconnect_period_s=0.05) as glove:
            glove.arm()
            glove.wait_for_state(GloveState.ARMED_IDLE, 1.0)
            time.sleep(0.3)  # let uptime grow past the reboot's boot time
            sim.unplug()
            assert wait_until(lambda: not glove.connected, 1.0)
            sim.replug()  # the board resets: BOOT, then HELLO, DISARMED
            assert wait_until(lambda: EventKind.GLOVE_REBOOTED in kinds(glove), 2.0)
            assert EventKind.RECONNECTED in kinds(glove)
            assert glove.wait_for_state(GloveState.DISARMED, 1.0)
            with pytest.raises(GloveNakError, match="NOT_ARMED"):
                glove.release()


def test_command_in_flight_when_the_port_vanishes(sim: PtySimulator) -> None:
    # A long ACK wait (1 s x 3 tries), so the command is surely in flight when the port
    # goes: the glove hears it but its replies are muted. The reader's drop of the link
    # must fail it at once, not after the ACK timeouts.
    with connect(sim, reconnect_period_s=0.05, ack_timeout_s=1.0, retries=2) as glove:
        glove.arm()
        sim.set_tx_muted(True)
        outcome: list[BaseException] = []

        def command() -> None:
            try:
                glove.release()
            except BaseException as e:  # handed to the test thread
                outcome.append(e)

        worker = threading.Thread(target=command)
        worker.start()
        time.sleep(0.2)  # written, waiting for its first ACK (1 s)
        assert worker.is_alive() and not outcome
        unplugged = time.monotonic()
        sim.unplug()
        worker.join(timeout=5.0)
        assert not worker.is_alive()
        assert len(outcome) == 1 and isinstance(outcome[0], GloveDisconnectedError), outcome
        # The ACK timeouts would take until 3 s after the write.
        assert time.monotonic() - unplugged < 0.7, "failed by the ACK timeouts, not the drop"
        assert glove.command_log[-1].outcome == "disconnected"
        sim.set_tx_muted(False)


# ----------------------------------------------------------------------------- corruption


def test_corrupted_link_executes_every_command_exactly_once(tmp_path: Path) -> None:
    rng = random.Random(7)
    with PtySimulator(link_path=tmp_path / "glove", corrupt_probability=0.01, seed=11) as sim:
        # Heartbeat well inside the watchdog so that losing a few to corruption is harmless.
        with connect(sim, heartbeat_period_s=0.05, retries=10, hello_timeout_s=3.0) as glove:
            glove.arm()
            sent: dict[int, object] = {glove.command_log[-1].seq: Arm()}
            for i in range(80):
                if i % 3 == 0:
                    grasp = Grasp((rng.uniform(0.3, 0.9), 0.0), (rng.randrange(100, 1200), 400))
                    record = glove.grasp(grasp.targets, grasp.current_limits_ma)
                    sent[record.seq] = grasp
                elif i % 3 == 1:
                    record = glove.release()
                    sent[record.seq] = Release()
                else:
                    glove.get_status()
                    record = glove.command_log[-1]
                    sent[record.seq] = GetStatus()
                assert record.outcome == "ack"
            stats = glove.stats
    commands = executed(sim, Arm, Grasp, Release, GetStatus)
    seqs = [seq for seq, _ in commands]
    # No command executed twice, none lost, none altered.
    assert len(seqs) == len(set(seqs))
    assert dict(commands) == sent
    # The test exercised what it claims: bytes were damaged and retries happened.
    assert sim.bytes_corrupted > 20
    assert stats.bad_frames > 0
    assert stats.retries > 0
    assert not sim.glove.faults & Fault.HOST_LOST


def test_duplicate_reply_is_counted_not_misattributed(sim: PtySimulator) -> None:
    with connect(sim) as glove:
        # Replay a command frame the glove already executed: it re-ACKs, and the driver must
        # treat that ACK as late (no pending command with that seq), not as some other reply.
        glove.arm()
        seq = glove.command_log[-1].seq
        glove._send_frame(encode(Arm(), seq))
        assert wait_until(lambda: glove.stats.late_replies >= 1, 1.0)
        assert [c.seq for c in sim.glove.duplicate_commands()] == [seq]
