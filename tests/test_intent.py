"""Tests for :mod:`pointgrasp.intent` on synthetic detection sequences.

A small simulator stands in for the renderer and the detector: objects sit on a table
(world frame: metres, z up, table z = 0); a camera pose (position, camera_from_world
rotation) gives each object's camera-frame centroid and grasp points (x right, y down,
z forward), with ±3 mm uniform jitter, missed detections, a field of view and the
table plane in the camera frame. Every scenario is seeded, so failures reproduce.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from detections import cylinder_detection
from pointgrasp.intent import (
    IntentConfig,
    IntentDetector,
    IntentEvent,
    IntentState,
    motor_command_for_width,
)
from pointgrasp.results import FrameResult, ObjectResult, OrientedBox

FPS = 30.0
DT_S = 1.0 / FPS
UP_W = np.array([0.0, 0.0, 1.0])
GRAVITY_MPS2 = 9.81
#: The approach direction: 45° down, toward +y in the world.
FORWARD_W = np.array([0.0, 1.0, -1.0]) / math.sqrt(2.0)

Vec3 = npt.NDArray[np.float64]


def unit(v: npt.ArrayLike) -> Vec3:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def look_rotation(forward_w: npt.ArrayLike, roll_rad: float = 0.0) -> npt.NDArray[np.float64]:
    """camera_from_world rotation: rows are the camera x (right), y (down), z (forward)."""
    z = unit(forward_w)
    down = -UP_W
    y = unit(down - (down @ z) * z)
    x = np.cross(y, z)
    if roll_rad:
        c, s = math.cos(roll_rad), math.sin(roll_rad)
        x, y = c * x + s * y, -s * x + c * y
    return np.stack([x, y, z])


def rot_z(angle_rad: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class WorldObject:
    grasp_center_w: Vec3
    width_m: float = 0.06
    axis_w: Vec3 = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))


X = WorldObject(np.array([0.0, 0.0, 0.04]), 0.06)
D1 = WorldObject(np.array([0.12, 0.02, 0.04]), 0.07)
D2 = WorldObject(np.array([-0.10, 0.08, 0.05]), 0.05, np.array([0.0, 1.0, 0.0]))


@dataclass
class Scene:
    """Turns camera poses into FrameResults, like the detector would."""

    seed: int = 0
    jitter_m: float = 0.003
    miss_prob: float = 0.1
    plane_noise_rad: float = 0.003
    plane_noise_m: float = 0.001
    min_depth_m: float = 0.12
    n: int = 0
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def _jit(self, shape: tuple[int, ...] = (3,)) -> npt.NDArray[np.float64]:
        return self.rng.uniform(-self.jitter_m, self.jitter_m, size=shape)

    def _object(self, i: int, gc_c: Vec3, axis_c: Vec3, width_m: float) -> ObjectResult:
        half = 0.5 * width_m * axis_c
        gp = np.stack([gc_c - half, gc_c + half]) + self._jit((2, 3))
        if self.rng.random() < 0.5:  # the detector's axis sign is arbitrary
            gp = gp[::-1].copy()
        c = gc_c + self._jit()
        return ObjectResult(
            id=i,
            mode="simple",
            shape="cylinder",
            centroid=c,
            grasp_points=gp,
            width=float(width_m + self.rng.uniform(-self.jitter_m, self.jitter_m)),
            axis=unit(gp[1] - gp[0]),
            box=OrientedBox(c.copy(), np.array([width_m, width_m, 0.08]), np.eye(3)),
            n_points=800,
            confidence=0.9,
            truncated=False,
        )

    def observe(
        self,
        objects: Sequence[WorldObject],
        cam_pos_w: Vec3,
        cam_from_world: npt.NDArray[np.float64],
        *,
        plane_visible: bool = True,
        extra_c: Sequence[tuple[Vec3, float]] = (),
        miss_prob: float | None = None,
    ) -> FrameResult:
        """One frame; ``extra_c`` adds camera-frame (grasp centre, width) detections."""
        miss = self.miss_prob if miss_prob is None else miss_prob
        R = cam_from_world
        dets: list[ObjectResult] = []
        items = [(R @ (o.grasp_center_w - cam_pos_w), R @ o.axis_w, o.width_m) for o in objects]
        items += [
            (np.asarray(p, dtype=np.float64), np.array([1.0, 0.0, 0.0]), w) for p, w in extra_c
        ]
        for gc_c, axis_c, w in items:
            in_view = (
                gc_c[2] > self.min_depth_m
                and abs(gc_c[0]) < 0.9 * gc_c[2]
                and abs(gc_c[1]) < 0.6 * gc_c[2]
            )
            if in_view and self.rng.random() >= miss:
                dets.append(self._object(len(dets), gc_c, axis_c, w))
        plane = None
        if plane_visible:
            n = R @ UP_W
            tilt = self.rng.normal(0.0, self.plane_noise_rad, size=3)
            n = unit(n + tilt)
            d = float(UP_W @ cam_pos_w) + self.rng.normal(0.0, self.plane_noise_m)
            plane = np.array([*n, d])
        self.n += 1
        return FrameResult(f"{self.n:06d}", plane, dets, {})

    def gravity(self, cam_from_world: npt.NDArray[np.float64]) -> Vec3:
        return cam_from_world @ np.array([0.0, 0.0, -GRAVITY_MPS2]) + self.rng.normal(0, 0.05, 3)


def approach_distance_m(t: float, *, hover_s: float = 4.0) -> float:
    """Camera-to-X distance along the optical axis: 0.6 → 0.25 in 2.5 s, hover, → 0.15."""
    if t < 2.5:
        return 0.6 - (0.6 - 0.25) * t / 2.5
    if t < 2.5 + hover_s:
        return 0.25 + 0.005 * math.sin(2 * math.pi * 0.7 * t)
    return max(0.15, 0.25 - 0.1 * (t - 2.5 - hover_s))


def approach_pose(t: float, *, hover_s: float = 4.0) -> tuple[Vec3, npt.NDArray[np.float64]]:
    s = approach_distance_m(t, hover_s=hover_s)
    sway = np.array([0.01 * math.sin(2 * math.pi * 0.5 * t), 0.0, 0.0])  # ⟂ FORWARD_W
    return X.grasp_center_w - s * FORWARD_W + sway, look_rotation(FORWARD_W)


def first_time_within_reach(reach_m: float, *, hover_s: float = 4.0, noise_m: float = 0.0) -> float:
    """First frame time at which X is within ``reach_m`` (+ ``noise_m``: the earliest a
    detector seeing ±3 mm jitter could believe it) along the optical axis."""
    return next(
        t for t in frame_times(1e9) if approach_distance_m(t, hover_s=hover_s) <= reach_m + noise_m
    )


def frame_times(t_end_s: float, t_start_s: float = 0.0) -> Iterable[float]:
    k = 0
    while (t := t_start_s + k * DT_S) < t_end_s:
        yield t
        k += 1


def of(events: Iterable[IntentEvent], kind: str) -> list[IntentEvent]:
    return [e for e in events if e.event == kind]


def run_approach(
    det: IntentDetector, scene: Scene, *, t_end_s: float = 8.0, hover_s: float = 4.0
) -> list[IntentEvent]:
    events: list[IntentEvent] = []
    for t in frame_times(t_end_s):
        pos, R = approach_pose(t, hover_s=hover_s)
        events += det.update(scene.observe([X, D1, D2], pos, R), t, scene.gravity(R))
    return events


# --------------------------------------------------------------------------- approach → grasp


@pytest.mark.parametrize("seed", range(5))
def test_approach_triggers_exactly_one_grasp_on_x_after_dwell(seed: int) -> None:
    cfg = IntentConfig()
    det = IntentDetector(cfg)
    scene = Scene(seed)
    events: list[IntentEvent] = []
    grasp_pose = None
    for t in frame_times(9.0):
        pos, R = approach_pose(t)
        new = det.update(scene.observe([X, D1, D2], pos, R), t, scene.gravity(R))
        if of(new, "grasp"):
            grasp_pose = (pos, R)
        events += new
    grasps = of(events, "grasp")
    assert len(grasps) == 1, [e.to_json() for e in events]
    g = grasps[0]
    assert det.state is IntentState.HOLDING
    assert det.dwell_progress == 1.0
    # On X: the grasp centroid is X's camera-frame position at that moment.
    assert grasp_pose is not None
    x_c = grasp_pose[1] @ (X.grasp_center_w - grasp_pose[0])
    assert g.centroid is not None
    assert np.linalg.norm(np.asarray(g.centroid) - x_c) < 0.02
    # Timing: never before the dwell after X came within reach, and not much after.
    t_reach = first_time_within_reach(cfg.reach_m)
    t_reach_earliest = first_time_within_reach(cfg.reach_m, noise_m=0.005)
    assert g.t >= t_reach_earliest + cfg.dwell_s - 1e-9
    assert g.t <= t_reach + cfg.dwell_s + 0.5
    # The target event for that track came first, a dwell earlier.
    acquired = [e for e in of(events, "target") if e.track == g.track]
    assert acquired and g.t - acquired[-1].t >= cfg.dwell_s
    # Glove parameters follow X's 6 cm width: 1 - (0.06 - 0.01) / 0.10 = 0.5.
    assert g.width is not None and abs(g.width - X.width_m) < 0.004
    assert g.motor_targets is not None and g.current_limits_ma is not None
    assert abs(g.motor_targets["flexion"] - 0.5) < 0.05
    assert g.motor_targets["extension"] == pytest.approx(1.0 - g.motor_targets["flexion"])
    assert g.current_limits_ma == {"flexion": 600.0, "extension": 300.0}
    assert g.grasp_points is not None
    gp = np.asarray(g.grasp_points)
    assert abs(np.linalg.norm(gp[1] - gp[0]) - X.width_m) < 0.006  # points not averaged away
    assert g.detail["observed_fraction"] >= cfg.min_observed_fraction


def test_grasp_event_json_line() -> None:
    det = IntentDetector()
    events = run_approach(det, Scene(1))
    for e in events:
        line = json.dumps(e.to_json(), allow_nan=False)
        assert json.loads(line)["event"] == e.event
    g = of(events, "grasp")[0].to_json()
    assert set(g) >= {"t", "frame", "event", "track", "centroid", "width", "grasp_points"}
    assert set(g) >= {"motor_targets", "current_limits_ma", "dwell_s", "observed_fraction"}
    assert isinstance(g["frame"], str) and len(g["centroid"]) == 3
    assert len(g["grasp_points"]) == 2 and all(len(p) == 3 for p in g["grasp_points"])
    assert g["event"] == "grasp" and isinstance(g["track"], int)
    assert 0.0 <= g["motor_targets"]["flexion"] <= 1.0


def test_dwell_progress_rises_to_one() -> None:
    det = IntentDetector()
    scene = Scene(2)
    seen = []
    for t in frame_times(7.0):
        pos, R = approach_pose(t)
        det.update(scene.observe([X, D1, D2], pos, R), t)
        seen.append((det.state, det.dwell_progress))
    assert seen[0] == (IntentState.IDLE, 0.0)
    tracking = [p for s, p in seen if s is IntentState.TRACKING_TARGET]
    assert tracking and tracking == sorted(tracking) and tracking[-1] > 0.95
    assert seen[-1] == (IntentState.HOLDING, 1.0)


def test_hover_beyond_reach_never_grasps() -> None:
    det = IntentDetector()
    scene = Scene(3)
    events: list[IntentEvent] = []
    R = look_rotation(FORWARD_W)
    for t in frame_times(8.0):
        pos = X.grasp_center_w - 0.36 * FORWARD_W  # 36 cm: steady, but out of reach
        events += det.update(scene.observe([X, D1, D2], pos, R), t)
    assert of(events, "grasp") == [] and of(events, "target") == []


def test_too_few_observed_frames_block_the_grasp() -> None:
    """The target must be seen in >= 80 % of the dwell's frames, not just at its ends."""

    def run(keep_every: int) -> list[IntentEvent]:
        det = IntentDetector()
        scene = Scene(4, miss_prob=0.0)
        R = look_rotation(FORWARD_W)
        pos = X.grasp_center_w - 0.25 * FORWARD_W
        events: list[IntentEvent] = []
        for k, t in enumerate(frame_times(6.0)):
            # X is missed in one frame out of every `keep_every`.
            objs = [D1, D2] if k % keep_every == keep_every - 1 else [X, D1, D2]
            events += det.update(scene.observe(objs, pos, R), t)
        return events

    assert of(run(4), "grasp") == []  # seen in 75 % of frames
    assert len(of(run(10), "grasp")) == 1  # seen in 90 % of frames


