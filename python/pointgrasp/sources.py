"""Camera sources for ``pointgrasp run``: a live RealSense, a recording, or a dataset.

Every source is an iterator of :class:`SourceFrame` (an :class:`pointgrasp.io.Frame` plus
``gravity``), has a nominal ``fps``, ``close()`` and context-manager support. Pick one from
the CLI's ``--source`` string with :func:`open_source` (see ``docs/sources.md``).

- :class:`RealSenseSource` streams an Intel RealSense D435/D435i through pyrealsense2 (the
  optional extra ``pointgrasp[realsense]``, imported lazily): depth z16, colour rgb8, depth
  aligned to colour with ``rs.align``, the accelerometer turned into a gravity direction.
  :meth:`RealSenseSource.from_file` plays a ``.bag`` / ``.db3`` recording through the same
  pipeline code (``config.enable_device_from_file``).
- :class:`DatasetSource` replays an Open3D-layout / TUM folder, a single depth PNG
  (:func:`pointgrasp.io.open_dataset`) or ``pointgrasp synth`` output, with per-frame
  gravity and timestamps from ``groundtruth.json`` / ``gravity.jsonl`` when present.

Reference: librealsense 2.59 (``pyrealsense2``); the D435 mode tables are those the camera
enumerates (Intel D400 datasheet 337029); the IMU convention is librealsense's
``doc/d435i.md``: motion samples are reported in the depth sensor's axes (x right, y down,
z forward) and at rest the accelerometer reads the reaction to gravity, +g pointing UP
(about ``(0, -9.8, 0)`` for an upright camera). Gravity "down" is therefore
``-accel / |accel|``, rotated into the output camera frame with ``get_extrinsics_to``.

Timing: ``timestamp_s`` is the device timestamp (ms / 1000; hardware or global-time domain)
for cameras and recordings, the dataset's own time for datasets (TUM / synth timestamps,
else ``index / fps``). A live camera blocks in ``try_wait_for_frames`` polls of
:data:`POLL_S` and raises :class:`SourceError` after ``frame_timeout_s`` without a new depth frame;
a recording ends when the playback reports ``stopped`` and one more poll is empty, so the
end of a file costs about ``2 * POLL_S``. Gravity is an exponential moving average of the
accelerometer (time constant ``gravity_time_constant_s``) taken when the frame is handed out.
What playback needed in librealsense 2.59 (resolve before start, a paused start, resume
off the consuming thread, accel outside the pipeline, colour re-pairing) is explained in
``docs/sources.md`` and at each spot in the code.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Callable

import numpy as np
import numpy.typing as npt

from pointgrasp.io import Dataset, DatasetError, Frame, Intrinsics, open_dataset

__all__ = [
    "D435I_ACCEL_HZ",
    "D435_COLOR_MODES",
    "D435_DEPTH_MODES",
    "DatasetSource",
    "RealSenseSource",
    "RealSenseUnavailableError",
    "SkippedFrame",
    "Source",
    "SourceError",
    "SourceFrame",
    "UnsupportedModeError",
    "dataset_gravity",
    "gravity_from_accel",
    "open_source",
    "rotation_from_column_major",
    "validate_d435_mode",
]

log = logging.getLogger(__name__)

_FPS_UP_TO_90 = (6, 15, 30, 60, 90)
_FPS_UP_TO_60 = (6, 15, 30, 60)

#: D435 / D435i depth (z16) modes on USB 3: (width, height) -> frame rates.
D435_DEPTH_MODES: dict[tuple[int, int], tuple[int, ...]] = {
    (1280, 720): (6, 15, 30),
    (848, 480): _FPS_UP_TO_90,
    (640, 480): _FPS_UP_TO_90,
    (640, 360): _FPS_UP_TO_90,
    (480, 270): _FPS_UP_TO_90,
    (424, 240): _FPS_UP_TO_90,
}
#: D435 / D435i colour (rgb8) modes on USB 3: no 480x270 and nothing above 60 fps.
D435_COLOR_MODES: dict[tuple[int, int], tuple[int, ...]] = {
    (1920, 1080): (6, 15, 30),
    (1280, 720): (6, 15, 30),
    (960, 540): _FPS_UP_TO_60,
    (848, 480): _FPS_UP_TO_60,
    (640, 480): _FPS_UP_TO_60,
    (640, 360): _FPS_UP_TO_60,
    (424, 240): _FPS_UP_TO_60,
    (320, 240): (6, 30, 60),
    (320, 180): (6, 30, 60),
}
#: The only accelerometer rates a D435i accepts (motion_xyz32f); others fail to start.
D435I_ACCEL_HZ = (63, 250)

#: How long one ``try_wait_for_frames`` poll lasts; bounds close() latency and end-of-file time.
POLL_S = 0.2
#: Accelerometer samples buffered between frames (1 s at 63 Hz); older ones are dropped.
ACCEL_QUEUE_SAMPLES = 64
#: Accelerometer readings weaker than this (m/s^2) give no gravity: free fall or no data.
MIN_ACCEL_MPS2 = 1.0
_DEFAULT_DATASET_FPS = 30.0


class SourceError(RuntimeError):
    """A source cannot be opened or stopped delivering frames (message says why)."""


class UnsupportedModeError(SourceError, ValueError):
    """A requested camera mode is not one the D435 supports."""


class RealSenseUnavailableError(SourceError, ImportError):
    """pyrealsense2 (the ``pointgrasp[realsense]`` extra) is not installed."""


@dataclass
class SourceFrame(Frame):
    """One frame from a source: :class:`~pointgrasp.io.Frame` plus ``gravity``.

    ``depth`` is (H, W) uint16 in raw units (``depth_scale`` units per metre, 0 = no data);
    ``color`` (H, W, 3) uint8 RGB aligned with ``depth``, or None; ``intrinsics`` those of
    ``depth``; ``timestamp_s`` always set (see the module doc); ``gravity`` a unit vector
    pointing DOWN in the depth image's camera frame (x right, y down, z forward), or None
    when the source has no IMU / ground truth for it.
    """

    gravity: npt.NDArray[np.float64] | None = None


@dataclass(frozen=True)
class SkippedFrame:
    """A frame a source could not read and skipped: its stem and the reason."""

    stem: str
    reason: str


class Source(ABC):
    """An iterator of :class:`SourceFrame` with a nominal ``fps`` and ``close()``.

    Iterating a closed source stops; a source is iterated once (a second ``for`` loop
    continues where the first stopped).
    """

    #: Nominal frame rate, frames per second.
    fps: float

    def __init__(self) -> None:
        self._frame_iter: Iterator[SourceFrame] | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        #: Human-readable remarks about this source (fallbacks taken, streams missing).
        self.notes: list[str] = []

    @abstractmethod
    def _frames(self) -> Iterator[SourceFrame]:
        """Generate frames until the source ends or ``self._closed`` is set."""

    def _release(self) -> None:  # noqa: B027 - optional hook, most sources hold nothing
        """Free device resources; called once by :meth:`close`."""

    def __iter__(self) -> Source:
        return self

    def __next__(self) -> SourceFrame:
        if self._closed:
            raise StopIteration
        if self._frame_iter is None:
            self._frame_iter = self._frames()
        return next(self._frame_iter)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop the source and free its device; idempotent, callable from another thread."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._release()
        finally:
            it = self._frame_iter
            if it is not None and hasattr(it, "close"):
                try:
                    it.close()  # type: ignore[attr-defined]
                except ValueError:
                    pass  # the generator is running in another thread; it sees _closed and stops

    def __enter__(self) -> Source:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)
            log.info("%s: %s", type(self).__name__, text)


# ---------------------------------------------------------------------------- modes & gravity


def _format_modes(modes: dict[tuple[int, int], tuple[int, ...]]) -> str:
    return ", ".join(f"{w}x{h}@{'/'.join(map(str, fps))}" for (w, h), fps in modes.items())


def validate_d435_mode(width: int, height: int, fps: int, *, stream: str = "depth") -> None:
    """Raise :class:`UnsupportedModeError` unless ``width`` x ``height`` @ ``fps`` is a D435 mode.

    ``stream`` is ``"depth"`` or ``"color"``. A software device or a wrong request would
    otherwise fail late (``Couldn't resolve requests``) or not at all, so this runs first.
    """
    if stream not in ("depth", "color"):
        raise ValueError(f"stream must be 'depth' or 'color', got {stream!r}")
    modes = D435_DEPTH_MODES if stream == "depth" else D435_COLOR_MODES
    rates = modes.get((int(width), int(height)))
    if rates is None:
        raise UnsupportedModeError(
            f"{width}x{height} is not a D435 {stream} mode; valid {stream} modes (fps): {_format_modes(modes)}"
        )
    if int(fps) != fps or int(fps) not in rates:
        raise UnsupportedModeError(
            f"{width}x{height} {stream} does not run at {fps} fps on a D435; valid rates: "
            f"{', '.join(map(str, rates))} (all {stream} modes: {_format_modes(modes)})"
        )


def rotation_from_column_major(values: Sequence[float]) -> npt.NDArray[np.float64]:
    """The 3x3 rotation of ``rs.extrinsics.rotation`` (librealsense stores it column-major)."""
    r = np.asarray(values, dtype=np.float64)
    if r.shape != (9,) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotation must be 9 finite numbers, got {values!r}")
    return r.reshape(3, 3, order="F")


def gravity_from_accel(
    accel_mps2: npt.ArrayLike,
    camera_from_imu: npt.ArrayLike | None = None,
    *,
    min_norm_mps2: float = MIN_ACCEL_MPS2,
) -> npt.NDArray[np.float64]:
    """The gravity direction (unit vector pointing DOWN) in the camera frame.

    ``accel_mps2`` is an accelerometer reading (specific force) in the IMU frame. At rest
    it is the reaction to gravity, +g pointing UP, so down = ``-accel / |accel|``; that is
    then rotated by ``camera_from_imu`` (3x3, row-major: ``v_cam = R @ v_imu``; None means
    the IMU axes already are the camera's, as librealsense reports D435i samples in the
    depth sensor's axes). A moving hand adds its own acceleration: low-pass first.

    # Errors
    ``ValueError`` for non-finite input, a non-3x3 / non-rotation matrix, or a reading
    weaker than ``min_norm_mps2`` (free fall or a dead sensor: no direction to give).
    """
    a = np.asarray(accel_mps2, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"accel must be 3 finite numbers, got {accel_mps2!r}")
    norm = float(np.linalg.norm(a))
    if norm < min_norm_mps2:
        raise ValueError(
            f"accelerometer reading |a| = {norm:.3g} m/s^2 is too weak to give a direction"
        )
    down = -a / norm
    if camera_from_imu is not None:
        r = np.asarray(camera_from_imu, dtype=np.float64)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"camera_from_imu must be a finite 3x3 matrix, got shape {r.shape}")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-3):
            raise ValueError(
                "camera_from_imu is not a rotation (R @ R.T != I); an all-zero default?"
            )
        down = r @ down
        down /= np.linalg.norm(down)
    return down


class _AccelFilter:
    """Exponential moving average of accelerometer samples (time-stamped, in m/s^2).

    Locked so a caller may read it from another thread than the frame loop that feeds it.
    """

    def __init__(self, time_constant_s: float) -> None:
        if not (time_constant_s >= 0 and math.isfinite(time_constant_s)):
            raise ValueError(
                f"gravity_time_constant_s must be finite and >= 0, got {time_constant_s}"
            )
        self.time_constant_s = time_constant_s
        self._lock = threading.Lock()
        self._value: npt.NDArray[np.float64] | None = None
        self._t_s = 0.0
        self.samples = 0

    def update(self, t_s: float, xyz: tuple[float, float, float]) -> None:
        sample = np.array(xyz, dtype=np.float64)
        if not np.all(np.isfinite(sample)):
            return
        with self._lock:
            if self._value is None or self.time_constant_s == 0:
                self._value = sample
            else:
                dt = t_s - self._t_s
                if dt <= 0:  # out-of-order or repeated stamp: weight it like one 250 Hz sample
                    dt = 1.0 / 250
                alpha = 1.0 - math.exp(-dt / self.time_constant_s)
                self._value = self._value + alpha * (sample - self._value)
            self._t_s = t_s
            self.samples += 1

    def value(self) -> npt.NDArray[np.float64] | None:
        with self._lock:
            return None if self._value is None else self._value.copy()


# ---------------------------------------------------------------------------- RealSense


def _import_pyrealsense2() -> Any:
    try:
        import pyrealsense2 as rs  # optional extra: imported only when used
    except ImportError as e:
        raise RealSenseUnavailableError(
            "pyrealsense2 is not installed; install the RealSense extra: pip install 'pointgrasp[realsense]'"
        ) from e
    if not hasattr(rs, "pipeline"):  # a namespace package without the compiled module
        raise RealSenseUnavailableError(
            f"pyrealsense2 at {getattr(rs, '__path__', '?')} has no compiled module; "
            "reinstall it: pip install --force-reinstall 'pointgrasp[realsense]'"
        )
    return rs


def _units_per_metre(metres_per_unit: float) -> float:
    """1 / depth scale, undoing the SDK's float32 storage (0.001 comes back as 0.0010000000475)."""
    if not (metres_per_unit > 0 and math.isfinite(metres_per_unit)):
        raise SourceError(f"device reports an invalid depth scale {metres_per_unit}")
    return 1.0 / float(str(np.float32(metres_per_unit)))


def _intrinsics_from_rs(profile: Any) -> Intrinsics:
    i = profile.as_video_stream_profile().get_intrinsics()
    # librealsense and io.Intrinsics share the convention u = fx * x / z + ppx with integer
    # pixel centres; the D435's distortion coefficients are zero, so pinhole is exact.
    return Intrinsics(
        int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.ppx), float(i.ppy)
    )


class RealSenseSource(Source):
    """A live RealSense D435/D435i, or a recording via :meth:`from_file`.

    ``width`` x ``height`` @ ``fps`` must be a D435 depth mode (checked before anything is
    opened: :class:`UnsupportedModeError` lists the valid ones). Colour is streamed as rgb8
    at ``color_width`` x ``color_height`` (default: the depth size) and the same fps, which
    must be a colour mode too. With ``align_to_color`` the depth is resampled into the
    colour camera (``rs.align``): frames then carry the colour intrinsics and size (the
    colour HFOV, ~69 deg, is narrower than the depth's ~87 deg). With ``enable_imu`` the
    accelerometer (``accel_hz`` = 63 or 250) gives ``gravity``; a D435 without IMU gives
    None and a note.

    # Errors
    :class:`RealSenseUnavailableError` without pyrealsense2; :class:`SourceError` when no
    device is connected (``"no RealSense device connected"``), the serial is not found, the
    camera refuses the mode, or no new depth frame arrives within ``frame_timeout_s``.
    """

    def __init__(
        self,
        serial: str | None = None,
        width: int = 848,
        height: int = 480,
        fps: int = 30,
        align_to_color: bool = True,
        enable_imu: bool = True,
        *,
        enable_color: bool = True,
        color_width: int | None = None,
        color_height: int | None = None,
        accel_hz: int = 63,
        gravity_time_constant_s: float = 0.1,
        frame_timeout_s: float = 5.0,
    ) -> None:
        super().__init__()
        validate_d435_mode(width, height, fps, stream="depth")
        if align_to_color and not enable_color:
            raise ValueError("align_to_color needs the colour stream (enable_color=True)")
        cw = width if color_width is None else color_width
        ch = height if color_height is None else color_height
        if enable_color:
            try:
                validate_d435_mode(cw, ch, fps, stream="color")
            except UnsupportedModeError as e:
                raise UnsupportedModeError(
                    f"colour at {cw}x{ch}@{fps}: {e}. Pass color_width/color_height, another fps, "
                    "or enable_color=False, align_to_color=False for depth only"
                ) from None
        if enable_imu and accel_hz not in D435I_ACCEL_HZ:
            raise UnsupportedModeError(
                f"accel_hz must be one of {D435I_ACCEL_HZ} on a D435i, got {accel_hz}"
            )
        self._setup(align_to_color, enable_imu, gravity_time_constant_s, frame_timeout_s)
        rs = self._rs = _import_pyrealsense2()
        ctx = rs.context()
        serials = [d.get_info(rs.camera_info.serial_number) for d in ctx.query_devices()]
        if not serials:
            raise SourceError(
                "no RealSense device connected (check the USB 3 cable and udev rules; "
                "use --source FILE.db3 to replay a recording)"
            )
        if serial is not None and serial not in serials:
            raise SourceError(
                f"no RealSense device with serial {serial}; connected: {', '.join(serials)}"
            )
        self.serial = serial if serial is not None else serials[0]
        cfg = rs.config()
        cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        if enable_color:
            cfg.enable_stream(rs.stream.color, cw, ch, rs.format.rgb8, fps)
        self._start(cfg, playback=False, real_time=True, accel_hz=accel_hz if enable_imu else None)

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str],
        real_time: bool = False,
        *,
        align_to_color: bool = True,
        enable_imu: bool = True,
        gravity_time_constant_s: float = 0.1,
        frame_timeout_s: float = 5.0,
    ) -> RealSenseSource:
        """Play a ``.bag`` (legacy ROS1) or ``.db3`` (ROS2, what SDK >= 2.57 records) file.

        ``real_time=False`` reads as fast as the consumer takes frames (no frame is dropped);
        ``real_time=True`` plays at the recorded pace and, like a camera, drops frames a slow
        consumer misses. Iteration ends cleanly at the end of the file. Modes are not
        validated: a recording may come from any camera.
        """
        p = Path(path)
        if not p.is_file():
            raise SourceError(f"{p}: no such recording")
        self = cls.__new__(cls)
        Source.__init__(self)
        self._setup(align_to_color, enable_imu, gravity_time_constant_s, frame_timeout_s)
        self._rs = _import_pyrealsense2()
        self.serial = None
        self.path = p
        self._start(
            None, playback=True, real_time=real_time, accel_hz=None if not enable_imu else 0
        )
        return self

    # -- internals ---------------------------------------------------------------------

    def _setup(
        self, align_to_color: bool, enable_imu: bool, tau_s: float, frame_timeout_s: float
    ) -> None:
        if not frame_timeout_s > 0:
            raise ValueError(f"frame_timeout_s must be > 0, got {frame_timeout_s}")
        self.align_to_color = align_to_color
        self.enable_imu = enable_imu
        self.frame_timeout_s = float(frame_timeout_s)
        self._accel = _AccelFilter(tau_s)
        self._accel_sensor: Any = None
        self._accel_queue: Any = None
        self._resume_thread: threading.Thread | None = None
        self._pipe: Any = None
        self._playback: Any = None
        self._align: Any = None
        self.path: Path | None = None
        #: Rotation taking accelerometer vectors into the output camera frame (None: no IMU).
        self.camera_from_imu: npt.NDArray[np.float64] | None = None

    def _resolve_file(self, rs: Any, pipe: Any) -> tuple[Any, Any]:
        """Resolve a playback config with depth (+ colour when present and wanted)."""
        last: Exception | None = None
        for want_color in (True, False):
            cfg = rs.config()
            cfg.enable_device_from_file(str(self.path), repeat_playback=False)
            cfg.enable_stream(rs.stream.depth)
            if want_color:
                cfg.enable_stream(rs.stream.color)
            try:
                return cfg, cfg.resolve(rs.pipeline_wrapper(pipe))
            except RuntimeError as e:  # this stream is not in the file
                last = e
        raise SourceError(f"{self.path}: no depth stream in the recording ({last})")

    def _start(self, cfg: Any, *, playback: bool, real_time: bool, accel_hz: int | None) -> None:
        rs = self._rs
        pipe = rs.pipeline()
        try:
            if playback:
                cfg, resolved = self._resolve_file(rs, pipe)
                self._playback = resolved.get_device().as_playback()
                # set_real_time(False) must precede start(): set afterwards, the first frames
                # are already gone in real-time mode (seen with 2.59: frame 0 lost). And the
                # reader is held paused: it begins with the first sensor the pipeline starts,
                # before the pipeline listens, and in ~10 % of runs dropped the first frames
                # (up to all but the last). _frames resumes it once the consumer polls.
                self._playback.set_real_time(bool(real_time))
                self._playback.pause()
            else:
                try:
                    cfg.resolve(rs.pipeline_wrapper(pipe))
                except RuntimeError as e:
                    raise SourceError(
                        f"RealSense {self.serial} cannot stream the requested modes: {e}"
                    ) from e
            profile = pipe.start(cfg)
        except RuntimeError as e:
            if "no device connected" in str(e).lower():
                raise SourceError("no RealSense device connected") from e
            raise SourceError(f"cannot start the RealSense pipeline: {e}") from e
        self._pipe = pipe
        try:
            self._configure(profile, accel_hz)
        except BaseException:
            self._release()
            raise

    def _configure(self, profile: Any, accel_hz: int | None) -> None:
        rs = self._rs
        device = profile.get_device()
        depth_profile = profile.get_stream(rs.stream.depth)
        has_color = any(s.stream_type() == rs.stream.color for s in profile.get_streams())
        color_profile = profile.get_stream(rs.stream.color) if has_color else None
        self.fps = float(depth_profile.fps())
        try:
            self.depth_scale = _units_per_metre(device.first_depth_sensor().get_depth_scale())
        except RuntimeError:
            self.depth_scale = 0.0  # filled from the first frame's units (a bare software device)
            self._note("no depth sensor option for the depth scale; taken from the frames' units")
        if self.align_to_color and color_profile is None:
            self.align_to_color = False
            self._note("no colour stream: depth is not aligned and frames carry no colour")
        target = color_profile if self.align_to_color else depth_profile
        self.intrinsics = _intrinsics_from_rs(target)
        self._align = rs.align(rs.stream.color) if self.align_to_color else None
        self._with_color = color_profile is not None
        # Depth and its own colour frame are stamped within a few ms; a pair further apart
        # than half a frame period is a stale colour frame (see _frames).
        self._pair_tolerance_ms = 500.0 / self.fps
        if accel_hz is not None:
            self._start_accel(device, depth_profile, target, accel_hz)

    def _start_accel(self, device: Any, depth_profile: Any, target: Any, accel_hz: int) -> None:
        """Open the accelerometer on its own sensor, outside the pipeline.

        Why not ``config.enable_stream(accel)``: with a motion stream in the pipeline,
        non-real-time playback lost whole framesets (2.59, software-device recordings);
        the sensor API delivers every sample. A playback is still paused here (see _start),
        so no sample or frame goes by before both are listening.
        """
        rs = self._rs
        chosen = None
        for sensor in device.query_sensors():
            for p in sensor.get_stream_profiles():
                if p.stream_type() != rs.stream.accel or p.format() != rs.format.motion_xyz32f:
                    continue
                if accel_hz and p.fps() != accel_hz:  # 0: a recording, take what it has
                    continue
                chosen = (sensor, p)
                break
            if chosen:
                break
        if chosen is None:
            self._note(
                "no accelerometer stream (a D435 without IMU, or not recorded): gravity is None"
            )
            return
        sensor, accel_profile = chosen
        try:
            r = rotation_from_column_major(accel_profile.get_extrinsics_to(target).rotation)
        except RuntimeError:
            # Recordings of rs.software_device lack motion extrinsics ("map::at" in the
            # writer). librealsense reports D435i samples in the depth axes already, so the
            # IMU-to-camera rotation is depth-to-target.
            r = np.eye(3)
            if target is not depth_profile:
                try:
                    r = rotation_from_column_major(depth_profile.get_extrinsics_to(target).rotation)
                except RuntimeError:
                    pass
            self._note(
                "accelerometer extrinsics not available; IMU axes taken as the depth sensor's"
            )
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-3):
            self._note(
                "accelerometer extrinsics are not a rotation (all zeros?); IMU axes taken as the depth sensor's"
            )
            r = np.eye(3)
        self.camera_from_imu = r
        # Into an SDK frame queue rather than a Python callback: no Python runs on SDK
        # threads (no GIL contention with the frame loop, nothing can raise into the SDK).
        # The frame loop drains it; when full it drops the oldest samples.
        self._accel_queue = rs.frame_queue(ACCEL_QUEUE_SAMPLES, keep_frames=True)
        sensor.open(accel_profile)
        sensor.start(self._accel_queue)
        self._accel_sensor = sensor

    def _check_frame_timeout(self, last_frame_t: float) -> None:
        """Raise when no new depth frame came for ``frame_timeout_s``."""
        if time.monotonic() - last_frame_t > self.frame_timeout_s:
            raise SourceError(
                f"no new depth frame from the RealSense within {self.frame_timeout_s:g} s"
            )

    def _drain_accel(self) -> None:
        q = self._accel_queue
        if q is None:
            return
        while True:
            frame = q.poll_for_frame()
            if not frame:
                return
            m = frame.as_motion_frame().get_motion_data()
            self._accel.update(frame.get_timestamp() / 1000.0, (m.x, m.y, m.z))

    def _gravity(self) -> npt.NDArray[np.float64] | None:
        self._drain_accel()
        a = self._accel.value()
        if a is None:
            return None
        try:
            return gravity_from_accel(a, self.camera_from_imu)
        except ValueError:
            return None

    def _release(self) -> None:
        # Pipeline first: mid-playback, the file reader can be blocked handing a frame to
        # the pipeline's full queue, and stopping the accel sensor before the pipeline
        # then waits out a 10 s SDK timeout (2.59).
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            try:
                pipe.stop()
            except RuntimeError:
                pass  # already stopped, or the device vanished
        sensor, self._accel_sensor = self._accel_sensor, None
        if sensor is not None:
            for step in (sensor.stop, sensor.close):
                try:
                    step()
                except RuntimeError:
                    pass
        self._accel_queue = None
        if self._resume_thread is not None:
            self._resume_thread.join(timeout=POLL_S)  # done long ago unless the SDK is stuck

    def _to_frame(self, frameset: Any) -> SourceFrame:
        rs = self._rs
        depth = frameset.get_depth_frame()
        number = int(depth.get_frame_number())
        timestamp_s = depth.get_timestamp() / 1000.0
        if not self.depth_scale:
            self.depth_scale = _units_per_metre(depth.get_units())
        if self._align is not None:
            frameset = self._align.process(frameset)
            depth = frameset.get_depth_frame()
        # Copies: the SDK recycles frame memory once the frame object is released.
        depth_arr = np.array(depth.get_data(), dtype=np.uint16, copy=True)
        color_arr = None
        if self._with_color:
            color = frameset.get_color_frame()
            if color:
                color_arr = self._color_array(rs, color)
        if color_arr is not None and color_arr.shape[:2] != depth_arr.shape:
            color_arr = None  # unaligned colour of another size is useless for overlays
        intr = self.intrinsics
        if depth_arr.shape != (intr.height, intr.width):
            intr = _intrinsics_from_rs(depth.get_profile())
        return SourceFrame(
            f"{number:06d}",
            depth_arr,
            color_arr,
            intr,
            self.depth_scale,
            timestamp_s,
            self._gravity(),
        )

    def _color_array(self, rs: Any, color: Any) -> npt.NDArray[np.uint8] | None:
        fmt = color.get_profile().format()
        arr = np.asanyarray(color.get_data())
        if fmt == rs.format.rgb8:
            return np.array(arr, dtype=np.uint8, copy=True)
        if fmt == rs.format.bgr8:
            return np.ascontiguousarray(arr[..., ::-1])
        if fmt == rs.format.rgba8:
            return np.ascontiguousarray(arr[..., :3])
        if fmt == rs.format.bgra8:
            return np.ascontiguousarray(arr[..., 2::-1])
        self._note(f"colour format {fmt} is not converted; frames carry no colour")
        return None

    def _resume_playback(self) -> None:
        """Un-pause the file reader from a helper thread.

        ``resume()`` returns only once the reader's dispatcher has drained, and in
        non-real-time mode the reader blocks while the pipeline's queue is full: called
        from the consuming thread it waits out a 10 s SDK timeout (2.59). So it runs
        beside the frame loop, which keeps the queue moving.
        """
        pb = self._playback

        def resume() -> None:
            try:
                pb.resume()
            except RuntimeError as e:  # closed meanwhile
                log.debug("playback resume: %s", e)

        self._resume_thread = threading.Thread(
            target=resume, name="pointgrasp-playback-resume", daemon=True
        )
        self._resume_thread.start()

    def _frames(self) -> Iterator[SourceFrame]:
        pipe = self._pipe
        if self._playback is not None:
            self._resume_playback()
        poll_ms = int(POLL_S * 1000)
        last_frame_t = time.monotonic()
        stopped_polls = 0
        last_number: int | None = None
        seen_number: int | None = None  # the newest depth frame number seen at all
        pending: Any = None  # a frameset whose colour frame was stale, see below
        while not self._closed:
            try:
                ok, frameset = pipe.try_wait_for_frames(poll_ms)
            except RuntimeError as e:
                if self._closed:
                    return
                raise SourceError(f"RealSense stream failed: {e}") from e
            self._drain_accel()
            if not ok:
                if (
                    self._playback is not None
                    and self._playback.current_status() == self._rs.playback_status.stopped
                ):
                    # End of file, once a further poll confirms nothing is still queued.
                    stopped_polls += 1
                    if stopped_polls >= 2:
                        break
                    continue
                self._check_frame_timeout(last_frame_t)
                continue
            stopped_polls = 0
            depth = frameset.get_depth_frame()
            number = int(depth.get_frame_number()) if depth else None
            if number is not None and number != seen_number:
                # Only a new depth frame counts: framesets that bring colour alone, or the
                # same depth frame again (a frozen depth stream), do not feed the loop.
                seen_number, last_frame_t = number, time.monotonic()
            else:
                self._check_frame_timeout(last_frame_t)
            if number is None:
                continue
            if number == last_number:
                continue  # the same depth frame again, with a newer colour frame: already sent
            if pending is not None and int(pending.get_depth_frame().get_frame_number()) != number:
                yield self._to_frame(pending)  # its own colour frame never came: send it stale
                last_number, pending = int(pending.get_depth_frame().get_frame_number()), None
                last_frame_t = time.monotonic()  # the consumer's time is not the camera's
            # The pipeline's syncer hands out (depth N, colour N-1) before (depth N, colour N)
            # when frames arrive faster than real time; hold such a set for one more set.
            color = frameset.get_color_frame() if self._with_color else None
            if self._with_color and (
                not color
                or abs(color.get_timestamp() - depth.get_timestamp()) > self._pair_tolerance_ms
            ):
                pending = frameset
                continue
            pending = None
            last_number = number
            yield self._to_frame(frameset)
            last_frame_t = time.monotonic()  # the consumer's time is not the camera's
        if pending is not None and not self._closed:
            yield self._to_frame(pending)


