"""Tests for pointgrasp.sources: D435 mode checks, gravity from the accelerometer, dataset
replay (skips, pacing, loops, synth side data) and RealSense playback of a recording made
here with ``rs.software_device`` + ``rs.recorder`` (no camera needed)."""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from pointgrasp.io import Intrinsics, write_depth_png
from pointgrasp.sources import (
    D435_DEPTH_MODES,
    DatasetSource,
    RealSenseSource,
    RealSenseUnavailableError,
    SkippedFrame,
    Source,
    SourceError,
    SourceFrame,
    UnsupportedModeError,
    _AccelFilter,
    gravity_from_accel,
    open_source,
    rotation_from_column_major,
    validate_d435_mode,
)

G_MPS2 = 9.80665


def _rs_or_skip() -> Any:
    """pyrealsense2, or a skip; under CI=true it is a test dependency and must import."""
    if os.environ.get("CI") == "true":
        import pyrealsense2 as rs

        return rs
    return pytest.importorskip(
        "pyrealsense2", reason="pyrealsense2 not installed (pip install 'pointgrasp[realsense]')"
    )


# ---------------------------------------------------------------------------- modes


def test_800x600_is_rejected_with_the_valid_modes_listed() -> None:
    with pytest.raises(UnsupportedModeError) as e:
        validate_d435_mode(800, 600, 30)
    msg = str(e.value)
    assert "800x600" in msg
    for w, h in D435_DEPTH_MODES:
        assert f"{w}x{h}" in msg


def test_848x480_at_30_is_accepted() -> None:
    validate_d435_mode(848, 480, 30)
    validate_d435_mode(848, 480, 30, stream="color")


@pytest.mark.parametrize(
    ("w", "h", "fps", "stream"),
    [
        (1280, 720, 60, "depth"),
        (848, 480, 45, "depth"),
        (480, 270, 30, "color"),
        (848, 480, 90, "color"),
    ],
)
def test_invalid_rates_and_colour_modes_are_rejected(w: int, h: int, fps: int, stream: str) -> None:
    with pytest.raises(UnsupportedModeError):
        validate_d435_mode(w, h, fps, stream=stream)


def test_every_listed_depth_mode_validates() -> None:
    for (w, h), rates in D435_DEPTH_MODES.items():
        for fps in rates:
            validate_d435_mode(w, h, fps)


def test_realsense_source_validates_the_mode_before_touching_the_sdk(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # With the SDK "missing", a bad mode must still be reported as a bad mode: validation runs first.
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(UnsupportedModeError, match="800x600"):
        RealSenseSource(width=800, height=600)
    with pytest.raises(UnsupportedModeError, match="colour"):
        RealSenseSource(width=480, height=270, fps=30)  # a depth mode, but not a colour one
    with pytest.raises(RealSenseUnavailableError, match=r"pip install 'pointgrasp\[realsense\]'"):
        RealSenseSource()


# ---------------------------------------------------------------------------- gravity


def test_gravity_at_rest_points_opposite_the_accelerometer() -> None:
    # Upright camera at rest: the accelerometer reads the table's push, +g up = -y (y is down).
    g = gravity_from_accel([0.0, -G_MPS2, 0.0])
    np.testing.assert_allclose(g, [0.0, 1.0, 0.0], atol=1e-12)


def test_gravity_is_rotated_from_the_imu_into_the_depth_frame() -> None:
    # An IMU mounted rolled 90 deg about z: its +x axis is the camera's +y.
    camera_from_imu = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    accel_imu = [-G_MPS2, 0.0, 0.0]  # "up" along IMU -x = camera -y
    g = gravity_from_accel(accel_imu, camera_from_imu)
    np.testing.assert_allclose(g, [0.0, 1.0, 0.0], atol=1e-12)
    # A pitched camera: down has a forward (+z) component; the result stays a unit vector.
    pitch = math.radians(25)
    g = gravity_from_accel(
        1.03 * np.array([0.0, -G_MPS2 * math.cos(pitch), -G_MPS2 * math.sin(pitch)])
    )
    np.testing.assert_allclose(g, [0.0, math.cos(pitch), math.sin(pitch)], atol=1e-12)


def test_rotation_from_column_major_matches_librealsense_convention() -> None:
    # rs2_transform_point_to_point: to[0] = r[0]*x + r[3]*y + r[6]*z, i.e. column-major.
    r = rotation_from_column_major([0, 1, 0, -1, 0, 0, 0, 0, 1])
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0])


