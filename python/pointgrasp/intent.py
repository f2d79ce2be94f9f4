"""Grasp intent: which object the user reaches for, and when to close and open the glove.

What
    :class:`IntentDetector` turns the per-frame detections of ``pointgrasp detect``
    (:class:`~pointgrasp.results.FrameResult`, camera frame: metres, x right, y down,
    z forward) into a few discrete :class:`IntentEvent` s: ``target``, ``target_lost``,
    ``grasp``, ``release`` and ``stale``. It

    1. tracks objects across frames (constant-velocity prediction, greedy
       nearest-neighbour association inside a gate that widens with the track's
       speed, alpha-beta smoothing of centroid and grasp points, median width,
       stable ids, a few missed frames tolerated);
    2. picks as *target* the confirmed track whose grasp centre is closest to the
       palm ray (orthogonal distance R), in front of the hand, within reach and
       within a lateral tolerance, with enter/exit hysteresis and a switch margin so
       two near-equal objects do not make the target flicker; a target whose median
       width moves away from the one it was acquired with (another object handed its
       track) is dropped;
    3. emits exactly one ``grasp`` (with flexion/extension motor targets and current
       limits from the grasp width) once the same target has held continuously for
       the dwell with fresh frames (no gap > ``max_frame_gap_s``) and was observed in
       at least ``min_observed_fraction`` of the frames of the trailing dwell window;
    4. holds until an explicit :meth:`IntentDetector.request_release` or the release
       gesture: the held object, after having been lifted, is back at its resting
       height above the visible table plane while the camera is still for
       ``release_dwell_s`` (``docs/intent.md`` gives the rule precisely);
    5. after any release, re-arms only once the reach zone has been clear for
       ``rearm_clear_s``, so one approach gives at most one grasp.

Reference
    Hu et al., "PointGrasp: Point Cloud-based Grasping for Tendon-driven Soft Robotic
    Glove Applications" (II-C.3, III-3, Fig. 5 and 8): intent is the object with the
    smallest orthogonal Euclidean distance R to a ray from the palm camera; closure
    triggers after about 3 s with the object at about 30 cm. Tracking, hysteresis,
    staleness, the release gesture and re-arming are this module's own additions;
    ``docs/intent.md`` documents them and every parameter.

Complexity
    Per :meth:`IntentDetector.update` with T tracks and D detections: O(T·D) distances
    plus an O(T·D log(T·D)) sort for association, O(T) target selection, O(1)
    amortised dwell bookkeeping. About 0.1-0.2 ms for 5 objects in CPython.

Degenerate input
    Detections with non-finite centroid, grasp points or width are ignored; a plane
    with a zero or non-finite normal counts as "no plane"; a frame whose timestamp is
    not after the previous frame's is ignored (a ``stale`` event with reason
    ``out_of_order`` says so); a non-finite timestamp raises :class:`ValueError`.
"""

from __future__ import annotations

import logging
import math
import statistics
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from pointgrasp.results import FrameResult, ObjectResult

__all__ = [
    "IntentConfig",
    "IntentDetector",
    "IntentEvent",
    "IntentState",
    "Track",
    "motor_command_for_width",
]

Vec3 = npt.NDArray[np.float64]

_log = logging.getLogger(__name__)

#: Track speeds above this (camera frame) are treated as estimation noise: a hand moves
#: well below 2 m/s while reaching, and an unbounded velocity would fling coasting tracks.
_MAX_TRACK_SPEED_MPS = 2.0
#: Resting-height samples kept during the dwell; their median is the held object's
#: resting height (robust to a few bad plane fits).
_REST_HEIGHT_SAMPLES = 15


class IntentState(str, Enum):
    """Where the detector is in the approach → grasp → hold → release cycle."""

    IDLE = "idle"
    TRACKING_TARGET = "tracking_target"
    HOLDING = "holding"