# --------------------------------------------------------------------------- pass-by


@pytest.mark.parametrize("speed_mps", [0.05, 0.15, 0.4])
@pytest.mark.parametrize("seed", range(3))
def test_lateral_sweep_across_objects_never_grasps(speed_mps: float, seed: int) -> None:
    det = IntentDetector()
    scene = Scene(seed)
    R = look_rotation(FORWARD_W)
    base = X.grasp_center_w - 0.25 * FORWARD_W
    events: list[IntentEvent] = []
    x0, x1 = -0.35, 0.35
    for t in frame_times((x1 - x0) / speed_mps):
        pos = base + np.array([x0 + speed_mps * t, 0.0, 0.0])
        events += det.update(scene.observe([X, D1, D2], pos, R), t)
    assert of(events, "grasp") == []
    assert of(events, "target"), "the sweep should pass objects through the target zone"


@pytest.mark.parametrize("seed", range(3))
def test_panning_across_objects_never_grasps(seed: int) -> None:
    det = IntentDetector()
    scene = Scene(seed)
    pos = X.grasp_center_w - 0.25 * FORWARD_W
    rate_rad_s = math.radians(25.0)
    events: list[IntentEvent] = []
    for t in frame_times(2 * math.radians(45.0) / rate_rad_s):
        yaw = -math.radians(45.0) + rate_rad_s * t
        R = look_rotation(rot_z(yaw) @ FORWARD_W)
        events += det.update(scene.observe([X, D1, D2], pos, R), t)
    assert of(events, "grasp") == []
    assert of(events, "target")