# ---------------------------------------------------------------------------- datasets


def _unit_or_none(v: Any) -> npt.NDArray[np.float64] | None:
    try:
        g = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        return None
    n = float(np.linalg.norm(g))
    return g / n if n > 1e-9 else None


#: groundtruth.json frame keys read as the DOWN direction in the camera frame, first wins
#: (``down_cam`` is the synth schema's, docs/dataset.md; the others older spellings).
GRAVITY_DOWN_KEYS = ("down_cam", "gravity_down", "gravity")
#: Read, negated, when none of those is present: the reading of an accelerometer at rest.
ACCEL_AT_REST_KEY = "gravity_cam_mps2"


@dataclass
class _SideInfo:
    gravity: dict[str, npt.NDArray[np.float64]]
    timestamps_s: dict[str, float]
    fps: float | None


def dataset_gravity(root: Path) -> tuple[dict[str, npt.NDArray[np.float64]], list[str]]:
    """Per-frame gravity (unit, pointing down, camera frame) of the dataset at ``root``,
    as :class:`DatasetSource` reads it, and notes on the side files it ignored."""
    notes: list[str] = []
    return _read_side_info(root, notes).gravity, notes


def _read_side_info(root: Path, notes: list[str]) -> _SideInfo:
    """Per-frame gravity / timestamps from ``groundtruth.json`` or ``gravity.jsonl``.

    Tolerant on purpose: the synth schema is young, so unknown or malformed entries are
    ignored (with a note) rather than failing the run.
    """
    info = _SideInfo({}, {}, None)
    gt = root / "groundtruth.json"
    if gt.is_file():
        try:
            data = json.loads(gt.read_text())
            frames = data.get("frames", []) if isinstance(data, dict) else []
            for k in ("fps", "frame_rate"):
                if isinstance(data.get(k), (int, float)) and data[k] > 0:
                    info.fps = float(data[k])
            seq = data.get("sequence")
            if (
                info.fps is None
                and isinstance(seq, dict)
                and isinstance(seq.get("fps"), (int, float))
                and seq["fps"] > 0
            ):
                info.fps = float(seq["fps"])
            for i, fr in enumerate(frames):
                if not isinstance(fr, dict):
                    continue
                stem = str(fr.get("stem", fr.get("frame", f"{i:06d}")))
                for key in GRAVITY_DOWN_KEYS:
                    g = _unit_or_none(fr.get(key)) if key in fr else None
                    if g is not None:
                        info.gravity[stem] = g
                        break
                else:
                    # docs/dataset.md: a static accelerometer's reading, +g pointing UP.
                    up = _unit_or_none(fr.get(ACCEL_AT_REST_KEY))
                    if up is not None:
                        info.gravity[stem] = -up
                t = fr.get("timestamp_s")
                if isinstance(t, (int, float)) and math.isfinite(t):
                    info.timestamps_s[stem] = float(t)
        except (OSError, ValueError, TypeError, AttributeError) as e:
            notes.append(f"{gt}: ignored ({e})")
    gl = root / "gravity.jsonl"
    if gl.is_file() and not info.gravity:
        try:
            for line in gl.read_text().splitlines():
                if line.strip():
                    d = json.loads(line)
                    g = _unit_or_none(d.get("gravity"))
                    if g is not None:
                        info.gravity[str(d["frame"])] = g
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            notes.append(f"{gl}: ignored ({e})")
    return info


