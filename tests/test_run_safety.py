"""The live loop's safety rules (``pointgrasp.run``), with a stand-in pipeline that
reports one object in reach every frame and a real driver on the simulated glove:
a GRASP that does not reach the glove does not leave the detector holding; a RELEASE
that fails is sent again; a link that drops for longer than the watchdog is re-armed
after the reconnect; a glove the loop cannot drive is refused before it is armed; the
CLI checks its dwell and reach before it touches the glove."""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
import pytest

import pointgrasp.run as run
from detections import cylinder_detection
from pointgrasp.cli import main
from pointgrasp.glove.driver import Glove, GloveTimeoutError
from pointgrasp.glove.protocol import GloveError, GloveHello
from pointgrasp.glove.sim import PtySimulator
from pointgrasp.intent import IntentConfig, IntentDetector, IntentState
from pointgrasp.results import FrameResult

TABLE = np.array([0.0, -1.0, 0.0, 0.10])  # 10 cm below the camera, normal toward it


class OneObjectPipeline:
    def __init__(self) -> None:
        self.n = 0

    def process(self, *args: Any, **kwargs: Any) -> FrameResult:
        self.n += 1
        return FrameResult(
            f"{self.n:06d}", TABLE.copy(), [cylinder_detection((0.0, 0.0, 0.25), 0.05)], {}
        )


def _frame(k: int, timestamp_s: float) -> SimpleNamespace:
    """What a source yields, with nothing the stand-in pipeline reads."""
    return SimpleNamespace(
        timestamp_s=timestamp_s,
        depth=None,
        intrinsics=None,
        color=None,
        stem=f"{k:06d}",
        depth_scale=1000.0,
        gravity=None,
    )


def frames(seconds: float, fps: float = 30.0, *, paced: bool = False) -> Iterator[Any]:
    """Frames stamped 1/fps apart (``paced``: in real time, for the watchdog)."""
    start = time.monotonic()
    for k in range(int(seconds * fps)):
        if paced:
            time.sleep(max(0.0, start + k / fps - time.monotonic()))
        else:
            time.sleep(0.002)  # let the driver's threads run
        yield _frame(k, time.monotonic() if paced else k / fps)


def _loop(glove: Any, seconds: float, *, paced: bool = False) -> tuple[Any, IntentDetector]:
    intent = IntentDetector()
    stats = run.run_loop(
        frames(seconds, paced=paced), glove, pipeline=OneObjectPipeline(), intent=intent
    )
    return stats, intent


def _of(stats: Any, kind: str) -> list[dict[str, Any]]:
    return [e for e in stats.events if e["event"] == kind]


@pytest.fixture
def armed_glove() -> Iterator[tuple[PtySimulator, Glove]]:
    with PtySimulator() as sim, Glove(sim.path) as glove:
        glove.arm()
        glove.wait_for_status(lambda s: s.state.name == "ARMED_IDLE", 1.0)
        yield sim, glove


def test_a_grasp_that_times_out_is_tried_again_after_a_fresh_dwell(armed_glove) -> None:
    _, glove = armed_glove
    real, calls = glove.grasp, []

    def fails_once(*args: Any) -> Any:
        calls.append(time.monotonic())
        if len(calls) == 1:
            raise GloveTimeoutError("test: no reply to GRASP")
        return real(*args)

    glove.grasp = fails_once  # type: ignore[method-assign]
    stats, intent = _loop(glove, 9.0)
    grasps = _of(stats, "grasp")
    assert [g["sent"] for g in grasps] == [False, True], grasps
    # The detector left HOLDING at once, and the retry waited a whole new dwell.
    lost = [e for e in _of(stats, "target_lost") if e.get("reason") == "not_sent"]
    assert lost and lost[0]["t"] == grasps[0]["t"]
    assert grasps[1]["t"] - grasps[0]["t"] >= IntentConfig().dwell_s
    assert intent.state is IntentState.HOLDING
    assert stats.grasps == 1