# --------------------------------------------------------------------------- staleness


@pytest.mark.parametrize("seed", range(3))
def test_dropout_mid_dwell_restarts_the_dwell(seed: int) -> None:
    cfg = IntentConfig()
    det = IntentDetector(cfg)
    scene = Scene(seed)
    hover_s = 8.0
    t_reach = first_time_within_reach(cfg.reach_m, hover_s=hover_s)
    drop_start, drop_end = t_reach + 1.5, t_reach + 2.0  # 0.5 s without frames
    events: list[IntentEvent] = []
    t = 0.0
    while t < 10.0:
        if drop_start <= t < drop_end:
            events += det.tick(t)  # the control loop keeps ticking at 100 Hz
            t += 0.01
            continue
        pos, R = approach_pose(t, hover_s=hover_s)
        events += det.update(scene.observe([X, D1, D2], pos, R), t)
        t += DT_S
    stale = of(events, "stale")
    assert len(stale) == 1
    assert drop_start + cfg.max_frame_gap_s - 0.05 <= stale[0].t <= drop_start + 0.25
    assert stale[0].detail["gap_s"] > cfg.max_frame_gap_s
    lost = [e for e in of(events, "target_lost") if e.reason == "stale"]
    assert len(lost) == 1
    grasps = of(events, "grasp")
    assert len(grasps) == 1
    # Without the dropout the grasp would come at ~t_reach + 3 s; now a full dwell after.
    assert grasps[0].t >= drop_end + cfg.dwell_s
    assert grasps[0].t <= drop_end + cfg.dwell_s + 0.3


def test_dropout_without_ticks_is_caught_by_update() -> None:
    cfg = IntentConfig()
    det = IntentDetector(cfg)
    scene = Scene(5, miss_prob=0.0)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.25 * FORWARD_W
    events: list[IntentEvent] = []
    times = [*frame_times(2.0), *frame_times(7.0, 2.4)]  # 0.4 s gap, nobody ticked
    for t in times:
        events += det.update(scene.observe([X, D1, D2], pos, R), t)
    assert len(of(events, "stale")) == 1
    (g,) = of(events, "grasp")
    assert g.t >= 2.4 + cfg.dwell_s


def test_tick_reports_each_gap_once() -> None:
    det = IntentDetector()
    scene = Scene(6)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.25 * FORWARD_W
    assert det.tick(5.0) == []  # no frame yet: nothing is stale
    det.update(scene.observe([X], pos, R), 0.0)
    assert det.tick(0.1) == [] and det.tick(0.2) == []
    (stale,) = det.tick(0.25)
    assert stale.event == "stale" and stale.detail["gap_s"] == pytest.approx(0.25)
    assert det.tick(0.3) == [] and det.tick(5.0) == []
    assert of(det.update(scene.observe([X], pos, R), 5.1), "stale") == []  # already reported
    assert len(of(det.tick(5.5), "stale")) == 1  # a new gap is a new event


def test_out_of_order_frame_is_ignored() -> None:
    det = IntentDetector()
    scene = Scene(7)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.25 * FORWARD_W
    det.update(scene.observe([X], pos, R), 1.0)
    tracks_before = [(tr.id, tr.hits) for tr in det.tracks]
    (ev,) = det.update(scene.observe([X], pos, R), 0.9)
    assert ev.event == "stale" and ev.reason == "out_of_order"
    assert [(tr.id, tr.hits) for tr in det.tracks] == tracks_before
    with pytest.raises(ValueError, match="finite"):
        det.update(scene.observe([X], pos, R), float("nan"))


