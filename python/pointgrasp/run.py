"""The live loop: camera frames → pipeline → intent → glove, and the demo.

``pointgrasp run --source SPEC --glove PORT|URL|sim`` reads frames from a
RealSense, a recording or a dataset folder (:mod:`pointgrasp.sources`), runs
:class:`~pointgrasp.pipeline.Pipeline` on each, feeds the detections to
:class:`~pointgrasp.intent.IntentDetector`, and sends GRASP / RELEASE to the glove
(:class:`~pointgrasp.glove.driver.Glove`). Every decision and glove fault is one line
of the event log (JSONL); exactly one ``"event": "grasp"`` line is written per
closure command sent (``"sent": null`` when an interrupt came while the GRASP was on
its way: the hand may have closed). The glove always ends in STOP (context manager),
also on Ctrl-C and on errors.

Safety rules enforced here (the intent detector enforces the rest):
- a GRASP is only sent while the glove reports an armed state and no fault;
- a glove fault or disconnect during a hold is logged, never "fixed" by re-sending;
- keys (when stdin is a terminal): ``r`` release, ``s`` STOP (latched), ``q`` quit; they,
  a RELEASE still owed and the glove's faults are handled on every frame, also on one
  skipped for a broken timestamp.

Latency: the GRASP frame is written in the same iteration that processes the frame
completing the dwell; ``latency_ms`` in the grasp line is from that frame's arrival to
the command's bytes being written.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rich.markup import escape

__all__ = ["LoopStats", "add_parser", "run_loop"]


@dataclass
class LoopStats:
    frames: int = 0
    grasps: int = 0
    releases: int = 0
    faults: int = 0
    frame_ms: list[float] = field(default_factory=list)
    grasp_latency_ms: list[float] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def fps(self) -> float:
        total_s = sum(self.frame_ms) / 1e3
        return self.frames / total_s if total_s > 0 else 0.0


class _Keys:
    """Single-key commands from a terminal, without blocking the loop."""

    def __init__(self) -> None:
        self.enabled = sys.stdin is not None and sys.stdin.isatty()
        self._old: Any = None
        if self.enabled:
            import termios
            import tty

            fd = sys.stdin.fileno()
            self._old = termios.tcgetattr(fd)
            tty.setcbreak(fd)

    def poll(self) -> str | None:
        if not self.enabled:
            return None
        r, _, _ = select.select([sys.stdin], [], [], 0)
        return sys.stdin.read(1) if r else None

    def close(self) -> None:
        if self.enabled and self._old is not None:
            import termios

            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._old)


class _EventLog:
    def __init__(self, path: Path | None, stats: LoopStats, echo: TextIO | None) -> None:
        self._f = path.open("w") if path else None
        self._stats = stats
        self._echo = echo

    def write(self, line: dict[str, Any]) -> None:
        self._stats.events.append(line)
        text = json.dumps(line, separators=(",", ":"), allow_nan=False)
        if self._f:
            self._f.write(text + "\n")
            self._f.flush()  # an event log must survive a crash of the loop
        if self._echo:
            print(text, file=self._echo, flush=True)

    def close(self) -> None:
        if self._f:
            self._f.close()


def run_loop(
    source: Iterable[Any],
    glove: Any | None,
    *,
    pipeline: Any,
    intent: Any,
    log_path: Path | None = None,
    echo: TextIO | None = None,
    max_frames: int | None = None,
    status: bool = False,
    rerun_path: Path | None = None,
    on_result: Any = None,
) -> LoopStats:
    """Run the loop until the source ends, ``max_frames`` or the ``q`` key.

    ``glove`` is a connected, armed :class:`~pointgrasp.glove.driver.Glove` or None
    (dry run: decisions are logged, nothing is sent).
    """
    from pointgrasp.glove.protocol import ARMED_STATES, Fault

    stats = LoopStats()
    # The viewer first: if it cannot start, no log has been truncated and the terminal
    # is not left in cbreak mode.
    viz = _Rerun(rerun_path) if rerun_path else None
    log = _EventLog(log_path, stats, echo)
    keys = _Keys()
    last_t: float | None = None
    # A RELEASE that did not reach the glove is sent again every frame until one
    # does: the detector has moved on, the hand must not stay closed.
    release_pending = False
    # Since the link came back, until the glove is seen armed or needing a human.
    relinked = False

    def retry_release(t: float, stem: str) -> None:
        nonlocal release_pending
        if release_pending and not _hand_may_be_closed(glove):
            release_pending = False  # open, opening, or unpowered: nothing to undo
        if release_pending:
            retry = _send(glove, "release")
            if retry["sent"]:
                release_pending = False
                log.write(
                    {
                        "t": t,
                        "frame": stem,
                        "event": "release",
                        "track": None,
                        "centroid": None,
                        "reason": "retry",
                        **retry,
                    }
                )

    def glove_housekeeping(t: float, stem: str) -> None:
        """The glove's events into the log, then the detector and the glove brought
        back in line (faults, reconnects)."""
        nonlocal relinked
        if glove is None:
            return
        for gev in glove.pop_events():
            fault = gev.kind.value in (
                "fault_raised",
                "disconnected",
                "reconnect_failed",
                "stop_failed",
                "status_stale",
            )
            if fault:
                stats.faults += 1
            else:  # every other kind: connected, reconnected, a reboot, a HELLO, ...
                relinked = relinked or gev.kind.value in ("reconnected", "glove_rebooted")
            log.write(
                {
                    "t": t,
                    "frame": stem,
                    "event": "fault" if fault else "glove",
                    "track": None,
                    "centroid": None,
                    "kind": gev.kind.value,
                    "message": gev.message,
                }
            )
        relinked = _reconcile(glove, intent, log, t, stem, relinked, stats)

    def handle_key(t: float, stem: str) -> bool:
        """Act on a key pressed since the last frame; True for ``q`` (stop the loop)."""
        nonlocal release_pending
        key = keys.poll()
        if key == "r":
            for ev in intent.request_release(t):
                line = ev.to_json()
                if ev.event == "release":
                    release_pending = _release(glove, line, stats)
                log.write(line)
        elif key == "s" and glove is not None:
            log.write(
                {
                    "t": t,
                    "frame": stem,
                    "event": "stop",
                    "track": None,
                    "centroid": None,
                    **_send(glove, "stop"),
                }
            )
        return key == "q"

    try:
        for frame in source:
            arrived = time.perf_counter()
            arrived_mono = time.monotonic()  # the glove driver's clock
            if glove is not None:
                glove.keepalive()  # this loop is alive (the driver's liveness_timeout_s)
            t = frame.timestamp_s if frame.timestamp_s is not None else time.monotonic()
            if not math.isfinite(t):
                log.write(
                    {
                        "t": None,
                        "frame": frame.stem,
                        "event": "stale",
                        "track": None,
                        "centroid": None,
                        "reason": "bad_timestamp",
                    }
                )
                # Still a frame for --max-frames, and the keys, a release still owed
                # and the glove's faults are handled as on any frame: a source whose
                # stamps are all broken must not keep the hand closed. Their events
                # carry the last good stamp (the detector's clock).
                stats.frames += 1
                t_last = last_t if last_t is not None else time.monotonic()
                retry_release(t_last, frame.stem)
                glove_housekeeping(t_last, frame.stem)
                if handle_key(t_last, frame.stem) or (
                    max_frames is not None and stats.frames >= max_frames
                ):
                    break
                continue
            # Frames that did not come for too long: let the detector see the gap first.
            if last_t is not None and t - last_t > intent.config.max_frame_gap_s:
                for ev in intent.tick(t):
                    log.write(ev.to_json())
            last_t = t
            result = pipeline.process(
                frame.depth,
                frame.intrinsics,
                frame.color,
                getattr(frame, "gravity", None),
                frame=frame.stem,
                depth_scale=frame.depth_scale,
                timestamp_s=t,
            )
            events = intent.update(result, t, getattr(frame, "gravity", None))
            retry_release(t, frame.stem)
            for ev in events:
                line = ev.to_json()
                follow_up: list[Any] = []
                if ev.event == "grasp":
                    try:
                        outcome = _send_grasp(glove, ev, arrived_mono, ARMED_STATES, Fault)
                    except BaseException as e:
                        # Interrupted (Ctrl-C) with the GRASP possibly on the wire: the
                        # log still shows the closure that may have happened.
                        line.update({"sent": None, "error": f"interrupted: {e!r}"})
                        log.write(line)
                        raise
                    line.update(outcome)
                    if line["sent"]:
                        stats.grasps += 1
                        if "latency_ms" in line:
                            stats.grasp_latency_ms.append(line["latency_ms"])
                    elif glove is not None:
                        # The hand did not close: the detector must not wait for a lift.
                        follow_up = intent.grasp_failed(t)
                elif ev.event == "release":
                    release_pending = _release(glove, line, stats)
                log.write(line)
                for fev in follow_up:
                    log.write(fev.to_json())
            glove_housekeeping(t, frame.stem)
            if on_result is not None:
                on_result(frame, result, events)
            if viz is not None:
                viz.log(frame, result, intent)
            stats.frames += 1
            stats.frame_ms.append((time.perf_counter() - arrived) * 1e3)
            if status:
                _status_line(stats, intent, glove)
            if handle_key(t, frame.stem):
                break
            if max_frames is not None and stats.frames >= max_frames:
                break
    finally:
        keys.close()
        log.close()
        if status:
            print(file=sys.stderr)
    return stats


def _hand_may_be_closed(glove: Any) -> bool:
    """Whether the glove's last STATUS leaves the hand possibly closed (closing or
    holding, or no STATUS yet)."""
    from pointgrasp.glove.protocol import GloveState

    st = glove.status
    return st is None or st.status.state in (GloveState.CLOSING, GloveState.HOLDING)


def _reconcile(
    glove: Any, intent: Any, log: Any, t: float, stem: str, relinked: bool, stats: Any
) -> bool:
    """Bring the detector and the glove back in line after a glove fault; returns
    whether a reconnect is still being resolved.

    A glove in FAULT, STOPPED, DISARMED or BOOT has unpowered motors: a detector still
    HOLDING is told the hand let go. After a reconnect, a glove whose only latched fault is HOST_LOST (the link
    was down longer than its watchdog) is cleared and armed again, so the session goes
    on, and so is one found DISARMED (it rebooted); any other latched fault
    (overcurrent, a closing timeout, a STOP) waits for a human (a restart)."""
    from pointgrasp.glove.protocol import (
        ARMED_STATES,
        LATCHING_FAULTS,
        Fault,
        GloveError,
        GloveState,
    )

    st = glove.status
    if st is None:
        return relinked
    state, faults = st.status.state, st.status.faults
    if state in (GloveState.FAULT, GloveState.STOPPED, GloveState.DISARMED, GloveState.BOOT):
        # The motors are off (a fault, a STOP, a reboot): whatever the detector held fell.
        for ev in intent.grasp_failed(t, reason="glove_fault"):
            log.write(ev.to_json())
    if not relinked or state in ARMED_STATES:
        return False
    if state is GloveState.BOOT:
        return True  # not ready yet: look again next frame
    host_lost_only = state is GloveState.FAULT and faults & LATCHING_FAULTS == Fault.HOST_LOST
    if state is not GloveState.DISARMED and not host_lost_only:
        return False  # STOPPED, or a fault that needs a human
    line = {"t": t, "frame": stem, "event": "glove", "track": None, "centroid": None}
    try:
        if state is GloveState.FAULT:
            glove.clear_fault()
        glove.arm()
    except GloveError as e:
        stats.faults += 1
        log.write({**line, "event": "fault", "kind": "rearm_failed", "message": str(e)})
        return False
    what = "HOST_LOST cleared and armed" if host_lost_only else "armed"
    log.write({**line, "kind": "rearmed", "message": f"{what} after the reconnect"})
    return False


def _release(glove: Any | None, line: dict[str, Any], stats: LoopStats) -> bool:
    """Send a RELEASE for the event ``line`` (its outcome goes into it); returns
    whether it must be sent again (it did not reach a glove)."""
    line.update(_send(glove, "release"))
    stats.releases += 1
    return glove is not None and not line["sent"]


def _send(glove: Any | None, what: str) -> dict[str, Any]:
    if glove is None:
        return {"sent": False}
    from pointgrasp.glove.protocol import GloveError

    try:
        rec = getattr(glove, what)()
        return {"sent": True, "seq": rec.seq}
    except GloveError as e:
        return {"sent": False, "error": f"{type(e).__name__}: {e}"}


def _send_grasp(
    glove: Any | None, ev: Any, arrived_s: float, armed_states: Any, fault_cls: Any
) -> dict[str, Any]:
    if glove is None:
        return {"sent": False}
    from pointgrasp.glove.protocol import GloveError

    st = glove.status
    if (
        st is None
        or st.status.state not in armed_states
        or st.status.faults & ~fault_cls.BAD_FRAME_RATE
    ):
        state = st.status.state.name if st is not None else "unknown"
        return {"sent": False, "error": f"glove not armed and fault-free (state {state})"}
    targets = [ev.motor_targets["flexion"], ev.motor_targets["extension"]]
    limits = [int(ev.current_limits_ma["flexion"]), int(ev.current_limits_ma["extension"])]
    try:
        rec = glove.grasp(targets, limits)
    except (GloveError, ValueError) as e:  # ValueError: a glove with another motor count
        return {"sent": False, "error": f"{type(e).__name__}: {e}"}
    out: dict[str, Any] = {"sent": True, "seq": rec.seq}
    if rec.written_s is not None:
        out["latency_ms"] = round((rec.written_s - arrived_s) * 1e3, 3)
    return out


def _status_line(stats: LoopStats, intent: Any, glove: Any | None) -> None:
    fps = 1e3 / (sum(stats.frame_ms[-30:]) / len(stats.frame_ms[-30:])) if stats.frame_ms else 0.0
    tgt = intent.target
    target = f"#{tgt.id} {float(tgt.centroid[2]):.2f}m" if tgt is not None else "-"
    gstate = (
        glove.status.status.state.name if glove is not None and glove.status is not None else "-"
    )
    msg = f"\r{fps:5.1f} fps  target {target:>12}  dwell {intent.dwell_progress * 100:3.0f}%  {intent.state.value:16} glove {gstate:10} grasps {stats.grasps}"
    print(msg, end="", file=sys.stderr, flush=True)


class _Rerun:
    """Optional rerun logging (``pointgrasp[viz]``): points, plane, grasps, palm ray."""

    def __init__(self, path: Path) -> None:
        try:
            import rerun as rr
        except ImportError as e:
            raise SystemExit("--rerun needs the viz extra: pip install 'pointgrasp[viz]'") from e
        self.rr = rr
        rr.init("pointgrasp", spawn=False)
        rr.save(str(path))

    def log(self, frame: Any, result: Any, intent: Any) -> None:
        import numpy as np

        rr = self.rr
        rr.set_time("frame", sequence=int(frame.stem) if frame.stem.isdigit() else 0)
        intr = frame.intrinsics
        # The depth image under a pinhole is shown by rerun as the point cloud.
        rr.log(
            "camera",
            rr.Pinhole(
                focal_length=[intr.fx, intr.fy],
                principal_point=[intr.cx, intr.cy],
                width=intr.width,
                height=intr.height,
            ),
        )
        rr.log("camera/depth", rr.DepthImage(frame.depth, meter=frame.depth_scale))
        if result.objects:
            rr.log(
                "objects/centroids",
                rr.Points3D(
                    [o.centroid for o in result.objects],
                    radii=0.006,
                    labels=[f"#{o.id} {o.shape} {o.width * 100:.1f} cm" for o in result.objects],
                ),
            )
        for o in result.objects:
            rr.log(
                f"objects/{o.id}/grasp",
                rr.LineStrips3D([o.grasp_points]),
                rr.Points3D(o.grasp_points, radii=0.004),
            )
        d = np.asarray(intent.config.ray_direction, dtype=float)
        rr.log(
            "palm_ray",
            rr.Arrows3D(origins=[intent.config.ray_origin_m], vectors=[d * intent.config.reach_m]),
        )
        rr.log("dwell", rr.Scalars(intent.dwell_progress))


# ---- CLI ----------------------------------------------------------------------------


#: With no loop iteration (``keepalive``) for this long, the driver stops its
#: heartbeats and the glove's watchdog cuts the motors, so a hung loop cannot keep the
#: hand closed. Far above a frame's wait at any camera rate; below the sources' 5 s
#: frame timeout.
LOOP_LIVENESS_S = 2.0
#: The dwell and reach the CLI accepts: a dwell shorter than half a second is a
#: twitch, not an intention; a reach beyond a metre is not the hand's.
DWELL_RANGE_S = (0.5, 30.0)
REACH_RANGE_M = (0.05, 1.0)


def _check_glove(hello: Any, intent_config: Any) -> None:
    """Refuse a glove the loop cannot drive: it sends two motor targets (flexion,
    extension) with the intent config's current limits."""
    from pointgrasp.glove.protocol import GloveError

    if hello.motor_count != 2:
        raise GloveError(
            f"glove reports {hello.motor_count} motors; the loop drives 2 (flexion, extension)"
        )
    for name in ("flexion_current_limit_ma", "extension_current_limit_ma"):
        limit = getattr(intent_config, name)
        if limit > hello.max_current_ma:
            raise GloveError(
                f"intent {name} = {limit} mA is above the glove's maximum "
                f"{hello.max_current_ma} mA: lower it, or every GRASP is refused"
            )