#: Standard gravity (m/s²): the release gesture's accelerometer tolerance in m/s² is
#: compared as a change of the gravity direction of about ``a / g`` radians.
STANDARD_GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class IntentConfig:
    """Every tunable of :class:`IntentDetector`; units are in the names.

    Defaults follow the paper (30 cm reach, 3 s dwell) and a 30 fps camera.
    ``docs/intent.md`` explains each one.
    """

    # --- Palm ray (camera frame) ---
    #: Where the ray starts, m (the camera centre by default; an offset models the palm).
    ray_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Ray direction, any length (normalised on use); default the optical axis.
    ray_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    # --- Target zone: entry thresholds; a target is kept up to entry + hysteresis ---
    reach_m: float = 0.30  #: farthest grasp centre along the ray
    min_reach_m: float = 0.0  #: nearest, along the ray (> 0: in front of the hand)
    lateral_tolerance_m: float = 0.06  #: largest orthogonal distance R to the ray
    reach_hysteresis_m: float = 0.02
    lateral_hysteresis_m: float = 0.01
    #: A challenger must be this much closer to the ray ...
    switch_margin_m: float = 0.015
    #: ... for this many consecutive frames to take the target over.
    switch_confirm_frames: int = 3
    # --- Tracking ---
    gate_m: float = 0.05  #: association gate at zero speed
    #: Gate growth per metre of predicted motion since the track was last seen (1 = 100 %).
    gate_speed_gain: float = 1.0
    gate_max_m: float = 0.15  #: gate cap; also the gate right after a dropout
    max_missed_frames: int = 5  #: consecutive frames a track may go unseen before it is dropped
    min_track_hits: int = 3  #: sightings before a track may become the target
    position_alpha: float = 0.5  #: alpha-beta filter: weight of a new position
    velocity_beta: float = 0.1  #: alpha-beta filter: weight of a new velocity
    width_median_frames: int = 5  #: width = median of the last this-many widths
    min_confidence: float = 0.0  #: detections below this confidence are ignored
    # --- Dwell → grasp ---
    dwell_s: float = 3.0  #: the target must hold continuously this long
    max_frame_gap_s: float = 0.2  #: longer without a frame is a dropout: the dwell restarts
    #: Share of the frames of the trailing dwell window in which the target was seen.
    min_observed_fraction: float = 0.8
    min_dwell_frames: int = 10  #: at least this many frames in that window
    # --- Glove command ---
    max_aperture_m: float = 0.10  #: full hand aperture; wider objects are never targeted
    squeeze_margin_m: float = 0.01  #: close this much tighter than the width, for contact
    flexion_current_limit_ma: float = 600.0
    extension_current_limit_ma: float = 300.0
    # --- Release gesture (docs/intent.md) ---
    release_dwell_s: float = 1.5  #: still, with the object back on the table, this long
    lift_height_m: float = 0.05  #: the object must first rise this much above its rest
    release_height_tolerance_m: float = 0.02  #: "back on the table": within this of rest
    release_still_angle_rad: float = 0.05  #: largest plane-normal change inside the window
    release_still_distance_m: float = 0.01  #: largest plane-offset change inside the window
    release_still_accel_mps2: float = 0.5  #: largest gravity-vector change (if given)
    table_max_tilt_rad: float = 0.35  #: plane must be this level w.r.t. gravity (if given)
    # --- Re-arming ---
    rearm_clear_s: float = 0.5  #: after a release, the zone must be empty this long

    def __post_init__(self) -> None:
        for name in ("ray_origin_m", "ray_direction"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(float(x)) for x in v):
                raise ValueError(f"IntentConfig.{name} must be 3 finite numbers, got {v!r}")
        if math.hypot(*(float(x) for x in self.ray_direction)) < 1e-9:
            raise ValueError("IntentConfig.ray_direction must be non-zero")
        positive = (
            "reach_m",
            "lateral_tolerance_m",
            "gate_m",
            "gate_max_m",
            "dwell_s",
            "max_frame_gap_s",
            "max_aperture_m",
            "release_dwell_s",
            "lift_height_m",
            "release_height_tolerance_m",
            "release_still_angle_rad",
            "release_still_distance_m",
            "release_still_accel_mps2",
            "table_max_tilt_rad",
        )
        non_negative = (
            "min_reach_m",
            "reach_hysteresis_m",
            "lateral_hysteresis_m",
            "switch_margin_m",
            "gate_speed_gain",
            "squeeze_margin_m",
            "flexion_current_limit_ma",
            "extension_current_limit_ma",
            "rearm_clear_s",
            "min_confidence",
        )
        for name in positive:
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"IntentConfig.{name} must be finite and > 0, got {v}")
        for name in non_negative:
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"IntentConfig.{name} must be finite and >= 0, got {v}")
        for name in ("switch_confirm_frames", "min_track_hits", "width_median_frames"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"IntentConfig.{name} must be >= 1")
        for name in ("max_missed_frames", "min_dwell_frames"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"IntentConfig.{name} must be >= 0")
        if self.min_reach_m >= self.reach_m:
            raise ValueError("IntentConfig.min_reach_m must be < reach_m")
        if self.gate_max_m < self.gate_m:
            raise ValueError("IntentConfig.gate_max_m must be >= gate_m")
        if self.release_height_tolerance_m >= self.lift_height_m:
            # Else a height in [lift, tolerance] is both "lifted" and "back on the
            # table": an object held still in the air would be released.
            raise ValueError(
                "IntentConfig.release_height_tolerance_m must be < lift_height_m, got "
                f"{self.release_height_tolerance_m} >= {self.lift_height_m}"
            )
        for name in ("position_alpha", "min_observed_fraction"):
            v = float(getattr(self, name))
            if not (0.0 < v <= 1.0):
                raise ValueError(f"IntentConfig.{name} must be in (0, 1], got {v}")
        if not (0.0 <= self.velocity_beta < 1.0):
            raise ValueError("IntentConfig.velocity_beta must be in [0, 1)")
        if self.table_max_tilt_rad >= math.pi / 2:
            raise ValueError("IntentConfig.table_max_tilt_rad must be < pi/2")


def motor_command_for_width(
    width_m: float, config: IntentConfig
) -> tuple[dict[str, float], dict[str, float]]:
    """Glove command closing on an object ``width_m`` wide.

    The fingers close to an aperture ``squeeze_margin_m`` smaller than the object, so
    they make contact and press (the current limit caps the force). Flexion target
    (0 = open, 1 = fully closed) is ``1 - aperture / max_aperture_m`` clamped to [0, 1];
    the extension motor pays out the opposite, ``1 - flexion``.

    Returns ``(motor_targets, current_limits_ma)`` keyed ``"flexion"``, ``"extension"``.
    """
    w = float(width_m)
    if not math.isfinite(w):
        raise ValueError(f"width_m must be finite, got {width_m}")
    aperture_m = max(w - config.squeeze_margin_m, 0.0)
    flexion = min(max(1.0 - aperture_m / config.max_aperture_m, 0.0), 1.0)
    targets = {"flexion": flexion, "extension": 1.0 - flexion}
    limits = {
        "flexion": float(config.flexion_current_limit_ma),
        "extension": float(config.extension_current_limit_ma),
    }
    return targets, limits