def test_rotation_convention_agrees_with_the_sdk() -> None:
    rs = _rs_or_skip()
    ext = rs.extrinsics()
    ext.rotation = [0.36, 0.48, -0.8, -0.8, 0.6, 0.0, 0.48, 0.64, 0.6]  # a proper rotation
    ext.translation = [0.0, 0.0, 0.0]
    p = [0.3, -1.2, 2.5]
    np.testing.assert_allclose(
        rotation_from_column_major(ext.rotation) @ p,
        rs.rs2_transform_point_to_point(ext, p),
        atol=1e-6,
    )


@pytest.mark.parametrize(
    ("accel", "rotation"),
    [
        ([0.0, 0.0, 0.0], None),
        ([0.1, 0.2, 0.1], None),
        ([np.nan, 1.0, 0.0], None),
        ([0.0, -9.8, 0.0], np.zeros((3, 3))),
    ],
)
def test_gravity_rejects_readings_without_a_direction(accel: list[float], rotation: Any) -> None:
    with pytest.raises(ValueError):
        gravity_from_accel(accel, rotation)


def test_accel_filter_low_passes_toward_the_steady_reading() -> None:
    f = _AccelFilter(time_constant_s=0.1)
    assert f.value() is None
    f.update(0.0, (0.0, -20.0, 0.0))  # a jolt first
    for k in range(1, 126):  # 0.5 s of 250 Hz samples at rest = 5 time constants
        f.update(k / 250, (0.0, -G_MPS2, 0.0))
    v = f.value()
    assert v is not None
    assert abs(v[1] + G_MPS2) < 0.1
    assert abs(v[1] + G_MPS2) > 1e-4  # still remembers the jolt a little: it is a filter


# ---------------------------------------------------------------------------- datasets

INTR = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)


def _depth(i: int) -> np.ndarray:
    v = np.arange(INTR.height)[:, None] * np.ones((1, INTR.width), dtype=np.int64)
    d = (500 + 3 * v + i).astype(np.uint16)
    d[5:10, 8:16] = 420  # a box on the tilted table
    d[0, 0] = 0  # no data
    return d


def _open3d_folder(root: Path, n: int, *, corrupt: tuple[int, ...] = ()) -> Path:
    (root / "depth").mkdir(parents=True)
    INTR.to_open3d_json(root / "camera_intrinsic.json")
    for i in range(n):
        p = root / "depth" / f"{i:06d}.png"
        if i in corrupt:
            p.write_bytes(b"\x89PNG\r\n\x1a\n this is not a png")
        else:
            write_depth_png(p, _depth(i))
    return root


def test_dataset_source_reads_frames_and_reports_a_corrupt_one(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 5, corrupt=(2,))
    seen: list[SkippedFrame] = []
    with DatasetSource(root, on_skip=seen.append) as src:
        frames = list(src)
    assert [f.stem for f in frames] == ["000000", "000001", "000003", "000004"]
    assert [s.stem for s in src.skipped] == ["000002"] == [s.stem for s in seen]
    assert "000002.png" in src.skipped[0].reason
    for f in frames:
        assert isinstance(f, SourceFrame)
        np.testing.assert_array_equal(f.depth, _depth(int(f.stem)))
        assert f.depth.dtype == np.uint16
        assert f.intrinsics == INTR
        assert f.depth_scale == 1000.0
        assert f.gravity is None
    assert src.fps == 30.0
    # No timestamps in an Open3D folder: index / fps, and the skipped frame keeps its slot.
    np.testing.assert_allclose([f.timestamp_s for f in frames], [0, 1 / 30, 3 / 30, 4 / 30])