def test_a_grasp_to_a_glove_that_is_not_armed_is_not_sent_and_not_held(armed_glove) -> None:
    _, glove = armed_glove
    glove.stop()
    glove.wait_for_status(lambda s: s.state.name == "STOPPED", 1.0)
    stats, intent = _loop(glove, 5.0)
    grasps = _of(stats, "grasp")
    assert grasps and not any(g["sent"] for g in grasps)
    assert all("not armed" in g["error"] for g in grasps)
    assert intent.state is not IntentState.HOLDING
    assert stats.grasps == 0


def test_a_release_that_fails_is_sent_again_until_it_is_delivered(armed_glove) -> None:
    sim, glove = armed_glove
    real, calls = glove.release, []

    def fails_twice() -> Any:
        calls.append(1)
        if len(calls) <= 2:
            raise GloveTimeoutError("test: no reply to RELEASE")
        return real()

    glove.release = fails_twice  # type: ignore[method-assign]
    keys = iter([None] * 150 + ["r"])

    class Keys:
        def poll(self) -> str | None:
            return next(keys, None)

        def close(self) -> None:
            pass

    original = run._Keys
    run._Keys = Keys  # type: ignore[misc]
    try:
        stats, _ = _loop(glove, 7.0)
    finally:
        run._Keys = original  # type: ignore[misc]
    releases = _of(stats, "release")
    assert [r["sent"] for r in releases] == [False, True], releases
    assert releases[1]["reason"] == "retry"
    assert len(calls) == 3
    glove.wait_for_status(lambda s: s.state.name in ("OPENING", "ARMED_IDLE"), 2.0)
    assert sim.glove.state.name in ("OPENING", "ARMED_IDLE")


def test_a_link_down_longer_than_the_watchdog_is_rearmed_and_the_grasp_goes_through() -> None:
    link = os.path.join(tempfile.mkdtemp(), "glove")
    with PtySimulator(link_path=link) as sim, Glove(sim.path, reconnect_period_s=0.05) as glove:
        glove.arm()

        def glitch() -> None:
            time.sleep(1.0)
            sim.unplug()
            time.sleep(0.5)  # > the 300 ms watchdog: the glove latches HOST_LOST
            sim.replug()

        threading.Thread(target=glitch, daemon=True).start()
        stats, intent = _loop(glove, 8.0, paced=True)
    kinds = [e.get("kind") for e in stats.events]
    assert "disconnected" in kinds and "reconnected" in kinds and "rearmed" in kinds, kinds
    sent = [g for g in _of(stats, "grasp") if g["sent"]]
    assert len(sent) == 1
    assert intent.state is IntentState.HOLDING


def test_a_glove_that_reboots_while_holding_ends_the_hold_and_is_rearmed(armed_glove) -> None:
    sim, glove = armed_glove
    intent = IntentDetector()

    def reboot_at_5_s(frame: Any, result: Any, events: Any) -> None:
        if frame.stem == "000150":
            assert intent.state is IntentState.HOLDING
            sim.glove.power_on()  # a brown-out: motors off, DISARMED after BOOT

    stats = run.run_loop(
        frames(10.0, paced=True),
        glove,
        pipeline=OneObjectPipeline(),
        intent=intent,
        on_result=reboot_at_5_s,
    )
    lost = [e for e in _of(stats, "target_lost") if e.get("reason") == "glove_fault"]
    assert len(lost) == 1, [e["event"] for e in stats.events]
    assert "glove_rebooted" in [e.get("kind") for e in stats.events]
    assert "rearmed" in [e.get("kind") for e in stats.events]
    sent = [g for g in _of(stats, "grasp") if g["sent"]]
    assert len(sent) == 2 and sent[1]["t"] - lost[0]["t"] >= IntentConfig().dwell_s


def test_a_hung_loop_lets_the_watchdog_cut_the_motors() -> None:
    with PtySimulator() as sim, Glove(sim.path, liveness_timeout_s=run.LOOP_LIVENESS_S) as glove:
        glove.arm()
        glove.keepalive()
        time.sleep(run.LOOP_LIVENESS_S + 1.0)  # the loop "hangs"
        assert sim.glove.state.name == "FAULT"
        assert not sim.glove.motor_powered