@contextlib.contextmanager
def _open_glove(spec: str | None, console: Any, intent_config: Any) -> Iterator[Any]:
    if spec is None or spec == "none":
        yield None
        return
    from pointgrasp.glove.driver import Glove
    from pointgrasp.glove.protocol import GloveState

    sim_ctx: contextlib.AbstractContextManager[Any] = contextlib.nullcontext()
    if spec == "sim":
        from pointgrasp.glove.sim import PtySimulator

        sim_ctx = PtySimulator()
    with sim_ctx as sim:
        port = sim.path if sim is not None else spec
        with Glove(port, liveness_timeout_s=LOOP_LIVENESS_S) as glove:
            _check_glove(glove.hello, intent_config)
            st = glove.get_status().status
            if st.state in (GloveState.STOPPED, GloveState.FAULT):
                console.print(
                    f"glove is {st.state.name} (faults {st.faults!r}); clearing before arming"
                )
                glove.clear_fault()
            glove.arm()
            yield glove


def _intent_config(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from pointgrasp.intent import IntentConfig

    for name, value, (lo, hi) in (
        ("--dwell", args.dwell, DWELL_RANGE_S),
        ("--reach", args.reach, REACH_RANGE_M),
    ):
        if not lo <= value <= hi:  # NaN fails too
            raise ValueError(f"{name} must be in {lo}..{hi}, got {value}")
    return replace(IntentConfig(), dwell_s=args.dwell, reach_m=args.reach)


def _int_at_least_1(upper: int | None) -> Any:
    """An argparse type: an integer in ``1..upper`` (no upper bound for None)."""
    span = f"in 1..{upper}" if upper is not None else ">= 1"

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = 0
        if n < 1 or (upper is not None and n > upper):
            raise argparse.ArgumentTypeError(f"expected an integer {span}, got {text!r}")
        return n

    return parse


_positive_int = _int_at_least_1(1024)
_frame_count = _int_at_least_1(None)


def _set_threads(n: int) -> None:
    import pointgrasp

    try:
        pointgrasp.set_num_threads(n)
    except ValueError as e:  # more than four threads per core
        print(f"error: --threads: {e}", file=sys.stderr)
        raise SystemExit(2) from None  # a usage error, as argparse's


def _check_writable(path: Path, flag: str) -> None:
    """Raise ValueError naming ``flag`` unless ``path`` can be written as a file."""
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a directory")
    if not path.parent.is_dir():
        raise ValueError(f"{flag} {path}: no such directory {path.parent}")
    try:
        with path.open("a"):
            pass
    except OSError as e:
        raise ValueError(f"{flag} {path}: cannot write ({e.strerror or e})") from e


def _run_cmd(args: argparse.Namespace) -> int:
    from rich.console import Console

    from pointgrasp.config import ConfigError, PipelineConfig
    from pointgrasp.glove.protocol import GloveError
    from pointgrasp.intent import IntentDetector
    from pointgrasp.pipeline import Pipeline
    from pointgrasp.segmentation import ModelError
    from pointgrasp.sources import SourceError, open_source

    console = Console(stderr=True)
    try:
        _set_threads(args.threads)
        config = PipelineConfig.from_toml(args.config) if args.config else PipelineConfig()
        intent_config = _intent_config(args)
        # Everything that can fail on the first frame fails here, before the glove is
        # armed: the event log's path and the handle model.
        if args.log is not None:
            _check_writable(Path(args.log), "--log")
        pipeline = Pipeline(config)
        if pipeline.segmenter is not None and hasattr(pipeline.segmenter, "load"):
            pipeline.segmenter.load()
        options: dict[str, Any] = {} if args.realtime is None else {"realtime": args.realtime}
        if args.intrinsics is not None:
            from pointgrasp.io import Intrinsics

            options["intrinsics"] = Intrinsics.from_open3d_json(args.intrinsics)
        source = open_source(args.source, **options)
    except (ConfigError, SourceError, ModelError, ValueError, OSError) as e:
        console.print(f"[red]error:[/] {escape(str(e))}")
        return 2
    try:
        with source, _open_glove(args.glove, console, intent_config) as glove:
            stats = run_loop(
                source,
                glove,
                pipeline=pipeline,
                intent=IntentDetector(intent_config),
                log_path=args.log,
                echo=sys.stdout if args.print_events else None,
                max_frames=args.max_frames,
                status=sys.stderr.isatty(),
                rerun_path=args.rerun,
            )
    except GloveError as e:
        console.print(f"[red]glove error:[/] {escape(str(e))}")
        return 3
    except SourceError as e:  # the camera stopped mid-run; the glove got its STOP on the way out
        console.print(f"[red]camera error:[/] {escape(str(e))}; glove left in STOP")
        return 4
    except KeyboardInterrupt:
        console.print("interrupted: glove left in STOP")
        return 130  # as every other command: a script can tell it from a finished run
    console.print(
        f"{stats.frames} frames, {stats.fps:.1f} fps (processing), {stats.grasps} grasp(s), {stats.releases} release(s), {stats.faults} fault(s)"
    )
    return 0


def _demo_cmd(args: argparse.Namespace) -> int:
    """Generate an approach sequence, drive the simulated glove with it, show the result."""
    _set_threads(args.threads)
    import numpy as np
    from rich.console import Console

    from pointgrasp.intent import IntentDetector
    from pointgrasp.overlay import draw_overlay
    from pointgrasp.pipeline import Pipeline
    from pointgrasp.sources import open_source
    from pointgrasp.synth import DatasetSpec, generate_dataset
    from pointgrasp.synth.errors import SynthError

    console = Console(stderr=True)
    out = Path(args.out)
    seq_dir = out / "approach"
    spec = DatasetSpec(
        scenes=1,
        seed=args.seed,
        objects="ycb" if _ycb_available() else "procedural",
        sequence="approach",
        frames=args.frames,
        n_objects=3,
    )
    try:  # the arguments, before a sequence is rendered for nothing
        intent_config = _intent_config(args)
        spec.validate()
    except (SynthError, ValueError) as e:
        console.print(f"[red]error:[/] {escape(str(e))}")
        return 2
    console.print(f"[bold]1/3[/] rendering a synthetic approach sequence into {seq_dir}")
    generate_dataset(seq_dir, spec, overwrite=True)
    scene = sorted(p for p in seq_dir.iterdir() if (p / "depth").is_dir())[0]
    gt = json.loads((scene / "groundtruth.json").read_text())
    target = gt["sequence"]["target_name"]
    console.print(
        f"target of the approach: [bold]{target}[/] (instance {gt['sequence']['target_instance']})"
    )
    console.print("[bold]2/3[/] running pipeline → intent → simulated glove")
    grasp_frame: dict[str, Any] = {}

    def keep(frame: Any, result: Any, events: Any) -> None:
        if any(e.event == "grasp" for e in events):
            grasp_frame.update(frame=frame, result=result, target=intent.target)

    intent = IntentDetector(intent_config)
    source = open_source(str(scene), realtime=False)
    with source, _open_glove("sim", console, intent.config) as glove:
        stats = run_loop(
            source,
            glove,
            pipeline=Pipeline(),
            intent=intent,
            log_path=out / "events.jsonl",
            echo=sys.stdout,
            rerun_path=(out / "demo.rrd") if _rerun_available() else None,
            on_result=keep,
        )
        from pointgrasp.glove.protocol import GloveError, GloveState

        if stats.grasps:
            with contextlib.suppress(GloveError):
                glove.wait_for_state(GloveState.HOLDING, timeout_s=3.0)
        final = glove.get_status().status
    console.print(
        f"[bold]3/3[/] {stats.frames} frames at {stats.fps:.0f} fps; {stats.grasps} grasp(s); glove {final.state.name}, "
        f"positions {[round(p, 2) for p in final.positions]}"
    )
    ok = stats.grasps == 1
    if grasp_frame:
        f = grasp_frame["frame"]
        fr = next(x for x in gt["frames"] if x["stem"] == f.stem)
        target_fp = next(
            o for o in fr["objects"] if o["instance_id"] == gt["sequence"]["target_instance"]
        )
        grasp_line = next(e for e in stats.events if e["event"] == "grasp")
        miss_m = float(
            np.linalg.norm(
                np.asarray(grasp_line["centroid"]) - np.asarray(target_fp["footprint"]["centre_m"])
            )
        )
        right = miss_m < 0.05 + 0.5 * max(target_fp["footprint"]["extent_m"])
        ok = ok and right
        console.print(
            f"grasped {'the target' if right else '[red]the WRONG object[/]'} ({miss_m * 100:.1f} cm from its footprint centre)"
        )
        tid = None
        img = draw_overlay(
            grasp_frame["result"], f.intrinsics, color=f.color, depth=f.depth, target_id=tid
        )
        img.save(out / "grasp_overlay.png")
        console.print(
            f"overlay of the grasp frame: {out / 'grasp_overlay.png'}; events: {out / 'events.jsonl'}"
        )
    return 0 if ok else 1


def _ycb_available() -> bool:
    from pointgrasp.synth import ycb_dir

    return ycb_dir().is_dir()


def _rerun_available() -> bool:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="camera → intent → glove: the live loop")
    p.add_argument(
        "--source",
        required=True,
        help="realsense[:SERIAL] | FILE.bag | FILE.db3 | DATASET | FILE.png (with --intrinsics)",
    )
    p.add_argument(
        "--intrinsics",
        type=Path,
        help="Open3D camera_intrinsic.json (a single depth PNG needs it; overrides a dataset's)",
    )
    p.add_argument(
        "--glove",
        default="sim",
        help="serial port, pyserial URL, 'sim' (simulated glove) or 'none' (dry run)",
    )
    p.add_argument(
        "--dwell", type=float, default=3.0, help="seconds the target must hold before closing"
    )
    p.add_argument("--reach", type=float, default=0.30, help="metres along the palm ray")
    p.add_argument("--config", type=Path, help="pipeline TOML config")
    p.add_argument("--log", type=Path, help="event log (JSONL)")
    p.add_argument(
        "--rerun", type=Path, help="write a rerun .rrd recording (needs pointgrasp[viz])"
    )
    p.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="play recordings at their frame rate (default: live sources only)",
    )
    p.add_argument("--max-frames", type=_frame_count, help="stop after this many frames")
    p.add_argument("--print-events", action="store_true", help="echo events to stdout")
    p.add_argument(
        "--threads",
        type=_positive_int,
        default=1,
        help="geometry-core threads (default 1: the core then runs on the loop's own "
        "thread, with no hand-off per call, and the glove, camera and onnxruntime "
        "threads keep the other core; measured in benches/loop_latency.py)",
    )
    p.set_defaults(func=_run_cmd)
    d = sub.add_parser("demo", help="synthetic approach → pipeline → intent → simulated glove")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--seed", type=int, default=3)
    d.add_argument(
        "--frames",
        type=int,
        default=120,
        help="frames rendered over the approach (timestamps keep real time)",
    )
    d.add_argument("--dwell", type=float, default=3.0)
    d.add_argument("--reach", type=float, default=0.30)
    d.add_argument(
        "--threads",
        type=_positive_int,
        default=1,
        help="geometry-core threads (default 1: the core then runs on the loop's own "
        "thread, with no hand-off per call, and the glove, camera and onnxruntime "
        "threads keep the other core; measured in benches/loop_latency.py)",
    )
    d.set_defaults(func=_demo_cmd)


if __name__ == "__main__":  # pragma: no cover
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