@pytest.mark.parametrize("bogus_t", [1000.0, None])
def test_a_clock_reset_or_a_frame_from_the_future_does_not_freeze_the_detector(
    bogus_t: float | None,
) -> None:
    """One frame stamped far in the future, or a device clock that restarts near 0:
    the frames after it are a new time base (a dropout), not a flood of stale ones."""
    cfg = IntentConfig()
    det = IntentDetector(cfg)
    scene = Scene(3)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.25 * FORWARD_W
    events: list[IntentEvent] = []
    for k in range(int(12.0 * 30)):
        t = k / 30
        if bogus_t is None:
            t_frame = 100.0 + t if t < 1.0 else t - 1.0  # the clock restarts at 1 s
        else:
            t_frame = bogus_t if k == 30 else t
        events += det.update(scene.observe([X], pos, R), t_frame)
    resets = [e for e in of(events, "stale") if e.reason == "clock_reset"]
    assert len(resets) == 1, [e.to_json() for e in of(events, "stale")]
    assert len([e for e in of(events, "stale") if e.reason == "out_of_order"]) == 0
    grasps = of(events, "grasp")
    assert len(grasps) == 1 and det.state is IntentState.HOLDING
    # The dwell restarted at the reset: never a grasp straddling the discontinuity.
    acquired = [e for e in of(events, "target") if e.track == grasps[0].track]
    assert acquired[-1].t >= resets[0].t and grasps[0].t - acquired[-1].t >= cfg.dwell_s


@pytest.mark.parametrize("swap_s", [2.95, 3.04])
def test_an_object_replaced_within_the_gate_gets_a_dwell_of_its_own(
    swap_s: float,
) -> None:
    """A 3 cm object is the target; near the end of the dwell it is gone and a 9 cm one
    sits 4 cm away, inside the association gate, so the track carries on. The target is
    dropped once the track's median width is the new object's, and the grasp comes a
    whole dwell after that, at the new width."""
    det = IntentDetector()
    table = np.array([0.0, -1.0, 0.0, 0.10])
    events: list[IntentEvent] = []
    for k in range(int(8.0 * 30)):
        t = k / 30
        o = (
            cylinder_detection((0.0, 0.0, 0.25), 0.03)
            if t < swap_s
            else cylinder_detection((0.04, 0.0, 0.25), 0.09)
        )
        events += det.update(FrameResult(f"{k:06d}", table.copy(), [o], {}), t)
    cfg = IntentConfig()
    (lost,) = of(events, "target_lost")
    # The median of the last 5 widths is the new one's from the third frame of it on.
    assert lost.reason == "width_changed" and swap_s <= lost.t < swap_s + 3 / 30
    (grasp,) = of(events, "grasp")
    assert grasp.width == pytest.approx(0.09), grasp.to_json()
    (reacquired,) = [e for e in of(events, "target") if e.t >= lost.t]
    assert reacquired.track == grasp.track and grasp.t - reacquired.t >= cfg.dwell_s - 1e-9


def test_an_object_cut_by_the_border_that_replaces_the_target_is_not_gripped_at_the_old_width() -> (
    None
):
    """The 3 cm target is replaced, inside the gate, by a 9 cm object cut by the image
    border (its width a lower bound, 8 cm). The old object's whole views must not keep
    setting the width: a lower bound past them proves them stale."""
    det = IntentDetector()
    table = np.array([0.0, -1.0, 0.0, 0.10])
    events: list[IntentEvent] = []
    for k in range(int(8.0 * 30)):
        t = k / 30
        if t < 2.5:
            o = cylinder_detection((0.0, 0.0, 0.25), 0.03)
        else:
            o = replace(cylinder_detection((0.04, 0.0, 0.25), 0.08), truncated=True)
        events += det.update(FrameResult(f"{k:06d}", table.copy(), [o], {}), t)
    (lost,) = of(events, "target_lost")
    assert lost.reason == "width_changed"
    (grasp,) = of(events, "grasp")
    assert grasp.width == pytest.approx(0.08), grasp.to_json()
    assert grasp.t - lost.t >= IntentConfig().dwell_s - 1e-9


@pytest.mark.parametrize("outlier_prob", [0.05, 0.1])
def test_a_stray_width_now_and_then_does_not_restart_the_dwell(outlier_prob: float) -> None:
    """A 2.5 cm object whose width reads 5 cm in one frame now and then (a fragment, the
    other side of a box): one object, so one dwell and a grasp at its own width."""
    rng = np.random.default_rng(3)
    det = IntentDetector()
    table = np.array([0.0, -1.0, 0.0, 0.10])
    events: list[IntentEvent] = []
    for k in range(int(6.0 * 30)):
        t = k / 30
        width = 0.05 if rng.random() < outlier_prob else 0.025 + rng.normal(0.0, 0.001)
        o = cylinder_detection((0.0, 0.0, 0.25), width)
        events += det.update(FrameResult(f"{k:06d}", table.copy(), [o], {}), t)
    assert of(events, "target_lost") == []
    (grasp,) = of(events, "grasp")
    assert grasp.width == pytest.approx(0.025, abs=0.003)
    assert grasp.t < IntentConfig().dwell_s + 1.0


def test_widths_that_flicker_after_a_release_do_not_rearm_the_detector() -> None:
    """After a release the hand is still at the object; fingers opening in view can make
    its width flicker. The object is still in the zone, so the detector stays disarmed
    (one approach, one grasp)."""
    det = IntentDetector()
    table = np.array([0.0, -1.0, 0.0, 0.10])
    events: list[IntentEvent] = []
    released: float | None = None
    for k in range(14 * 30):
        t = k / 30
        flicker = released is not None and released < t < released + 0.8
        width = (0.03 if k % 2 else 0.08) if flicker else 0.03
        o = cylinder_detection((0.0, 0.0, 0.25), width)
        events += det.update(FrameResult(f"{k:06d}", table.copy(), [o], {}), t)
        if released is None and of(events, "grasp") and t > 4.0:
            events += det.request_release(t)
            released = t
    assert released is not None and len(of(events, "grasp")) == 1