def _round(x: float, nd: int = 6) -> float:
    v = round(float(x), nd)
    return 0.0 if v == 0 else v  # no "-0.0" in the JSONL


@dataclass(frozen=True)
class IntentEvent:
    """One intent decision; :meth:`to_json` is its JSONL line (``docs/intent.md``)."""

    t: float
    frame: str | None
    event: str  # "target" | "target_lost" | "grasp" | "release" | "stale"
    track: int | None = None
    centroid: tuple[float, float, float] | None = None
    width: float | None = None
    grasp_points: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    motor_targets: dict[str, float] | None = None
    current_limits_ma: dict[str, float] | None = None
    reason: str | None = None
    #: Extra numbers for the log (e.g. ``gap_s``, ``along_m``, ``lateral_m``, ``dwell_s``).
    detail: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "t": _round(self.t),
            "frame": self.frame,
            "event": self.event,
            "track": self.track,
            "centroid": [_round(x) for x in self.centroid] if self.centroid is not None else None,
        }
        if self.width is not None:
            out["width"] = _round(self.width)
        if self.grasp_points is not None:
            out["grasp_points"] = [[_round(x) for x in p] for p in self.grasp_points]
        if self.motor_targets is not None:
            out["motor_targets"] = {k: _round(v, 4) for k, v in self.motor_targets.items()}
        if self.current_limits_ma is not None:
            out["current_limits_ma"] = {k: _round(v, 1) for k, v in self.current_limits_ma.items()}
        if self.reason is not None:
            out["reason"] = self.reason
        for k, v in self.detail.items():
            out[k] = _round(v)
        return out


@dataclass(eq=False)  # a track is an identity, and numpy fields make == ambiguous
class Track:
    """One object followed across frames (camera frame, smoothed).

    Read-only for callers; the detector owns and updates it.
    """

    id: int
    centroid: Vec3
    grasp_points: npt.NDArray[np.float64]  # (2, 3)
    width_m: float
    velocity_mps: Vec3
    first_seen_s: float
    last_seen_s: float
    hits: int = 1
    missed_frames: int = 0
    #: Matched to a detection in the latest frame (False while coasting on prediction).
    observed: bool = True
    last_detection: ObjectResult | None = field(default=None, repr=False)
    _widths: deque[float] = field(default_factory=deque, repr=False)
    _widths_whole: deque[float] = field(default_factory=deque, repr=False)
    _velocity_known: bool = field(default=False, repr=False)
    _seen_centroid: Vec3 = field(default_factory=lambda: np.zeros(3), repr=False)

    @property
    def grasp_center(self) -> Vec3:
        """Midpoint of the two grasp points: where the hand closes."""
        return cast(Vec3, 0.5 * (self.grasp_points[0] + self.grasp_points[1]))

    @property
    def axis(self) -> Vec3:
        """Unit vector from grasp point 0 to 1 (zero if they coincide)."""
        v = self.grasp_points[1] - self.grasp_points[0]
        n = float(np.linalg.norm(v))
        return v / n if n > 1e-12 else np.zeros(3)


@dataclass
class _Zone:
    """Where a track sits relative to the palm ray."""

    along_m: float
    lateral_m: float


def _unit_plane(plane: npt.ArrayLike | None) -> tuple[Vec3, float] | None:
    """Unit normal (toward the camera) and offset of a plane, or None if unusable."""
    if plane is None:
        return None
    p = np.asarray(plane, dtype=np.float64).ravel()
    if p.shape != (4,) or not np.all(np.isfinite(p)):
        return None
    norm = float(np.linalg.norm(p[:3]))
    if norm < 1e-9:
        return None
    n, d = p[:3] / norm, float(p[3]) / norm
    # The contract is "normal toward the camera", i.e. the camera (origin) is on the
    # positive side; enforce it so heights above the table are positive either way.
    if d < 0:
        n, d = -n, -d
    return n, d


def _valid_detection(o: ObjectResult, min_confidence: float) -> bool:
    try:
        c = np.asarray(o.centroid, dtype=np.float64)
        g = np.asarray(o.grasp_points, dtype=np.float64)
        w = float(o.width)
        confidence = float(o.confidence)
    except (TypeError, ValueError):
        return False
    return (
        c.shape == (3,)
        and g.shape == (2, 3)
        and bool(np.isfinite(c).all())
        and bool(np.isfinite(g).all())
        and math.isfinite(w)
        and w >= 0
        and confidence >= min_confidence
    )