@pytest.mark.parametrize(
    ("motors", "max_ma", "match"), [(3, 1000, "3 motors"), (2, 500, "above the glove's maximum")]
)
def test_a_glove_the_loop_cannot_drive_is_refused(motors: int, max_ma: int, match: str) -> None:
    hello = GloveHello(1, 0, 0, 1, motors, 300, max_ma)
    with pytest.raises(GloveError, match=match):
        run._check_glove(hello, IntentConfig())
    run._check_glove(GloveHello(1, 0, 0, 1, 2, 300, 1000), IntentConfig())


@pytest.mark.parametrize(
    "args", [["--dwell", "-1"], ["--dwell", "0.001"], ["--dwell", "nan"], ["--reach", "0"]]
)
def test_bad_dwell_or_reach_fails_before_the_glove_is_opened(args, monkeypatch, capsys) -> None:
    opened = []
    monkeypatch.setattr(run, "_open_glove", lambda *a, **k: opened.append(a))
    assert main(["run", "--source", "synthetic", "--glove", "sim", *args]) == 2
    assert not opened
    assert args[0] in capsys.readouterr().err


def test_a_log_or_model_that_would_fail_on_the_first_frame_fails_before_the_glove_is_armed(
    monkeypatch, capsys, tmp_path
) -> None:
    """A --log that is a directory, or a handle model that is not there, crashed the
    loop with a traceback after the glove had been armed and its motors powered."""
    opened = []
    monkeypatch.setattr(run, "_open_glove", lambda *a, **k: opened.append(a))
    base = ["run", "--source", "synthetic", "--glove", "sim"]
    assert main([*base, "--log", str(tmp_path)]) == 2
    assert "--log" in capsys.readouterr().err
    assert main([*base, "--log", str(tmp_path / "no" / "such" / "events.jsonl")]) == 2
    assert "no such directory" in capsys.readouterr().err
    config = tmp_path / "auto.toml"
    config.write_text('[handle]\nmode = "auto"\nmodel_path = "/nonexistent/handle.onnx"\n')
    assert main([*base, "--config", str(config)]) == 2
    assert "handle model not found" in capsys.readouterr().err
    assert not opened


def test_ctrl_c_during_a_run_exits_130(monkeypatch, capsys) -> None:
    def interrupted(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    class NoFrames:
        def __enter__(self) -> NoFrames:
            return self

        def __exit__(self, *exc: object) -> None:
            pass

    import pointgrasp.sources

    monkeypatch.setattr(pointgrasp.sources, "open_source", lambda *a, **k: NoFrames())
    monkeypatch.setattr(run, "run_loop", interrupted)
    assert main(["run", "--source", "any", "--glove", "none"]) == 130
    assert "interrupted" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args", [["--max-frames", "0"], ["--max-frames", "-1"], ["--threads", "1000"]]
)
def test_meaningless_counts_are_usage_errors(args, monkeypatch) -> None:
    """--max-frames 0 processed a frame; --threads past the core's limit exited 1."""
    opened = []
    monkeypatch.setattr(run, "_open_glove", lambda *a, **k: opened.append(a))
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--source", "synthetic", "--glove", "sim", *args])
    assert exit_info.value.code == 2 and not opened


def test_demo_checks_its_arguments_before_rendering(tmp_path, capsys) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--dwell", "-1", "--out", str(out)]) == 2
    assert main(["demo", "--frames", "0", "--out", str(out)]) == 2
    assert not out.exists()
    assert "error" in capsys.readouterr().err


def test_frames_with_broken_stamps_are_skipped_and_still_count() -> None:
    nan_stamped = (_frame(k, float("nan")) for k in range(1000))
    pipeline = OneObjectPipeline()
    stats = run.run_loop(
        nan_stamped, None, pipeline=pipeline, intent=IntentDetector(), max_frames=5
    )
    assert stats.frames == 5 and pipeline.n == 0
    assert [e["reason"] for e in stats.events] == ["bad_timestamp"] * 5