# --------------------------------------------------------------------------- release


@dataclass
class HoldRun:
    det: IntentDetector
    scene: Scene
    t: float
    pos: Vec3
    R: npt.NDArray[np.float64]
    held_c: Vec3 | None = None
    events: list[IntentEvent] = field(default_factory=list)
    held_visible: bool = False

    def step(
        self, pos: Vec3, R: npt.NDArray[np.float64], *, plane_visible: bool = True
    ) -> list[IntentEvent]:
        self.pos, self.R = pos, R
        if self.held_c is None:
            objs, extra = [X, D1, D2], []
        else:  # X is in the hand: rigid with the camera
            objs = [D1, D2]
            extra = [(self.held_c, X.width_m)] if self.held_visible else []
        frame = self.scene.observe(objs, pos, R, plane_visible=plane_visible, extra_c=extra)
        new = self.det.update(frame, self.t, self.scene.gravity(R))
        self.events += new
        self.t += DT_S
        return new

    def move(self, to_pos: Vec3, duration_s: float, **kw: bool) -> list[IntentEvent]:
        start = self.pos.copy()
        out: list[IntentEvent] = []
        n = max(1, round(duration_s * FPS))
        for k in range(1, n + 1):
            out += self.step(start + (to_pos - start) * k / n, self.R, **kw)
        return out

    def hold(self, duration_s: float, tremor_m: float = 0.001, **kw: bool) -> list[IntentEvent]:
        out: list[IntentEvent] = []
        centre = self.pos.copy()
        for _ in range(round(duration_s * FPS)):
            shake = self.scene.rng.uniform(-tremor_m, tremor_m, 3)
            out += self.step(centre + shake, self.R, **kw)
        self.pos = centre
        return out


def grasp_and_close(seed: int, *, held_visible: bool = False) -> HoldRun:
    """Approach X until the grasp, move in to 15 cm, close: X is now in the hand."""
    det = IntentDetector()
    scene = Scene(seed)
    run = HoldRun(det, scene, 0.0, *approach_pose(0.0), held_visible=held_visible)
    while not of(run.events, "grasp"):
        assert run.t < 10.0, "no grasp"
        run.step(*approach_pose(run.t, hover_s=10.0))
    run.move(X.grasp_center_w - 0.15 * FORWARD_W, 0.6)
    run.held_c = run.R @ (X.grasp_center_w - run.pos)
    assert det.state is IntentState.HOLDING
    return run


def test_explicit_release_command() -> None:
    run = grasp_and_close(0)
    run.hold(1.0)
    (ev,) = run.det.request_release(run.t)
    assert ev.event == "release" and ev.reason == "command"
    assert ev.track == of(run.events, "grasp")[0].track
    assert ev.motor_targets == {"flexion": 0.0, "extension": 1.0}
    assert ev.current_limits_ma == {"flexion": 600.0, "extension": 300.0}
    assert run.det.state is IntentState.IDLE and run.det.target is None
    assert json.dumps(ev.to_json(), allow_nan=False)


def test_release_command_while_tracking_cancels_the_dwell() -> None:
    det = IntentDetector()
    scene = Scene(1)
    events: list[IntentEvent] = []
    for t in frame_times(4.0):
        events += det.update(scene.observe([X, D1, D2], *approach_pose(t)), t)
    assert det.state is IntentState.TRACKING_TARGET
    cancel = det.request_release(4.0)
    assert [e.event for e in cancel] == ["target_lost", "release"]
    assert det.state is IntentState.IDLE and not det.armed
    for t in frame_times(8.0, 4.0):  # still hovering at X: no grasp without a new approach
        events += det.update(scene.observe([X, D1, D2], *approach_pose(t, hover_s=10.0)), t)
    assert of(events, "grasp") == []