def test_dataset_source_reads_synth_gravity_timestamps_and_fps(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "synth", 4)
    down = [[0.0, 0.8, 0.6], [0.0, 2.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.6, -0.8]]
    frames_gt: list[dict[str, Any]] = [
        {
            "stem": "000000",
            "timestamp_s": 10.0,
            "down_cam": down[0],
            "gravity_cam_mps2": [0, -9.8, 0],
        },
        {"stem": "000001", "timestamp_s": 10.05, "gravity_down": down[1]},
        {"stem": "000002", "timestamp_s": 10.1, "gravity": down[2]},
        # Only the accelerometer-at-rest reading (docs/dataset.md: +g pointing up).
        {"stem": "000003", "timestamp_s": 10.15, "gravity_cam_mps2": [0.0, -5.886, 7.848]},
    ]
    gt = {"sequence": {"kind": "approach", "fps": 20.0}, "frames": frames_gt}
    (root / "groundtruth.json").write_text(json.dumps(gt))
    src = DatasetSource(root)
    frames = list(src)
    assert src.fps == 20.0
    np.testing.assert_allclose([f.timestamp_s for f in frames], [10.0, 10.05, 10.1, 10.15])
    for f, d in zip(frames, down):
        assert f.gravity is not None
        np.testing.assert_allclose(f.gravity, np.asarray(d) / np.linalg.norm(d))


def test_dataset_source_tolerates_a_broken_groundtruth(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 2)
    (root / "groundtruth.json").write_text("{ not json")
    src = DatasetSource(root)
    assert len(list(src)) == 2
    assert any("groundtruth.json" in n for n in src.notes)


def test_dataset_source_reads_gravity_jsonl(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 2)
    (root / "gravity.jsonl").write_text(
        json.dumps({"frame": "000001", "gravity": [0, 0, 3]}) + "\n"
    )
    frames = list(DatasetSource(root))
    assert frames[0].gravity is None
    np.testing.assert_allclose(frames[1].gravity, [0, 0, 1])


def test_explicit_fps_overrides_dataset_timestamps(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 3)
    gt = {"frames": [{"stem": f"{i:06d}", "timestamp_s": 5.0 + 0.1 * i} for i in range(3)]}
    (root / "groundtruth.json").write_text(json.dumps(gt))
    src = DatasetSource(root, fps=50.0)
    assert src.fps == 50.0
    np.testing.assert_allclose([f.timestamp_s for f in src], [5.0, 5.02, 5.04])


def _tum_folder(root: Path, depth_dir: str) -> Path:
    (root / depth_dir).mkdir(parents=True)
    INTR.to_open3d_json(root / "camera_intrinsic.json")
    lines = []
    for i, t in enumerate((1305031102.160407, 1305031102.194330)):
        write_depth_png(root / depth_dir / f"{t:.6f}.png", _depth(i))
        lines.append(f"{t:.6f} {depth_dir}/{t:.6f}.png")
    (root / "depth.txt").write_text("# depth maps\n" + "\n".join(lines) + "\n")
    return root


def _check_tum(root: Path) -> None:
    src = DatasetSource(root)
    frames = list(src)
    assert [f.depth_scale for f in frames] == [5000.0, 5000.0]
    np.testing.assert_allclose(
        [f.timestamp_s for f in frames], [1305031102.160407, 1305031102.194330]
    )
    assert src.fps == pytest.approx(1 / 0.033923, rel=1e-3)


def test_tum_timestamps_and_scale(tmp_path: Path) -> None:
    _check_tum(_tum_folder(tmp_path / "tum", "depth_maps"))


def test_tum_with_its_real_depth_folder(tmp_path: Path) -> None:
    _check_tum(_tum_folder(tmp_path / "tum", "depth"))


def test_realtime_pacing_honours_timestamps(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 4)
    src = DatasetSource(root, realtime=True, fps=10.0)  # 0.3 s from first to last frame
    t_wall = []
    t_frame = []
    for f in src:
        t_wall.append(time.monotonic())
        t_frame.append(f.timestamp_s)
    rel_wall = np.asarray(t_wall) - t_wall[0]
    rel_frame = np.asarray(t_frame) - t_frame[0]
    np.testing.assert_allclose(rel_frame, [0.0, 0.1, 0.2, 0.3])
    assert np.all(rel_wall >= rel_frame - 0.005), rel_wall  # never early
    assert np.all(rel_wall <= rel_frame + 0.08), rel_wall  # not much late either