class ScriptedKeys:
    """Stands in for the terminal: ``script[i]`` is the key of the i-th poll."""

    script: ClassVar[dict[int, str]] = {}
    polls = 0

    def __init__(self) -> None:
        ScriptedKeys.polls = 0

    def poll(self) -> str | None:
        i, ScriptedKeys.polls = ScriptedKeys.polls, ScriptedKeys.polls + 1
        return ScriptedKeys.script.get(i)

    def close(self) -> None:
        pass


def _good_then_broken_stamps(good: int, broken: int) -> Iterator[Any]:
    """``good`` frames at 30 fps (enough for a grasp), then stamps that are NaN."""
    for k in range(good + broken):
        time.sleep(0.002)
        yield _frame(k, k / 30.0 if k < good else float("nan"))


@pytest.mark.parametrize("key", ["r", "s"])
def test_release_and_stop_keys_act_on_frames_with_broken_stamps(
    armed_glove, monkeypatch, key: str
) -> None:
    """A camera whose stamps go bad while the hand is closed: the release key (and
    STOP) must still reach the glove, or only Ctrl-C could open the hand."""
    sim, glove = armed_glove
    monkeypatch.setattr(run, "_Keys", ScriptedKeys)
    monkeypatch.setattr(ScriptedKeys, "script", {160: key})  # a NaN-stamped frame
    stats = run.run_loop(
        _good_then_broken_stamps(150, 150),
        glove,
        pipeline=OneObjectPipeline(),
        intent=IntentDetector(),
    )
    assert [g["sent"] for g in _of(stats, "grasp")] == [True]
    if key == "r":
        assert [r["sent"] for r in _of(stats, "release")] == [True]
        glove.wait_for_status(lambda s: s.state.name in ("OPENING", "ARMED_IDLE"), 2.0)
        assert sim.glove.state.name in ("OPENING", "ARMED_IDLE")
    else:
        assert [s["sent"] for s in _of(stats, "stop")] == [True]
        glove.wait_for_status(lambda s: s.state.name == "STOPPED", 2.0)
        assert sim.glove.state.name == "STOPPED"


def test_an_interrupted_grasp_is_still_logged(armed_glove, tmp_path) -> None:
    """Ctrl-C while a GRASP waits for its ACK: the closure may have happened, so the
    log has its grasp line (``sent`` unknown) before the interrupt goes on."""
    _, glove = armed_glove
    real = glove.grasp

    def interrupted(*args: Any) -> Any:
        real(*args)
        raise KeyboardInterrupt

    glove.grasp = interrupted  # type: ignore[method-assign]
    log = tmp_path / "events.jsonl"
    with pytest.raises(KeyboardInterrupt):
        run.run_loop(
            frames(5.0), glove, pipeline=OneObjectPipeline(), intent=IntentDetector(), log_path=log
        )
    grasps = [e for e in map(json.loads, log.read_text().splitlines()) if e["event"] == "grasp"]
    assert len(grasps) == 1 and grasps[0]["sent"] is None
    assert "interrupted" in grasps[0]["error"]


def test_a_viewer_that_cannot_start_leaves_the_log_and_keys_untouched(
    monkeypatch, tmp_path
) -> None:
    made: list[str] = []

    class Keys(ScriptedKeys):
        def __init__(self) -> None:
            made.append("keys")

    def no_viewer(path: Any) -> Any:
        raise SystemExit("--rerun needs the viz extra")

    monkeypatch.setattr(run, "_Keys", Keys)
    monkeypatch.setattr(run, "_Rerun", no_viewer)
    log = tmp_path / "events.jsonl"
    log.write_text("an earlier run\n")
    with pytest.raises(SystemExit):
        run.run_loop(
            frames(1.0),
            None,
            pipeline=OneObjectPipeline(),
            intent=IntentDetector(),
            log_path=log,
            rerun_path=tmp_path / "x.rrd",
        )
    assert made == [] and log.read_text() == "an earlier run\n"