@pytest.mark.parametrize("held_visible", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_gesture_releases_after_putting_the_object_back(seed: int, held_visible: bool) -> None:
    run = grasp_and_close(seed, held_visible=held_visible)
    cfg = run.det.config
    on_table = run.pos.copy()
    assert run.hold(0.5) == []
    assert run.move(on_table + 0.15 * UP_W, 1.0) == []  # lift 15 cm
    assert run.hold(4.0) == []  # still, in the air: never releases
    assert run.move(on_table, 1.0) == []  # put it back down
    t_down = run.t
    released = of(run.hold(3.0), "release")
    assert len(released) == 1
    ev = released[0]
    assert ev.reason == "gesture" and ev.track == of(run.events, "grasp")[0].track
    assert t_down + cfg.release_dwell_s - 0.25 <= ev.t <= t_down + cfg.release_dwell_s + 0.2
    assert abs(ev.detail["height_m"] - ev.detail["rest_height_m"]) <= 0.02
    assert run.det.state is IntentState.IDLE


def test_no_release_while_still_on_the_table_before_any_lift() -> None:
    """Right after closing the hand is still and the object on the table: not a release."""
    run = grasp_and_close(0)
    assert of(run.hold(6.0), "release") == []
    assert run.det.state is IntentState.HOLDING


def test_no_release_while_the_hand_moves_near_the_table() -> None:
    run = grasp_and_close(1)
    on_table = run.pos.copy()
    run.move(on_table + 0.12 * UP_W, 1.0)
    run.move(on_table, 1.0)
    R0 = run.R
    for k in range(round(5.0 * FPS)):  # ±10° roll at 1 Hz: the held point stays, the view not
        roll = math.radians(10.0) * math.sin(2 * math.pi * k * DT_S)
        assert of(run.step(on_table, look_rotation(FORWARD_W, roll)), "release") == []
    run.R = R0
    assert len(of(run.hold(2.5), "release")) == 1  # and still again: released


@pytest.mark.parametrize("as_unit", [False, True], ids=["m/s2", "unit"])
def test_shaking_the_hand_on_the_table_is_not_still_whatever_the_gravity_units(
    as_unit: bool,
) -> None:
    """A sideways shake of 2 m/s² at 2 Hz (about 1.3 cm, under the plane tolerances)
    shows only in the accelerometer. Sources hand out a unit gravity vector, a raw
    accelerometer m/s²: both must stop the release, and both must allow it once still."""
    run = grasp_and_close(2)
    on_table = run.pos.copy()
    run.move(on_table + 0.12 * UP_W, 1.0)
    run.move(on_table, 1.0)
    scene_gravity = run.scene.gravity
    phase = [0]

    def shaken(R: npt.NDArray[np.float64], shake_mps2: float = 2.0) -> Vec3:
        phase[0] += 1
        lateral = shake_mps2 * math.sin(2 * math.pi * 2.0 * phase[0] * DT_S)
        g = scene_gravity(R) + lateral * (R @ np.array([1.0, 0.0, 0.0]))
        return g / np.linalg.norm(g) if as_unit else g

    run.scene.gravity = shaken  # type: ignore[method-assign]
    for k in range(round(5.0 * FPS)):
        wobble = 0.013 * math.sin(2 * math.pi * 2.0 * k * DT_S)
        pos = on_table + wobble * (run.R.T @ np.array([1.0, 0.0, 0.0]))
        assert of(run.step(pos, run.R), "release") == [], f"released at step {k}"
    run.scene.gravity = lambda R: shaken(R, 0.0)  # type: ignore[method-assign]
    assert len(of(run.hold(2.5), "release")) == 1  # and still again: released


def test_no_automatic_release_without_a_table_plane() -> None:
    run = grasp_and_close(2)
    on_table = run.pos.copy()
    run.move(on_table + 0.12 * UP_W, 1.0)
    run.move(on_table, 1.0)
    assert of(run.hold(4.0, plane_visible=False), "release") == []
    # Plane flickering in and out: each plane-less frame restarts the stillness clock.
    for _ in range(round(4.0 * FPS / 10)):
        assert of(run.hold(9 * DT_S), "release") == []
        assert of(run.hold(DT_S, plane_visible=False), "release") == []
    assert len(of(run.hold(2.0), "release")) == 1


@pytest.mark.parametrize("seed", range(4))
def test_object_in_the_air_never_releases_by_itself(seed: int) -> None:
    """Random hand motion with still pauses, the object always >= 6 cm above the table."""
    run = grasp_and_close(seed, held_visible=seed % 2 == 1)
    on_table = run.pos.copy()
    rng = np.random.default_rng(100 + seed)
    run.move(on_table + 0.10 * UP_W, 1.0)
    for _ in range(12):
        target = on_table + np.array(
            [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.06, 0.35)]
        )
        assert of(run.move(target, rng.uniform(0.3, 1.5)), "release") == []
        assert of(run.hold(rng.uniform(0.5, 3.0)), "release") == []
    assert run.det.state is IntentState.HOLDING


def test_one_grasp_per_approach_and_rearm_after_withdrawal() -> None:
    run = grasp_and_close(3)
    run.hold(1.0)
    run.det.request_release(run.t)
    run.held_c = None  # the object stays on the table where the hand left it
    assert of(run.hold(5.0), "grasp") == []  # the hand lingers at the object: no re-grasp
    run.move(X.grasp_center_w - 0.6 * FORWARD_W, 1.5)  # withdraw
    run.hold(1.0)
    assert run.det.armed
    run.move(X.grasp_center_w - 0.25 * FORWARD_W, 1.5)  # a new approach
    assert len(of(run.hold(4.0), "grasp")) == 1


# --------------------------------------------------------------------------- hysteresis


def twin_hover_events(cfg: IntentConfig, seed: int) -> list[IntentEvent]:
    """Hover between two objects 2 cm either side of the ray; a grasp ends the run."""
    det = IntentDetector(cfg)
    scene = Scene(seed, miss_prob=0.05)
    R = look_rotation(FORWARD_W)
    a = WorldObject(X.grasp_center_w + np.array([-0.02, 0.0, 0.0]), 0.05)
    b = WorldObject(X.grasp_center_w + np.array([0.0205, 0.0, 0.0]), 0.05)
    pos = X.grasp_center_w - 0.25 * FORWARD_W
    events: list[IntentEvent] = []
    for t in frame_times(2.9):
        events += det.update(scene.observe([a, b], pos, R), t)
    return events


@pytest.mark.parametrize("seed", range(4))
def test_near_equal_objects_do_not_make_the_target_flicker(seed: int) -> None:
    events = twin_hover_events(IntentConfig(), seed)
    assert len(of(events, "target")) == 1
    assert of(events, "target_lost") == []
    # The same scene with the hysteresis off does flicker, so the scene is a real test.
    loose = IntentConfig(switch_margin_m=0.0, switch_confirm_frames=1)
    assert len(of(twin_hover_events(loose, seed), "target")) > 5


def test_clearly_closer_object_takes_over() -> None:
    det = IntentDetector()
    scene = Scene(8)
    R = look_rotation(FORWARD_W)
    a = WorldObject(X.grasp_center_w + np.array([0.03, 0.0, 0.0]), 0.05)
    b = WorldObject(X.grasp_center_w + np.array([-0.03, 0.0, 0.0]), 0.05)
    base = X.grasp_center_w - 0.25 * FORWARD_W
    events: list[IntentEvent] = []
    for t in frame_times(1.0):  # a 1 cm from the ray, b 5 cm: a is the target
        events += det.update(scene.observe([a, b], base + np.array([0.02, 0, 0]), R), t)
    first = of(events, "target")[0].track
    for t in frame_times(2.0, 1.0):  # the hand turns: b 1.5 cm, a 4.5 cm, both in the zone
        events += det.update(scene.observe([a, b], base + np.array([-0.015, 0, 0]), R), t)
    targets = of(events, "target")
    assert len(targets) == 2 and targets[1].track != first
    assert [e.reason for e in of(events, "target_lost")] == ["switched"]


# --------------------------------------------------------------------------- tracking