class IntentDetector:
    """The intent state machine; feed it every frame (:meth:`update`) and call
    :meth:`tick` when no frame arrives, so a camera dropout is noticed on time.

    Not thread-safe: call it from the loop that owns the glove.
    """

    def __init__(self, config: IntentConfig | None = None) -> None:
        self.config = config if config is not None else IntentConfig()
        cfg = self.config
        d = np.asarray(cfg.ray_direction, dtype=np.float64)
        self._ray_dir: Vec3 = d / np.linalg.norm(d)
        self._ray_origin: Vec3 = np.asarray(cfg.ray_origin_m, dtype=np.float64)
        self._tracks: list[Track] = []
        self._next_id = 0
        self._last_frame_t: float | None = None
        self._last_frame: str | None = None
        self._stale_flagged = False
        self._state = IntentState.IDLE
        self._target: Track | None = None
        self._armed = True
        self._clear_since_s: float | None = None
        # Dwell bookkeeping for the current target.
        self._dwell_start_s: float | None = None
        #: The target's median width when it was acquired.
        self._dwell_width_m = 0.0
        self._window: deque[tuple[float, bool]] = deque()
        self._window_observed = 0
        self._rest_heights: deque[float] = deque(maxlen=_REST_HEIGHT_SAMPLES)
        self._challenger_id: int | None = None
        self._challenger_frames = 0
        # Holding.
        self._held: Track | None = None
        self._held_point: Vec3 | None = None  # camera frame, rigid with the hand once held
        self._rest_height_m: float | None = None
        self._lifted = False
        self._release_start_s: float | None = None
        #: Frames of the current still spell: (t_s, plane normal, plane offset m, gravity).
        self._still: deque[tuple[float, Vec3, float, Vec3]] = deque()

    # ------------------------------------------------------------------ public state

    @property
    def state(self) -> IntentState:
        return self._state

    @property
    def target(self) -> Track | None:
        """The current target, or the held track while HOLDING; None otherwise."""
        return self._held if self._state is IntentState.HOLDING else self._target

    @property
    def tracks(self) -> list[Track]:
        return list(self._tracks)

    @property
    def armed(self) -> bool:
        """False after a release until the reach zone has been clear for ``rearm_clear_s``."""
        return self._armed

    @property
    def dwell_progress(self) -> float:
        """Fraction of the dwell done for the current target (1.0 while holding)."""
        if self._state is IntentState.HOLDING:
            return 1.0
        if self._dwell_start_s is None or self._last_frame_t is None:
            return 0.0
        return min(max((self._last_frame_t - self._dwell_start_s) / self.config.dwell_s, 0.0), 1.0)

    @property
    def release_progress(self) -> float:
        """Fraction of the release-gesture dwell done (0 unless the gesture is under way)."""
        if self._release_start_s is None or self._last_frame_t is None:
            return 0.0
        elapsed = self._last_frame_t - self._release_start_s
        return min(max(elapsed / self.config.release_dwell_s, 0.0), 1.0)

    # ------------------------------------------------------------------ public calls

    def update(
        self, result: FrameResult, t_s: float, gravity: npt.ArrayLike | None = None
    ) -> list[IntentEvent]:
        """Process one frame taken at ``t_s`` (seconds, monotonic clock).

        ``gravity`` is an optional gravity (or accelerometer) vector in the camera frame,
        any sign convention, m/s²; it tightens the release gesture's stillness test and
        checks that the plane is level. Returns the events this frame caused, in order.
        """
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s}")
        events: list[IntentEvent] = []
        frame = result.frame
        if self._last_frame_t is not None and self._last_frame_t - t > self.config.max_frame_gap_s:
            # Far in the past: the clock was reset (a camera re-enumerated, a time-domain
            # switch), or the previous frame was stamped far in the future. Dropping every
            # frame until the clock caught up would freeze the detector, so this is a new
            # time base: a dropout (the dwell restarts), then frames as usual.
            _log.warning(
                "frame %s at %.3f s is %.3f s before the previous one: clock reset",
                frame,
                t,
                self._last_frame_t - t,
            )
            events = self._go_stale(t, frame, t - self._last_frame_t, reason="clock_reset")
            self._last_frame_t = None
            return events + self.update(result, t, gravity)
        if self._last_frame_t is not None and t <= self._last_frame_t:
            # A frame from the past is stale by definition; using it could rewind the dwell.
            _log.warning("frame %s at %.3f s is not after the previous one: ignored", frame, t)
            return [
                IntentEvent(
                    t,
                    frame,
                    "stale",
                    reason="out_of_order",
                    detail={"gap_s": t - self._last_frame_t},
                )
            ]
        gap_s = 0.0 if self._last_frame_t is None else t - self._last_frame_t
        after_gap = gap_s > self.config.max_frame_gap_s
        if after_gap and not self._stale_flagged:
            events += self._go_stale(t, frame, gap_s)
        self._stale_flagged = False
        self._last_frame = frame

        g = self._gravity(gravity)
        plane = _unit_plane(result.plane)
        dets = [o for o in result.objects if _valid_detection(o, self.config.min_confidence)]
        events += self._update_tracks(dets, t, frame, gap_s, after_gap)
        self._last_frame_t = t

        if self._state is IntentState.HOLDING:
            events += self._update_holding(t, frame, plane, g)
        else:
            events += self._update_target(t, frame, plane)
        return events

    def tick(self, t_s: float) -> list[IntentEvent]:
        """Call when no frame arrived; emits one ``stale`` event per gap > ``max_frame_gap_s``."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s}")
        if self._last_frame_t is None or self._stale_flagged:
            return []
        gap_s = t - self._last_frame_t
        if gap_s <= self.config.max_frame_gap_s:
            return []
        self._stale_flagged = True
        return self._go_stale(t, self._last_frame, gap_s)

    def request_release(self, t_s: float) -> list[IntentEvent]:
        """Open the glove now (a key, a button). Always returns one ``release`` event.

        While HOLDING it ends the hold; otherwise it cancels the current dwell. Either
        way the detector disarms until the reach zone has been clear for ``rearm_clear_s``.
        """
        t = float(t_s)
        track = self.target
        events: list[IntentEvent] = []
        if self._state is IntentState.TRACKING_TARGET and track is not None:
            events.append(
                self._event(t, self._last_frame, "target_lost", track, reason="cancelled")
            )
        events.append(self._release_event(t, self._last_frame, track, "command"))
        self._end_cycle()
        return events

    def grasp_failed(self, t_s: float, reason: str = "not_sent") -> list[IntentEvent]:
        """Report that the hand is not holding after all: the last ``grasp`` never
        reached the glove (not armed, faulted, refused, timed out, unplugged), or a
        glove fault cut its motors. The detector must not wait for a lift that cannot
        come: it leaves HOLDING for IDLE, still armed, and a fresh full dwell on the
        object tries again. Returns the ``target_lost`` event (reason ``reason``) for
        the held track; nothing when not HOLDING.
        """
        t = float(t_s)
        if self._state is not IntentState.HOLDING or self._held is None:
            return []
        held = self._held
        _log.warning("grasp of track %d failed (%s): back to idle", held.id, reason)
        event = self._event(t, self._last_frame, "target_lost", held, reason=reason)
        self._drop_hold()
        return [event]

    # ------------------------------------------------------------------ tracking

    def _gravity(self, gravity: npt.ArrayLike | None) -> Vec3 | None:
        """The direction of ``gravity`` (a unit vector), or None.

        Sources hand out a unit vector (:mod:`pointgrasp.sources`), a raw accelerometer
        reads m/s²: only the direction is used, so both give the same decisions.
        """
        if gravity is None:
            return None
        g = np.asarray(gravity, dtype=np.float64).ravel()
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            return None
        norm = float(np.linalg.norm(g))
        if norm < 1e-6:
            return None
        return g / norm

    def _update_tracks(
        self, dets: list[ObjectResult], t: float, frame: str, dt: float, after_gap: bool
    ) -> list[IntentEvent]:
        cfg = self.config
        tracks = self._tracks
        # After a dropout the velocity is meaningless (the hand moved unseen): predict
        # nothing and search the widest gate instead.
        if after_gap:
            for tr in tracks:
                tr.velocity_mps = np.zeros(3)
        elif any(not tr._velocity_known for tr in tracks):
            # The camera moves with the hand, so all objects share most of their apparent
            # motion: a track seen only once (no velocity of its own yet) borrows the
            # median velocity of the tracks that have one.
            known = [tr.velocity_mps for tr in tracks if tr._velocity_known and tr.observed]
            ego_mps = np.median(np.array(known), axis=0) if known else np.zeros(3)
            for tr in tracks:
                if not tr._velocity_known:
                    tr.velocity_mps = ego_mps.copy()
        pred = (
            np.array([tr.centroid + tr.velocity_mps * dt for tr in tracks])
            if tracks
            else np.zeros((0, 3))
        )
        if after_gap:
            gates = np.full(len(tracks), cfg.gate_max_m)
        else:
            # The prediction error grows with speed and with the time since the track was
            # last seen (velocity error × coasting time), so the gate does too.
            grow = np.array(
                [_norm(tr.velocity_mps) * (t - tr.last_seen_s) for tr in tracks], dtype=np.float64
            )
            gates = np.minimum(cfg.gate_m + cfg.gate_speed_gain * grow, cfg.gate_max_m)
        matched_track: dict[int, int] = {}  # track index -> detection index
        if tracks and dets:
            pos = np.array([np.asarray(o.centroid, dtype=np.float64) for o in dets])
            dist = np.linalg.norm(pred[:, None, :] - pos[None, :, :], axis=2)
            ii, jj = np.nonzero(dist <= gates[:, None])
            used_det: set[int] = set()
            for k in np.argsort(dist[ii, jj], kind="stable"):
                i, j = int(ii[k]), int(jj[k])
                if i in matched_track or j in used_det:
                    continue
                matched_track[i] = j
                used_det.add(j)
        events: list[IntentEvent] = []
        survivors: list[Track] = []
        for i, tr in enumerate(tracks):
            if i in matched_track:
                self._correct(tr, dets[matched_track[i]], pred[i], t, dt, after_gap)
                survivors.append(tr)
                continue
            # Coast on the prediction so a briefly missed object keeps its place.
            tr.centroid = pred[i]
            tr.grasp_points = tr.grasp_points + tr.velocity_mps * dt
            tr.missed_frames += 1
            tr.observed = False
            if tr.missed_frames <= cfg.max_missed_frames:
                survivors.append(tr)
            elif tr is self._target and self._state is IntentState.TRACKING_TARGET:
                events.append(self._event(t, frame, "target_lost", tr, reason="dropped"))
                self._clear_target()
        matched_dets = set(matched_track.values())
        for j, o in enumerate(dets):
            if j not in matched_dets:
                survivors.append(self._new_track(o, t))
        self._tracks = survivors
        return events

    def _new_track(self, o: ObjectResult, t: float) -> Track:
        tr = Track(
            id=self._next_id,
            centroid=np.array(o.centroid, dtype=np.float64),
            grasp_points=np.array(o.grasp_points, dtype=np.float64).reshape(2, 3),
            width_m=float(o.width),
            velocity_mps=np.zeros(3),
            first_seen_s=t,
            last_seen_s=t,
            last_detection=o,
            _widths=deque(maxlen=self.config.width_median_frames),
            _widths_whole=deque(maxlen=self.config.width_median_frames),
        )
        tr._seen_centroid = tr.centroid.copy()
        self._next_id += 1
        self._push_width(tr, o)
        return tr

    def _push_width(self, tr: Track, o: ObjectResult) -> None:
        w = float(o.width)
        tr._widths.append(w)
        if not o.truncated:
            tr._widths_whole.append(w)
        elif tr._widths_whole:
            # A truncated width is a lower bound: one well past the whole views' median
            # proves them stale (another object took the track's place, cut by the
            # border), so they must not keep setting the width.
            whole = statistics.median(tr._widths_whole)
            if w > whole + _width_tolerance(whole):
                tr._widths_whole.clear()
        # A truncated object (cut by the image border) under-reports its width; prefer
        # the recent whole views when there are any.
        src = tr._widths_whole if tr._widths_whole else tr._widths
        tr.width_m = float(statistics.median(src))  # 5 floats: far cheaper than np.median

    def _correct(
        self, tr: Track, o: ObjectResult, pred: Vec3, t: float, dt: float, after_gap: bool
    ) -> None:
        cfg = self.config
        z = np.asarray(o.centroid, dtype=np.float64)
        zg = np.asarray(o.grasp_points, dtype=np.float64).reshape(2, 3)
        gp_pred = tr.grasp_points + tr.velocity_mps * dt
        # The detector's axis sign is arbitrary frame to frame: match the points to
        # the track's before smoothing, or they average to the middle.
        straight = float(((zg - gp_pred) ** 2).sum())
        swapped = float(((zg[::-1] - gp_pred) ** 2).sum())
        if swapped < straight:
            zg = zg[::-1]
        a = cfg.position_alpha
        if after_gap:
            # The hand moved unseen: restart the filter from this sighting.
            tr.centroid, tr.grasp_points = z.copy(), zg.copy()
            tr.velocity_mps = np.zeros(3)
            tr._velocity_known = False
        else:
            r = z - pred
            tr.centroid = pred + a * r
            tr.grasp_points = gp_pred + a * (zg - gp_pred)
            dt_seen = t - tr.last_seen_s  # > 0: frame times strictly increase
            if not tr._velocity_known:
                # Second sighting: the first velocity of its own is the two-point estimate.
                v = (z - tr._seen_centroid) / dt_seen
                tr._velocity_known = True
            else:
                # Alpha-beta: the residual accumulated since the last sighting.
                v = tr.velocity_mps + (cfg.velocity_beta / dt_seen) * r
            speed = _norm(v)
            if speed > _MAX_TRACK_SPEED_MPS:
                v *= _MAX_TRACK_SPEED_MPS / speed
            tr.velocity_mps = v
        tr._seen_centroid = z.copy()
        self._push_width(tr, o)
        tr.hits += 1
        tr.missed_frames = 0
        tr.observed = True
        tr.last_seen_s = t
        tr.last_detection = o

    # ------------------------------------------------------------------ target and dwell

    def _zone(self, tr: Track) -> _Zone:
        v = tr.grasp_center - self._ray_origin
        along = float(v @ self._ray_dir)
        lateral = _norm(v - along * self._ray_dir)
        return _Zone(along, lateral)

    def _graspable(self, tr: Track) -> bool:
        # The glove cannot close around something wider than its full aperture.
        return tr.hits >= self.config.min_track_hits and tr.width_m <= self.config.max_aperture_m

    def _in_zone(self, z: _Zone, *, keep: bool) -> bool:
        cfg = self.config
        reach = cfg.reach_m + (cfg.reach_hysteresis_m if keep else 0.0)
        lateral = cfg.lateral_tolerance_m + (cfg.lateral_hysteresis_m if keep else 0.0)
        return z.along_m > cfg.min_reach_m and z.along_m <= reach and z.lateral_m <= lateral

    def _candidates(self) -> list[tuple[float, Track, _Zone]]:
        out = []
        for tr in self._tracks:
            if not self._graspable(tr):
                continue
            z = self._zone(tr)
            if self._in_zone(z, keep=False):
                out.append((z.lateral_m, tr, z))
        out.sort(key=lambda c: (c[0], c[1].id))
        return out

    def _update_target(
        self, t: float, frame: str, plane: tuple[Vec3, float] | None
    ) -> list[IntentEvent]:
        cfg = self.config
        events: list[IntentEvent] = []
        cands = self._candidates()
        if not self._armed:
            # One approach, one grasp: after a release the hand is still at the object,
            # so wait until nothing is in the zone for a while before targeting again.
            if cands:
                self._clear_since_s = None
            elif self._clear_since_s is None:
                self._clear_since_s = t
            if self._clear_since_s is None or t - self._clear_since_s < cfg.rearm_clear_s:
                return events
            self._armed = True
            self._clear_since_s = None

        cur = self._target
        if cur is not None:
            zone = self._zone(cur)
            if not self._in_zone(zone, keep=True):
                events.append(self._event(t, frame, "target_lost", cur, reason="left_zone"))
                self._clear_target()
                cur = None
            elif _width_changed(cur.width_m, self._dwell_width_m):
                # Another object took the target's place inside the association gate
                # (one picked up, another beside it): the dwell so far was on the old
                # one, which the median width (robust to a stray frame) no longer
                # describes. Acquired again below, the track needs a whole dwell.
                events.append(
                    self._event(
                        t,
                        frame,
                        "target_lost",
                        cur,
                        reason="width_changed",
                        detail={"width_m": cur.width_m, "dwell_width_m": self._dwell_width_m},
                    )
                )
                self._clear_target()
                cur = None
        if cur is not None:
            cur_lateral = self._zone(cur).lateral_m
            challenger = next((c for c in cands if c[1] is not cur and c[1].observed), None)
            if challenger is not None and challenger[0] < cur_lateral - cfg.switch_margin_m:
                if self._challenger_id == challenger[1].id:
                    self._challenger_frames += 1
                else:
                    self._challenger_id, self._challenger_frames = challenger[1].id, 1
                if self._challenger_frames >= cfg.switch_confirm_frames:
                    events.append(self._event(t, frame, "target_lost", cur, reason="switched"))
                    self._clear_target()
                    events.append(self._acquire(t, frame, challenger[1], challenger[2]))
                    cur = self._target
            else:
                self._challenger_id, self._challenger_frames = None, 0
        if cur is None:
            # Acquire only on fresh evidence, never on a coasting prediction.
            fresh = next((c for c in cands if c[1].observed), None)
            if fresh is None:
                return events
            events.append(self._acquire(t, frame, fresh[1], fresh[2]))
            cur = self._target
        assert cur is not None
        events += self._advance_dwell(t, frame, cur, plane)
        return events

    def _acquire(self, t: float, frame: str, tr: Track, zone: _Zone) -> IntentEvent:
        self._target = tr
        self._state = IntentState.TRACKING_TARGET
        self._dwell_start_s = t
        self._dwell_width_m = tr.width_m
        self._window.clear()
        self._window_observed = 0
        self._rest_heights.clear()
        self._challenger_id, self._challenger_frames = None, 0
        return self._event(
            t, frame, "target", tr, detail={"along_m": zone.along_m, "lateral_m": zone.lateral_m}
        )

    def _clear_target(self) -> None:
        self._target = None
        self._dwell_start_s = None
        self._window.clear()
        self._window_observed = 0
        self._rest_heights.clear()
        self._challenger_id, self._challenger_frames = None, 0
        if self._state is IntentState.TRACKING_TARGET:
            self._state = IntentState.IDLE

    def _advance_dwell(
        self, t: float, frame: str, tr: Track, plane: tuple[Vec3, float] | None
    ) -> list[IntentEvent]:
        cfg = self.config
        assert self._dwell_start_s is not None
        self._window.append((t, tr.observed))
        self._window_observed += int(tr.observed)
        # Trailing window of one dwell: "observed in most frames" must hold for the whole
        # dwell, not only at its start and end.
        while self._window and self._window[0][0] < t - cfg.dwell_s:
            _, seen = self._window.popleft()
            self._window_observed -= int(seen)
        if tr.observed and plane is not None:
            n, d = plane
            self._rest_heights.append(float(n @ tr.grasp_center + d))
        held_s = t - self._dwell_start_s
        if held_s < cfg.dwell_s or not tr.observed:
            return []
        n_frames = len(self._window)
        fraction = self._window_observed / n_frames if n_frames else 0.0
        zone = self._zone(tr)
        if (
            n_frames < cfg.min_dwell_frames
            or fraction < cfg.min_observed_fraction
            or not self._in_zone(zone, keep=False)  # grasp inside the zone, not its margin
            or not self._graspable(tr)
            or not _widths_agree(tr)
        ):
            return []
        return [self._grasp(t, frame, tr, zone, held_s, fraction)]

    def _grasp(
        self, t: float, frame: str, tr: Track, zone: _Zone, held_s: float, fraction: float
    ) -> IntentEvent:
        targets, limits = motor_command_for_width(tr.width_m, self.config)
        rest = (
            float(np.median(np.fromiter(self._rest_heights, dtype=np.float64)))
            if self._rest_heights
            else None
        )
        detail = {
            "along_m": zone.along_m,
            "lateral_m": zone.lateral_m,
            "dwell_s": held_s,
            "observed_fraction": fraction,
        }
        if rest is not None:
            detail["rest_height_m"] = rest
        ev = IntentEvent(
            t,
            frame,
            "grasp",
            tr.id,
            centroid=_tuple3(tr.centroid),
            width=tr.width_m,
            grasp_points=(_tuple3(tr.grasp_points[0]), _tuple3(tr.grasp_points[1])),
            motor_targets=targets,
            current_limits_ma=limits,
            detail=detail,
        )
        _log.info(
            "grasp: track %d, width %.3f m, flexion %.2f", tr.id, tr.width_m, targets["flexion"]
        )
        self._state = IntentState.HOLDING
        self._held = tr
        self._held_point = tr.grasp_center.copy()
        self._rest_height_m = rest
        self._lifted = False
        self._reset_release()
        self._target = None
        self._dwell_start_s = None
        self._window.clear()
        self._window_observed = 0
        return ev

    # ------------------------------------------------------------------ holding and release

    def _update_holding(
        self, t: float, frame: str, plane: tuple[Vec3, float] | None, g: Vec3 | None
    ) -> list[IntentEvent]:
        cfg = self.config
        held = self._held
        assert held is not None and self._held_point is not None
        if not self._lifted and held.observed and any(tr is held for tr in self._tracks):
            # Until the lift the object is on the table where the detector sees it; its
            # last position before the lift is where it sits in the hand.
            self._held_point = held.grasp_center.copy()
        if plane is None or self._rest_height_m is None:
            self._reset_release()  # no table, no automatic release
            return []
        n, d = plane
        if g is not None:
            cos_tilt = abs(float(n @ g)) / float(np.linalg.norm(g))
            if cos_tilt < math.cos(cfg.table_max_tilt_rad):
                self._reset_release()  # not a level surface: a wall, a lap, a bad fit
                return []
        height_m = float(n @ self._held_point + d)
        above_rest_m = height_m - self._rest_height_m
        if not self._lifted:
            if above_rest_m >= cfg.lift_height_m:
                self._lifted = True  # from here on the held point is frozen
            return []
        if abs(above_rest_m) > cfg.release_height_tolerance_m:
            self._reset_release()
            return []
        held_still_s = self._still_for(t, n, d, g)
        if held_still_s < cfg.release_dwell_s:
            return []
        ev = self._release_event(
            t,
            frame,
            held,
            "gesture",
            detail={
                "height_m": height_m,
                "rest_height_m": self._rest_height_m,
                "still_s": held_still_s,
            },
        )
        self._end_cycle()
        return [ev]

    def _still_for(self, t: float, n: Vec3, d: float, g: Vec3 | None) -> float:
        """How long the camera has been still, ending with this frame.

        The window keeps only frames whose plane (and gravity) agree with every later
        frame in it; a frame that disagrees with the newest one drops itself and all
        before it. So the window's spread stays within tolerance and a slow drift
        shortens the window instead of restarting it. O(window) vectorised.
        """
        cfg = self.config
        win = self._still
        g_row = g if g is not None else np.full(3, np.nan)  # NaN compares as "agrees"
        if win:
            ns = np.array([w[1] for w in win])
            ds = np.array([w[2] for w in win])
            gs = np.array([w[3] for w in win])
            bad = (ns @ n < math.cos(cfg.release_still_angle_rad)) | (
                np.abs(ds - d) > cfg.release_still_distance_m
            )
            # Unit gravity directions: a sideways acceleration a tilts the measured
            # one by about a / g radians (the chord between two directions).
            still_chord = cfg.release_still_accel_mps2 / STANDARD_GRAVITY_MPS2
            bad |= np.linalg.norm(gs - g_row, axis=1) > still_chord
            hits = np.flatnonzero(bad)
            if hits.size:
                for _ in range(int(hits[-1]) + 1):
                    win.popleft()
        win.append((t, n, d, g_row))
        self._release_start_s = win[0][0]
        return t - win[0][0]

    def _reset_release(self) -> None:
        self._release_start_s = None
        self._still.clear()

    def _release_event(
        self,
        t: float,
        frame: str | None,
        tr: Track | None,
        reason: str,
        detail: dict[str, float] | None = None,
    ) -> IntentEvent:
        _, limits = motor_command_for_width(0.0, self.config)
        _log.info("release (%s): track %s", reason, tr.id if tr is not None else None)
        centroid = None
        if self._state is IntentState.HOLDING and self._held_point is not None:
            # Where the object is in the hand; the track itself may have coasted away.
            centroid = _tuple3(self._held_point)
        elif tr is not None:
            centroid = _tuple3(tr.centroid)
        return IntentEvent(
            t,
            frame,
            "release",
            tr.id if tr is not None else None,
            centroid=centroid,
            motor_targets={"flexion": 0.0, "extension": 1.0},
            current_limits_ma=limits,
            reason=reason,
            detail=detail or {},
        )

    def _drop_hold(self) -> None:
        """To IDLE, with no target and nothing held."""
        self._clear_target()
        self._state = IntentState.IDLE
        self._held = None
        self._held_point = None
        self._rest_height_m = None
        self._lifted = False
        self._reset_release()

    def _end_cycle(self) -> None:
        """A release: nothing held, and disarmed until the zone is clear."""
        self._drop_hold()
        self._armed = False
        self._clear_since_s = None

    # ------------------------------------------------------------------ staleness and events

    def _go_stale(
        self, t: float, frame: str | None, gap_s: float, reason: str = "frame_gap"
    ) -> list[IntentEvent]:
        _log.warning("no fresh frame for %.3f s (last %s): dwell restarts", gap_s, frame)
        events = [IntentEvent(t, frame, "stale", reason=reason, detail={"gap_s": gap_s})]
        if self._state is IntentState.TRACKING_TARGET and self._target is not None:
            # Never finish a dwell across a dropout: drop the target, re-acquire fresh.
            events.append(self._event(t, frame, "target_lost", self._target, reason="stale"))
            self._clear_target()
        self._reset_release()
        self._clear_since_s = None
        return events

    def _event(
        self,
        t: float,
        frame: str | None,
        kind: str,
        tr: Track,
        *,
        reason: str | None = None,
        detail: dict[str, float] | None = None,
    ) -> IntentEvent:
        return IntentEvent(
            t,
            frame,
            kind,
            tr.id,
            centroid=_tuple3(tr.centroid),
            reason=reason,
            detail=detail or {},
        )


#: The recent widths of a track agree when they span at most this much (metres), or
#: this fraction of their median: a box whose grip flips between its two sides agrees,
#: a 3 cm object replaced by a 9 cm one at the same place does not.
WIDTH_AGREEMENT_M = 0.015
WIDTH_AGREEMENT_FRACTION = 0.5


def _width_tolerance(width_m: float) -> float:
    """How far apart two readings of one object ``width_m`` wide may be."""
    return max(WIDTH_AGREEMENT_M, WIDTH_AGREEMENT_FRACTION * width_m)


def _width_changed(width_m: float, reference_m: float) -> bool:
    """Whether a target's median width has moved from the one it was acquired with by
    more than two readings of one object may differ."""
    return abs(width_m - reference_m) > _width_tolerance(min(width_m, reference_m))


def _widths_agree(tr: Track) -> bool:
    """Whether the widths the grasp's median comes from describe one object. A track
    can be handed another object (one picked up, another at its place within the
    association gate); until its widths agree, the median could be the old object's,
    and the glove would close to the wrong aperture."""
    src = tr._widths_whole if tr._widths_whole else tr._widths
    if not src:
        return False
    spread = max(src) - min(src)
    return spread <= _width_tolerance(tr.width_m)


def _norm(v: Vec3) -> float:
    return math.sqrt(float(v @ v))


def _tuple3(v: npt.ArrayLike) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).ravel()
    return (float(a[0]), float(a[1]), float(a[2]))