def test_as_fast_as_possible_does_not_sleep(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 4)
    t0 = time.monotonic()
    assert len(list(DatasetSource(root, fps=2.0))) == 4  # 1.5 s of stream time
    assert time.monotonic() - t0 < 0.5


def test_loop_keeps_timestamps_increasing(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 3)
    with DatasetSource(root, loop=True) as src:
        frames = [next(src) for _ in range(8)]
    assert [f.stem for f in frames][:4] == ["000000", "000001", "000002", "000000"]
    assert np.all(np.diff([f.timestamp_s for f in frames]) > 0)
    assert src.closed
    with pytest.raises(StopIteration):
        next(src)


def test_loop_over_unreadable_frames_fails_instead_of_spinning(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 2, corrupt=(0, 1))
    with pytest.raises(SourceError, match="no readable frame"):
        list(DatasetSource(root, loop=True))
    assert list(DatasetSource(root)) == []  # without loop: nothing, and two skips reported


def test_single_png_needs_intrinsics(tmp_path: Path) -> None:
    p = tmp_path / "one.png"
    write_depth_png(p, _depth(0))
    with pytest.raises(SourceError, match="intrinsics"):
        open_source(str(p))
    (f,) = list(open_source(str(p), intrinsics=INTR))
    np.testing.assert_array_equal(f.depth, _depth(0))


def test_open_source_parses_specs(tmp_path: Path) -> None:
    root = _open3d_folder(tmp_path / "ds", 1)
    assert isinstance(open_source(str(root)), DatasetSource)
    assert isinstance(open_source(str(root), realtime=True, loop=True), DatasetSource)
    with pytest.raises(SourceError, match="no such"):
        open_source(str(tmp_path / "missing"))
    with pytest.raises(SourceError, match="no such recording"):
        open_source(str(tmp_path / "missing.db3"))
    with pytest.raises(SourceError, match="serial"):
        open_source("realsense:")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(SourceError, match="not a recording"):
        open_source(str(tmp_path / "notes.txt"))


# ---------------------------------------------------------------------------- RealSense playback

REC_W, REC_H, REC_FPS, REC_N = 64, 48, 30, 12
DEPTH_INTR = (50.0, 50.0, 31.5, 23.5)  # fx, fy, ppx, ppy
COLOR_INTR = (60.0, 60.0, 31.5, 23.5)  # a longer lens: aligned depth must take these
PITCH_RAD = math.radians(20)
# The D435i at rest reads +g UP; pitched down by 20 deg, "up" is -y and -z in the camera.
ACCEL_REST_MPS2 = (0.0, -G_MPS2 * math.cos(PITCH_RAD), -G_MPS2 * math.sin(PITCH_RAD))
T0_MS = 5000.0


def _rec_depth(i: int) -> np.ndarray:
    v = np.arange(REC_H)[:, None] * np.ones((1, REC_W), dtype=np.int64)
    d = (450 + 2 * v + i).astype(np.uint16)  # a table tilted away from the camera
    d[16:32, 20:44] = 400  # a box standing on it
    d[0:2, 0:6] = 0  # a hole: no data
    return d


def _rec_color(i: int) -> np.ndarray:
    c = np.zeros((REC_H, REC_W, 3), np.uint8)
    c[..., 0] = i  # which frame: checks that depth and colour stay paired
    c[..., 1] = np.arange(REC_W, dtype=np.uint8)[None, :]
    c[..., 2] = 200
    return c