@pytest.mark.parametrize("speed_mps", [0.3, 1.0])
def test_track_ids_stable_while_the_camera_moves(speed_mps: float) -> None:
    det = IntentDetector()
    scene = Scene(9, miss_prob=0.1)
    R = look_rotation(FORWARD_W)
    base = X.grasp_center_w - 0.45 * FORWARD_W
    ids: set[int] = set()
    for t in frame_times(0.4 / speed_mps):
        pos = base + np.array([-0.2 + speed_mps * t, 0.0, 0.0])
        det.update(scene.observe([X, D1, D2], pos, R, miss_prob=0.1), t)
        ids |= {tr.id for tr in det.tracks}
    assert ids == {0, 1, 2}


@pytest.mark.parametrize(("gap_frames", "same_id"), [(5, True), (6, False)])
def test_track_survives_a_few_missed_frames(gap_frames: int, same_id: bool) -> None:
    det = IntentDetector()
    scene = Scene(10, miss_prob=0.0)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.3 * FORWARD_W
    for k, t in enumerate(frame_times(1.0)):
        visible = not (10 <= k < 10 + gap_frames)
        det.update(scene.observe([X] if visible else [], pos, R), t)
    assert ({tr.id for tr in det.tracks} == {0}) is same_id


def test_smoothing_reduces_jitter() -> None:
    det = IntentDetector()
    scene = Scene(11, jitter_m=0.003, miss_prob=0.0)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.3 * FORWARD_W
    truth = R @ (X.grasp_center_w - pos)
    raw, smooth = [], []
    for t in frame_times(3.0):
        fr = scene.observe([X], pos, R)
        det.update(fr, t)
        raw.append(np.linalg.norm(fr.objects[0].centroid - truth))
        smooth.append(np.linalg.norm(det.tracks[0].centroid - truth))
    assert np.mean(smooth[10:]) < 0.75 * np.mean(raw[10:])


def test_invalid_detections_are_ignored() -> None:
    det = IntentDetector()
    scene = Scene(12, miss_prob=0.0)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.3 * FORWARD_W
    fr = scene.observe([X, D1], pos, R)
    fr.objects[1].centroid = np.array([np.nan, 0.0, 0.3])
    fr.plane = np.array([0.0, 0.0, 0.0, 1.0])  # degenerate plane: treated as none
    assert det.update(fr, 0.0) == []
    assert len(det.tracks) == 1


# --------------------------------------------------------------------------- ray configuration


def test_palm_ray_direction_and_origin_are_configurable() -> None:
    # A ray tilted 20° to the right picks the object 20° right of the optical axis.
    tilt = math.radians(20.0)
    cfg = IntentConfig(ray_direction=(math.sin(tilt), 0.0, math.cos(tilt)))
    scene = Scene(13, miss_prob=0.0)
    R = look_rotation(FORWARD_W)
    pos = X.grasp_center_w - 0.25 * FORWARD_W
    right = WorldObject(pos + R.T @ (0.25 * np.array([math.sin(tilt), 0.0, math.cos(tilt)])))
    truth_right = R @ (right.grasp_center_w - pos)
    det = IntentDetector(cfg)
    for t in frame_times(1.0):
        det.update(scene.observe([X, right], pos, R), t)
    assert det.target is not None
    assert np.linalg.norm(det.target.centroid - truth_right) < 0.01
    # An origin 5 cm to the right of the camera, straight ahead: same object.
    det2 = IntentDetector(IntentConfig(ray_origin_m=(0.25 * math.sin(tilt), 0.0, 0.0)))
    for t in frame_times(1.0):
        det2.update(scene.observe([X, right], pos, R), t)
    assert det2.target is not None
    assert np.linalg.norm(det2.target.centroid - truth_right) < 0.01
    # A ray pointing backwards has nothing in front of it.
    det3 = IntentDetector(IntentConfig(ray_direction=(0.0, 0.0, -1.0)))
    events: list[IntentEvent] = []
    for t in frame_times(4.0):
        events += det3.update(scene.observe([X, right], pos, R), t)
    assert events == []


# --------------------------------------------------------------------------- glove command


def test_motor_command_mapping() -> None:
    cfg = IntentConfig()
    assert motor_command_for_width(0.0, cfg)[0] == {"flexion": 1.0, "extension": 0.0}
    assert motor_command_for_width(0.06, cfg)[0]["flexion"] == pytest.approx(0.5)
    assert motor_command_for_width(0.11, cfg)[0]["flexion"] == pytest.approx(0.0)
    assert motor_command_for_width(0.5, cfg)[0] == {"flexion": 0.0, "extension": 1.0}
    widths = np.linspace(0.0, 0.15, 61)
    flex = [motor_command_for_width(w, cfg)[0]["flexion"] for w in widths]
    assert all(0.0 <= f <= 1.0 for f in flex) and flex == sorted(flex, reverse=True)
    targets, limits = motor_command_for_width(
        0.03, IntentConfig(flexion_current_limit_ma=450.0, extension_current_limit_ma=200.0)
    )
    assert targets["flexion"] + targets["extension"] == pytest.approx(1.0)
    assert limits == {"flexion": 450.0, "extension": 200.0}
    with pytest.raises(ValueError, match="finite"):
        motor_command_for_width(float("nan"), cfg)


def test_object_wider_than_the_hand_is_never_a_target() -> None:
    det = IntentDetector()
    scene = Scene(14)
    wide = WorldObject(X.grasp_center_w, 0.14)
    events: list[IntentEvent] = []
    for t in frame_times(6.0):
        events += det.update(scene.observe([wide], *approach_pose(t)), t)
    assert events == []


@pytest.mark.parametrize(
    "kwargs",
    [
        {"reach_m": 0.0},
        {"dwell_s": -1.0},
        {"max_frame_gap_s": float("nan")},
        {"ray_direction": (0.0, 0.0, 0.0)},
        {"min_observed_fraction": 1.5},
        {"min_reach_m": 0.4},
        {"gate_max_m": 0.01},
        {"switch_confirm_frames": 0},
        # "Lifted" and "back on the table" at once: an object held still would drop.
        {"lift_height_m": 0.03, "release_height_tolerance_m": 0.04},
        {"lift_height_m": 0.02, "release_height_tolerance_m": 0.02},
    ],
)
def test_config_validation(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="IntentConfig"):
        IntentConfig(**kwargs)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- speed