class DatasetSource(Source):
    """Frames from a dataset folder or a single depth PNG, optionally paced like a camera.

    Timestamps: the dataset's own (TUM lists, ``groundtruth.json`` ``timestamp_s``) when
    every frame has one, else ``index / fps``. ``fps`` given explicitly overrides both the
    pacing and the timestamps (``t0 + index / fps``). The nominal ``fps`` is the explicit
    one, else ``groundtruth.json``'s, else the median frame interval, else 30.

    ``realtime=True`` sleeps so each frame is handed out at its timestamp relative to the
    first (late frames are not dropped); ``False`` is as fast as possible. ``loop=True``
    replays forever with timestamps continuing monotonically. A frame that fails to read is
    skipped, appended to :attr:`skipped` and passed to ``on_skip`` (and logged).

    # Errors
    :class:`SourceError` if the dataset cannot be opened, or if ``loop`` is set and a
    whole pass yields no readable frame.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        realtime: bool = False,
        fps: float | None = None,
        loop: bool = False,
        intrinsics: Intrinsics | None = None,
        on_skip: Callable[[SkippedFrame], None] | None = None,
    ) -> None:
        super().__init__()
        if fps is not None and not (fps > 0 and math.isfinite(fps)):
            raise ValueError(f"fps must be finite and > 0, got {fps}")
        try:
            self.dataset: Dataset = open_dataset(path, intrinsics)
        except DatasetError as e:
            raise SourceError(str(e)) from e
        if len(self.dataset) == 0:
            raise SourceError(f"{path}: the dataset has no frames")
        self.path = Path(path)
        self.realtime = realtime
        self.loop = loop
        self.on_skip = on_skip
        #: Frames that could not be read, in order (repeats on every loop pass).
        self.skipped: list[SkippedFrame] = []
        side = _read_side_info(self.dataset.root, self.notes)
        self._gravity = side.gravity
        stems = self.dataset.stems
        own = [r.timestamp_s for r in self.dataset.refs]
        if any(t is None for t in own):
            own = [side.timestamps_s.get(s) for s in stems]
        file_ts = None if any(t is None for t in own) else np.asarray(own, dtype=np.float64)
        if file_ts is not None and len(file_ts) > 1 and not np.all(np.diff(file_ts) > 0):
            self._note("dataset timestamps do not increase; using index / fps")
            file_ts = None
        if fps is not None:
            self.fps = float(fps)
        elif side.fps is not None:
            self.fps = side.fps
        elif file_ts is not None and len(file_ts) > 1:
            self.fps = float(1.0 / np.median(np.diff(file_ts)))
        else:
            self.fps = _DEFAULT_DATASET_FPS
        t0 = float(file_ts[0]) if file_ts is not None else 0.0
        if fps is not None or file_ts is None:
            file_ts = t0 + np.arange(len(stems), dtype=np.float64) / self.fps
        self._timestamps_s = file_ts
        # One pass lasts from the first stamp to the last plus one frame period.
        self._pass_s = float(file_ts[-1] - file_ts[0]) + 1.0 / self.fps

    def __len__(self) -> int:
        return len(self.dataset)

    def _skip(self, stem: str, reason: str) -> None:
        s = SkippedFrame(stem, reason)
        self.skipped.append(s)
        log.warning("skipped frame %s: %s", stem, reason)
        if self.on_skip is not None:
            self.on_skip(s)

    def _frames(self) -> Iterator[SourceFrame]:
        n = len(self.dataset)
        wall0: float | None = None
        ts0 = 0.0
        pass_index = 0
        while not self._closed:
            yielded = 0
            for i in range(n):
                if self._closed:
                    return
                stem = self.dataset.refs[i].stem
                try:
                    f = self.dataset.read(i)
                except DatasetError as e:
                    self._skip(stem, str(e))
                    continue
                t = float(self._timestamps_s[i]) + pass_index * self._pass_s
                if self.realtime:
                    now = time.monotonic()
                    if wall0 is None:
                        wall0, ts0 = now, t
                    delay = wall0 + (t - ts0) - now
                    if delay > 0:
                        time.sleep(delay)
                g = self._gravity.get(stem)
                yield SourceFrame(
                    f.stem,
                    f.depth,
                    f.color,
                    f.intrinsics,
                    f.depth_scale,
                    t,
                    None if g is None else g.copy(),
                )
                yielded += 1
            if not self.loop:
                return
            if yielded == 0:
                raise SourceError(
                    f"{self.path}: no readable frame in a whole pass ({len(self.skipped)} skipped)"
                )
            pass_index += 1


# ---------------------------------------------------------------------------- --source


def open_source(spec: str, **kw: Any) -> Source:
    """Open the source named by the CLI's ``--source`` argument.

    ``realsense`` (first camera) | ``realsense:SERIAL`` | ``FILE.bag`` | ``FILE.db3`` |
    ``DATASET_DIR`` | ``FILE.png`` (needs ``intrinsics=``). Keyword arguments go to the
    source's constructor, so one CLI can pass the same set to any source: ``realtime`` is
    taken as ``real_time`` by recordings and ignored by a live camera (always real time);
    ``loop`` / ``intrinsics`` / (for recordings) ``fps`` left at False / None are dropped
    where they do not apply, and set to anything else there are an error.

    # Errors
    :class:`SourceError` for an unknown spec, a missing file or an option that does not
    apply to the source, and whatever the source itself raises.
    """
    s = spec.strip()
    if s.lower() == "realsense" or s.lower().startswith("realsense:"):
        kw.pop("realtime", None)
        _drop_unused(kw, spec, ("loop", "intrinsics"))
        if s.lower() == "realsense":
            return RealSenseSource(**kw)
        serial = s.split(":", 1)[1].strip()
        if not serial:
            raise SourceError("--source realsense:SERIAL needs a serial number after the colon")
        return RealSenseSource(serial=serial, **kw)
    p = Path(s).expanduser()
    if p.suffix.lower() in (".bag", ".db3"):
        if "realtime" in kw:
            kw["real_time"] = kw.pop("realtime")
        _drop_unused(kw, spec, ("loop", "intrinsics", "fps"))
        return RealSenseSource.from_file(p, **kw)
    if p.is_dir() or (p.suffix.lower() == ".png" and p.is_file()):
        return DatasetSource(p, **kw)
    if not p.exists():
        raise SourceError(
            f"--source {spec!r}: no such file or folder (expected realsense, realsense:SERIAL, "
            "FILE.bag, FILE.db3, a dataset folder or FILE.png)"
        )
    raise SourceError(
        f"--source {spec!r}: not a recording (.bag/.db3), dataset folder or depth PNG"
    )


def _drop_unused(kw: dict[str, Any], spec: str, names: tuple[str, ...]) -> None:
    for name in names:
        if name in kw:
            value = kw.pop(name)
            if value not in (None, False):
                raise SourceError(f"{name}={value!r} does not apply to --source {spec}")