def _rs_intrinsics(rs: Any, fx: float, fy: float, ppx: float, ppy: float) -> Any:
    i = rs.intrinsics()
    i.width, i.height = REC_W, REC_H
    i.fx, i.fy, i.ppx, i.ppy = fx, fy, ppx, ppy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _record(rs: Any, path: Path) -> None:
    """Write a depth + colour + accel recording with a software device (API as in
    librealsense's wrappers/python/examples/align-with-software-device.py and its
    unit-tests "Record software-device")."""
    dev = rs.software_device()
    depth_sensor = dev.add_sensor("Depth")
    depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)  # makes it a depth sensor
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = rs.stream.depth, 0, 1
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = REC_W, REC_H, REC_FPS, 2, rs.format.z16
    vs.intrinsics = _rs_intrinsics(rs, *DEPTH_INTR)
    depth_profile = depth_sensor.add_video_stream(vs)

    color_sensor = dev.add_sensor("Color")
    cs = rs.video_stream()
    cs.type, cs.index, cs.uid = rs.stream.color, 0, 2
    cs.width, cs.height, cs.fps, cs.bpp, cs.fmt = REC_W, REC_H, REC_FPS, 3, rs.format.rgb8
    cs.intrinsics = _rs_intrinsics(rs, *COLOR_INTR)
    color_profile = color_sensor.add_video_stream(cs)

    motion_sensor = dev.add_sensor("Motion Module")
    mi = rs.motion_device_intrinsic()
    mi.data = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    mi.noise_variances = [0.0, 0.0, 0.0]
    mi.bias_variances = [0.0, 0.0, 0.0]
    ms = rs.motion_stream()
    ms.type, ms.index, ms.uid, ms.fps, ms.fmt = rs.stream.accel, 0, 3, 63, rs.format.motion_xyz32f
    ms.intrinsics = mi
    accel_profile = motion_sensor.add_motion_stream(ms)

    identity = rs.extrinsics()
    identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]  # the default is all zeros
    identity.translation = [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(color_profile, identity)
    accel_profile.register_extrinsics_to(
        depth_profile, identity
    )  # not written: see docs/sources.md

    recorder = rs.recorder(str(path), dev)
    streams = [
        (depth_sensor, depth_profile),
        (color_sensor, color_profile),
        (motion_sensor, accel_profile),
    ]
    for sensor, profile in streams:
        sensor.open(profile)
        sensor.start(lambda f: None)
    accel_n = 0
    for i in range(REC_N):
        t_ms = T0_MS + i * 1000.0 / REC_FPS
        for k in range(2):  # ~63 Hz: two samples per 30 fps frame, just before it
            v = rs.vector()
            v.x, v.y, v.z = ACCEL_REST_MPS2
            m = rs.software_motion_frame()
            m.data, m.timestamp, m.frame_number = v, t_ms - 16.0 + 8.0 * k, accel_n
            m.domain, m.profile = (
                rs.timestamp_domain.hardware_clock,
                accel_profile.as_motion_stream_profile(),
            )
            motion_sensor.on_motion_frame(m)
            accel_n += 1
        f = rs.software_video_frame()
        f.pixels, f.bpp, f.stride = _rec_depth(i), 2, REC_W * 2
        f.timestamp, f.frame_number, f.domain = t_ms, i, rs.timestamp_domain.hardware_clock
        f.profile, f.depth_units = depth_profile.as_video_stream_profile(), 0.001
        depth_sensor.on_video_frame(f)
        c = rs.software_video_frame()
        c.pixels, c.bpp, c.stride = _rec_color(i), 3, REC_W * 3
        c.timestamp, c.frame_number, c.domain = t_ms + 1.0, i, rs.timestamp_domain.hardware_clock
        c.profile = color_profile.as_video_stream_profile()
        color_sensor.on_video_frame(c)
    for sensor, _ in streams:
        sensor.stop()
        sensor.close()
    recorder.pause()
    del recorder  # the file is finished when the recorder goes away


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rs = _rs_or_skip()
    path = tmp_path_factory.mktemp("rec") / "synthetic.db3"
    _record(rs, path)
    assert path.stat().st_size > 0
    return path


def _play(path: Path, **kw: Any) -> tuple[list[SourceFrame], RealSenseSource, float]:
    t0 = time.monotonic()
    with RealSenseSource.from_file(path, **kw) as src:
        frames = list(src)
    return frames, src, time.monotonic() - t0


def test_playback_round_trips_depth_colour_intrinsics_scale_timestamps(recording: Path) -> None:
    frames, src, elapsed_s = _play(recording, align_to_color=False)
    assert len(frames) == REC_N
    assert elapsed_s < 5.0  # the end of the file ends the loop; no hang
    assert src.fps == REC_FPS
    assert src.depth_scale == 1000.0
    fx, fy, ppx, ppy = DEPTH_INTR
    assert src.intrinsics == Intrinsics(REC_W, REC_H, fx, fy, ppx, ppy)
    for i, f in enumerate(frames):
        assert f.stem == f"{i:06d}"
        assert f.depth.dtype == np.uint16
        np.testing.assert_array_equal(f.depth, _rec_depth(i))
        assert f.color is not None
        np.testing.assert_array_equal(f.color, _rec_color(i))  # paired with its own colour frame
        assert f.intrinsics == src.intrinsics
        assert f.depth_scale == 1000.0
        assert f.timestamp_s == pytest.approx((T0_MS + i * 1000.0 / REC_FPS) / 1000.0, abs=1e-6)
    assert np.all(np.diff([f.timestamp_s for f in frames]) > 0)


def test_playback_gravity_from_the_recorded_accelerometer(recording: Path) -> None:
    frames, src, _ = _play(recording, align_to_color=False)
    with_gravity = [f for f in frames if f.gravity is not None]
    # The accel sensor delivers on its own SDK thread: the very first frame may beat its sample.
    assert len(with_gravity) >= REC_N - 2
    assert frames[-1].gravity is not None
    expected = [0.0, math.cos(PITCH_RAD), math.sin(PITCH_RAD)]
    for f in with_gravity:
        np.testing.assert_allclose(f.gravity, expected, atol=1e-5)
    # A software device's recording carries no motion extrinsics; the source says so.
    assert src.camera_from_imu is not None
    assert any("extrinsics" in n for n in src.notes)


def test_aligned_playback_takes_the_colour_camera(recording: Path) -> None:
    frames, src, _ = _play(recording)  # align_to_color=True by default
    assert len(frames) == REC_N
    fx, fy, ppx, ppy = COLOR_INTR
    assert src.intrinsics == Intrinsics(REC_W, REC_H, fx, fy, ppx, ppy)
    for i, f in enumerate(frames):
        assert f.intrinsics == src.intrinsics
        assert f.color is not None and f.color.shape[:2] == f.depth.shape
        np.testing.assert_array_equal(f.color, _rec_color(i))
        # The box (400 mm, fronto-parallel) keeps its depth and grows by 60/50 about the centre.
        assert f.depth[23, 31] == 400
        valid = f.depth[f.depth > 0]
        assert valid.size > 0.8 * f.depth.size
        assert valid.min() >= 400 and valid.max() <= _rec_depth(i).max()


def test_close_mid_playback_does_not_hang(recording: Path) -> None:
    t0 = time.monotonic()
    src = RealSenseSource.from_file(recording, align_to_color=False)
    first = [next(src), next(src)]
    src.close()
    src.close()  # idempotent
    assert time.monotonic() - t0 < 5.0
    assert [f.stem for f in first] == ["000000", "000001"]
    with pytest.raises(StopIteration):
        next(src)


def test_open_source_dispatches_recordings(recording: Path) -> None:
    with open_source(str(recording), realtime=False, align_to_color=False, enable_imu=False) as src:
        assert isinstance(src, RealSenseSource)
        frames = list(src)
    assert len(frames) == REC_N
    assert all(f.gravity is None for f in frames)
    # The CLI passes one option set to every source: defaults are dropped, the rest refused.
    with open_source(str(recording), loop=False, intrinsics=None, fps=None) as src:
        assert isinstance(src, RealSenseSource)
    with pytest.raises(SourceError, match="does not apply"):
        open_source(str(recording), loop=True)


def test_no_device_connected_is_a_source_error() -> None:
    rs = _rs_or_skip()
    if len(rs.context().query_devices()) > 0:
        pytest.skip("a RealSense device is attached")
    with pytest.raises(SourceError, match="no RealSense device connected"):
        RealSenseSource()
    with pytest.raises(SourceError, match="no RealSense device connected"):
        open_source("realsense:123456789")
    with pytest.raises(SourceError, match="no RealSense device connected"):
        open_source("realsense", realtime=True, loop=False)  # CLI options a camera ignores


@pytest.mark.hardware
def test_live_camera_streams_848x480() -> None:
    rs = _rs_or_skip()
    if len(rs.context().query_devices()) == 0:
        pytest.skip("no RealSense device attached")
    with RealSenseSource(width=848, height=480, fps=30) as src:
        frames = [next(src) for _ in range(30)]
    assert src.fps == 30.0
    assert src.depth_scale == 1000.0  # the D435 default, 1 mm
    for f in frames:
        assert f.depth.shape == (f.intrinsics.height, f.intrinsics.width)
        assert f.color is not None and f.color.shape[:2] == f.depth.shape
    assert np.all(np.diff([f.timestamp_s for f in frames]) > 0)
    if src.camera_from_imu is not None:  # a D435i
        g = frames[-1].gravity
        assert g is not None and abs(np.linalg.norm(g) - 1.0) < 1e-9


class _FakeFrame:
    def __init__(self, number: int) -> None:
        self.number = number

    def __bool__(self) -> bool:
        return True

    def get_frame_number(self) -> int:
        return self.number

    def get_timestamp(self) -> float:
        return 1000.0 * self.number / 30


class _DepthFrozenPipe:
    """Depth frames 1 and 2, then the depth stream freezes at 2 while colour goes on:
    the SDK's syncer pairs every new colour frame with the last depth frame."""

    def __init__(self) -> None:
        self.calls = 0

    def try_wait_for_frames(self, timeout_ms: int) -> tuple[bool, Any]:
        self.calls += 1
        time.sleep(1 / 60)
        depth, color = _FakeFrame(min(self.calls, 2)), _FakeFrame(self.calls)
        return True, SimpleNamespace(get_depth_frame=lambda: depth, get_color_frame=lambda: color)


def test_a_depth_stream_that_freezes_while_colour_goes_on_times_out() -> None:
    """Framesets keep coming, but none with a new depth frame: the loop would get no
    frame and stop feeding the glove's liveness. It must end in the documented
    SourceError, not block for ever."""
    src = RealSenseSource.__new__(RealSenseSource)
    Source.__init__(src)
    src._setup(False, False, 0.1, 0.5)  # align, imu, gravity time constant, frame timeout
    src._pipe, src._playback, src._rs = _DepthFrozenPipe(), None, None
    src._with_color, src._pair_tolerance_ms = True, 500 / 30
    src._to_frame = lambda frameset: frameset.get_depth_frame().get_frame_number()
    got: list[Any] = []
    errors: list[str] = []

    def consume() -> None:
        try:
            got.extend(src)
        except SourceError as e:
            errors.append(str(e))

    reader = threading.Thread(target=consume, daemon=True)
    reader.start()
    reader.join(3.0)
    src._closed = True  # ends a loop that is still blocked
    assert not reader.is_alive(), "blocked past frame_timeout_s"
    assert got == [1, 2]
    assert len(errors) == 1 and "no new depth frame" in errors[0]


class _ScriptedPipe:
    """Framesets (depth, colour) in the order the SDK's syncer hands them out."""

    def __init__(self, pairs: list[tuple[int, int]]) -> None:
        self.pairs = pairs

    def try_wait_for_frames(self, timeout_ms: int) -> tuple[bool, Any]:
        if not self.pairs:
            time.sleep(timeout_ms / 1000)
            return False, None
        depth, color = (_FakeFrame(n) for n in self.pairs.pop(0))
        return True, SimpleNamespace(get_depth_frame=lambda: depth, get_color_frame=lambda: color)


def test_a_slow_consumer_is_not_taken_for_a_frozen_camera() -> None:
    """The time the loop spends on a frame is not camera silence: one iteration longer
    than frame_timeout_s, then the same depth frame with newer colour, then new ones."""
    src = RealSenseSource.__new__(RealSenseSource)
    Source.__init__(src)
    src._setup(False, False, 0.1, 0.3)
    src._pipe = _ScriptedPipe([(1, 1), (1, 2), (2, 2), (3, 3)])
    src._playback, src._rs = None, None
    src._with_color, src._pair_tolerance_ms = True, 500 / 30
    src._to_frame = lambda frameset: frameset.get_depth_frame().get_frame_number()
    got = []
    for number in src:
        got.append(number)
        if number == 1:
            time.sleep(0.4)  # one slow frame of the loop
        if len(got) == 3:
            break
    assert got == [1, 2, 3]