def test_tracks_five_objects_at_once() -> None:
    # Its cost per update is timed in benches/loop_latency.py, not here.
    scene = Scene(15, miss_prob=0.1)
    objs = [
        X,
        D1,
        D2,
        WorldObject(np.array([0.05, 0.12, 0.04])),
        WorldObject(np.array([-0.06, -0.05, 0.03])),
    ]
    det = IntentDetector(IntentConfig(dwell_s=100.0))  # stay in the tracking state
    for t in frame_times(20.0):
        pos, R = approach_pose(t, hover_s=30.0)
        det.update(scene.observe(objs, pos, R, miss_prob=0.0), t, scene.gravity(R))
    assert len(det.tracks) == 5 and det.state is IntentState.TRACKING_TARGET


# --------------------------------------------------------------------------- properties


def random_session(
    seed: int,
    *,
    n_distractors: int = 2,
    jitter_m: float = 0.003,
    miss_prob: float = 0.1,
    fps: float = 30.0,
    dwell_s: float = 3.0,
    dropouts: Sequence[tuple[float, float]] = (),
    release_times: Sequence[float] = (),
    duration_s: float = 15.0,
) -> list[IntentEvent]:
    """A 15 s session: a random hand path near X, distractors, dropouts, release presses."""
    rng = np.random.default_rng(seed)
    det = IntentDetector(IntentConfig(dwell_s=dwell_s))
    scene = Scene(seed, jitter_m=jitter_m, miss_prob=miss_prob)
    objs = [X] + [
        WorldObject(
            X.grasp_center_w + np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.0]),
            rng.uniform(0.02, 0.09),
        )
        for _ in range(n_distractors)
    ]
    # A random piecewise-linear hand path (distance to X along the view, lateral offset);
    # half of its segments hover, so that grasps, releases and re-approaches do happen.
    knots_t, knots_s, knots_x = [0.0], [0.6], [0.0]
    while knots_t[-1] < duration_s:
        hover = rng.random() < 0.5
        knots_t.append(knots_t[-1] + rng.uniform(0.3, 4.0))
        knots_s.append(knots_s[-1] if hover else rng.uniform(0.12, 0.45))
        knots_x.append(knots_x[-1] if hover else rng.uniform(-0.08, 0.08))
    pending_releases = sorted(release_times)
    R = look_rotation(FORWARD_W)
    events: list[IntentEvent] = []
    t = 0.0
    while t < duration_s:
        while pending_releases and pending_releases[0] <= t:
            events += det.request_release(pending_releases.pop(0))
        if any(a <= t < a + d for a, d in dropouts):
            events += det.tick(t)
            t += 0.02
            continue
        s = float(np.interp(t, knots_t, knots_s))
        lateral = float(np.interp(t, knots_t, knots_x)) + 0.01 * math.sin(3.0 * t)
        pos = X.grasp_center_w - s * FORWARD_W + np.array([lateral, 0.0, 0.0])
        events += det.update(scene.observe(objs, pos, R), t, scene.gravity(R))
        t += rng.uniform(0.7, 1.3) / fps
    return events


def check_grasp_invariants(events: Sequence[IntentEvent], dwell_s: float) -> int:
    """Assert the safety invariants on an event log; return the number of grasps."""
    holding = False
    n_grasps = 0
    for i, e in enumerate(events):
        assert math.isfinite(e.t)
        json.dumps(e.to_json(), allow_nan=False)
        if e.event == "release":
            holding = False
        elif e.event == "grasp":
            assert not holding, "two grasps without a release in between"
            holding = True
            n_grasps += 1
            acquired = [
                k for k in range(i) if events[k].event == "target" and events[k].track == e.track
            ]
            assert acquired, "grasp without a target event"
            k = acquired[-1]
            # Never within a dwell of the target's acquisition ...
            assert e.t - events[k].t >= dwell_s - 1e-9
            # ... and the dwell was continuous: no dropout, release or loss in between.
            between = events[k + 1 : i]
            assert not [p for p in between if p.event in ("stale", "release")]
            assert not [p for p in between if p.event == "target_lost" and p.track == e.track]
            assert e.detail["observed_fraction"] >= IntentConfig().min_observed_fraction
    return n_grasps


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n_distractors=st.integers(0, 4),
    jitter_m=st.floats(0.0, 0.006),
    miss_prob=st.floats(0.0, 0.25),
    fps=st.sampled_from([10.0, 15.0, 30.0, 60.0]),
    dwell_s=st.sampled_from([1.0, 2.0, 3.0]),
    dropouts=st.lists(st.tuples(st.floats(0.0, 14.0), st.floats(0.05, 0.8)), max_size=3),
    release_times=st.lists(st.floats(0.0, 14.0), max_size=3),
)
def test_property_no_double_grasp_and_no_early_grasp(
    seed: int,
    n_distractors: int,
    jitter_m: float,
    miss_prob: float,
    fps: float,
    dwell_s: float,
    dropouts: list[tuple[float, float]],
    release_times: list[float],
) -> None:
    events = random_session(
        seed,
        n_distractors=n_distractors,
        jitter_m=jitter_m,
        miss_prob=miss_prob,
        fps=fps,
        dwell_s=dwell_s,
        dropouts=dropouts,
        release_times=release_times,
    )
    check_grasp_invariants(events, dwell_s)


def test_random_sessions_do_grasp() -> None:
    """The property above is not vacuous: these sessions grasp, release and grasp again."""
    counts = [
        check_grasp_invariants(random_session(seed, dwell_s=1.0, release_times=(4, 8, 12)), 1.0)
        for seed in range(12)
    ]
    assert sum(counts) >= 6 and max(counts) >= 2
