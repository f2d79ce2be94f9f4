"""The per-frame PointGrasp pipeline: depth frame → objects with grasp points.

Stages (the paper's Sec. II-C, with the changes documented in
``docs/pipeline.md``):

1. depth → points (border band and depth range masked) — :func:`geometry.depth_to_points`
2. a coarse cloud for the plane and clustering: every ``coarse.stride_px``-th
   pixel (default), or voxel centroids (``coarse.voxel_m > 0``)
3. support plane by seeded RANSAC, constrained by gravity when given
4. convex hull of the plane inliers, extruded along the normal (prism crop)
5. DBSCAN objects on the coarse cloud; each object's full-resolution points
   are recovered from the depth image (``geometry.recover_objects``), after
   joining clusters that one surface runs between at full resolution (a
   grazing box top falls into strips at the coarse spacing; pixel-grid coarse
   clouds only, not with ``coarse.voxel_m > 0``)
6. per object (``geometry.grasp_object``; a cluster that is not an object is
   listed in ``FrameResult.rejected`` with the reason): optional outlier removal, the
   trimmed plane-aligned footprint, primitive fitting (sphere, upright/lying
   cylinder, box) chosen by residual, grasp from the fitted shape; the
   footprint's trimmed extent for irregular shapes
7. optional handle mode: a :class:`PartSegmenter` labels handle points and
   the paper's handle rule places the grasp on the handle.

All geometry runs in Rust (``pointgrasp._core``); this module only
orchestrates, with a handful of numpy calls per frame. Deterministic: the same frame and config give the
same result.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from pointgrasp import geometry as g
from pointgrasp.config import PipelineConfig
from pointgrasp.errors import DegenerateInputError, NoModelFoundError
from pointgrasp.io import D435_BASELINE_M, D435_SUBPIXEL_RMS_PX, Intrinsics
from pointgrasp.results import FrameResult, ObjectResult, OrientedBox, RejectedCluster

__all__ = ["ObjectCloud", "PartSegmenter", "Pipeline", "handle_grasp"]

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
#: Fitting more points than this adds time, not accuracy (noise already averages out).
MAX_FIT_POINTS = 1000
#: The focal length (px) the config's pixel counts and strides are set for: the
#: D435's at 848x480.
REFERENCE_FX_PX = Intrinsics.d435().fx
#: The D435's largest disparity search: its minimum range is fx * baseline / this
#: (facts.md: ~17-19 cm at 848x480, ~27 cm at 1280x720, ~10 cm at 424x240).
D435_MAX_DISPARITY_PX = 126.0


def sigma_per_m2(fx: float) -> float:
    """The D435's axial noise coefficient, sigma(z) = this * z^2, at focal length ``fx``
    (``io``'s model): the disparity error is in pixels of the depth stream's resolution."""
    return D435_SUBPIXEL_RMS_PX / (fx * D435_BASELINE_M)


def sensor_min_range_m(fx: float) -> float:
    """The D435's minimum range at focal length ``fx`` (nearer surfaces have no depth)."""
    return fx * D435_BASELINE_M / D435_MAX_DISPARITY_PX


def coarse_stride(stride_px: int, fx: float) -> int:
    """The coarse grid's pixel stride for a camera of focal length ``fx``.

    The samples must not be farther apart on a surface than ``stride_px`` puts
    them at 848x480: at 424x240 every third pixel is twice as far apart, and
    objects at 0.6 m fall apart into fragments in DBSCAN. So the stride
    shrinks with the focal length (the largest whose samples are at most 10 %
    farther apart than the reference's; never below 1), and never grows past
    ``stride_px`` (a finer camera just samples more finely).
    """
    # 10 % slack: a camera whose fx is a few percent short of the reference (424 px for
    # 848 wide) keeps the configured stride rather than dropping to 2/3 of it.
    return max(1, min(stride_px, int(1.1 * stride_px * fx / REFERENCE_FX_PX)))


def min_object_points(min_points: int, fx: float) -> int:
    """``cluster.min_object_points`` (set for 848x480) for a camera of focal length
    ``fx``: an object's pixel count scales with fx^2, so the same physical size
    (a 2 cm marker at 0.6 m) passes at any resolution. Never raised, never below 30."""
    scale = min(1.0, (fx / REFERENCE_FX_PX) ** 2)
    return min(min_points, max(30, round(min_points * scale)))


#: No depth camera of this kind sees this far (metres): a float image whose typical
#: depth is beyond it is in other units.
MAX_PLAUSIBLE_DEPTH_M = 20.0


def _check_metres(depth: F32) -> None:
    """Float depth is metres; one in millimetres would silently find nothing (every
    pixel beyond the range), so a typical depth past any sensor's range is an error.
    On a sparse sample of the image: microseconds."""
    sample = depth[::8, ::8]
    valid = sample[np.isfinite(sample) & (sample > 0)]
    median = float(np.median(valid)) if len(valid) else 0.0
    if median > MAX_PLAUSIBLE_DEPTH_M:
        raise ValueError(
            f"float depth must be in metres, but its median is {median:.0f}: "
            "millimetres? Pass the raw uint16 image (with depth_scale) or divide by 1000"
        )


@dataclass(frozen=True)
class CameraScale:
    """The config's camera-dependent values for one frame's intrinsics: pixel strides
    and counts set for 848x480 scaled to this focal length, and the D435 models."""

    stride: int
    min_object_points: int
    sigma_per_m2: float
    #: Nearer than this a surface has no depth: the config's floor, or the sensor's.
    min_range_m: float

    @classmethod
    def of(cls, cfg: PipelineConfig, fx: float) -> CameraScale:
        return cls(
            stride=coarse_stride(cfg.coarse.stride_px, fx) * cfg.depth.stride,
            min_object_points=min_object_points(cfg.cluster.min_object_points, fx),
            sigma_per_m2=sigma_per_m2(fx),
            min_range_m=max(cfg.depth.min_depth_m, sensor_min_range_m(fx)),
        )


def cluster_radius(eps_m: float, spacing_factor: float, stride: int, fx: float, z_m: F32) -> float:
    """DBSCAN's radius for coarse points at depths ``z_m``: ``eps_m``, or more
    where the coarse samples of a far object are farther apart than it can
    bridge. Neighbours lie ``stride * z / fx`` apart on a surface facing the
    camera and more on one seen at an angle, so the radius is at least
    ``spacing_factor`` times that at the far objects' depth (the 90th
    percentile of ``z_m``)."""
    if len(z_m) == 0 or spacing_factor <= 0:
        return eps_m
    # On every 4th point, by partition: np.quantile costs 65 us on 5000 points, this 5.
    z = z_m[::4]  # np.partition copies it
    k = int(0.9 * (len(z) - 1))
    z_far = float(np.partition(z, k)[k])
    return max(eps_m, spacing_factor * stride * z_far / fx)


#: A gravity-held plane with more points than this share of its inliers just under
#: it, inside its outline, cuts through the real table: no table (see
#: ``Pipeline._table_is_undercut``).
UNDERCUT_FRACTION = 0.05
UNDERCUT_DEPTH_M = 0.03
UNDERCUT_INSET_M = 0.04


@dataclass
class ObjectCloud:
    """What a :class:`PartSegmenter` sees of one object."""

    points: F32  # (N, 3) camera frame
    plane: F64  # table plane, normal toward the camera


class PartSegmenter(Protocol):
    """Labels each point of each object as body (0) or handle (1).

    Called once per frame with every object of the frame, so an implementation
    can batch them into one inference call.
    """

    def segment(self, objects: Sequence[ObjectCloud]) -> list[npt.NDArray[np.integer]]: ...


def _checked_masks(masks: list[npt.ArrayLike], sizes: list[int]) -> list[npt.NDArray[np.uint8]]:
    """A :class:`PartSegmenter`'s labels, checked: one 1-D mask per object, one label
    per point, each 0 (body) or 1 (handle). Anything else raises
    :class:`~pointgrasp.segmentation.ModelError` naming the object: zipping a short
    list dropped objects, and a probability or a third class counted as "handle"."""
    from pointgrasp.segmentation import ModelError

    if len(masks) != len(sizes):
        raise ModelError(f"the segmenter returned {len(masks)} masks for {len(sizes)} objects")
    checked = []
    for k, (mask, n) in enumerate(zip(masks, sizes)):
        m = np.asarray(mask)
        if m.shape != (n,):
            raise ModelError(f"the segmenter's mask {k} has shape {m.shape}, expected ({n},)")
        if not (np.issubdtype(m.dtype, np.integer) or m.dtype == np.bool_):
            raise ModelError(f"the segmenter's mask {k} is {m.dtype}, expected 0/1 integers")
        if m.size and (int(m.min()) < 0 or int(m.max()) > 1):
            raise ModelError(f"the segmenter's mask {k} has labels outside 0 (body) / 1 (handle)")
        checked.append(m.astype(np.uint8))
    return checked


def _unit(v: F64) -> F64:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


#: Footprint extents are trimmed quantiles, not min/max: the hull of noisy
#: points grows by the noise; trimming q per side and rescaling by 1/(1-2q)
#: is unbiased for a uniformly covered face (``plane_aligned_box(trim=q)``).
FOOTPRINT_TRIM = 0.004


#: Half-angle of the cone around the handle's minor axis in which
#: :func:`handle_grasp` takes its first contact (the farthest point in it). Within
#: 20 degrees a point is at most tan(20 deg) = 0.36 of its distance across the
#: handle along it, so the contact stays on the handle's side.
HANDLE_CONTACT_CONE_DEG = 20.0


def handle_grasp(
    points: F32,
    handle_mask: npt.NDArray[np.bool_],
    plane: F64,
    *,
    eps_m: float,
    min_points: int,
    min_cluster_points: int = 4,
) -> tuple[F64, F64, float, int] | None:
    """The paper's handle rule: DBSCAN-denoised handle points → PCA → a
    point along the minor axis from the handle centroid, and its mirror about the
    centroid, snapped to the nearest handle point. The minor axis is that of the
    handle's footprint on the table, and the point the farthest within
    ``HANDLE_CONTACT_CONE_DEG`` of it (the paper's "smallest angle" picked points
    next to the centroid on dense clouds, and the 3-D minor axis of a handle lying
    flat is the table normal). Against the true handle width, on the true handle
    points: 6 procedural handle objects x 10 views, RMSE 2.14 -> 0.25 cm; 9 YCB
    handle objects x 10 views, median error 7.7 -> 1.6 mm, 90th percentile 21.8 ->
    10.5 mm, RMSE 1.38 -> 1.57 cm (from the drill, 26 -> 42 mm; the other eight
    improve), by ``experiments/handle_width.py``. Both are then moved along
    the table normal to the centroid's height, so the grasp runs parallel to the
    table like every other: the snapped points may lie at different heights on a
    handle (a mug's loop), which tilted the axis (|axis . n| 0.47 at the 90th
    percentile on the YCB handle objects) and measured part of the handle's
    height as its width. Returns (grasp_points (2,3), handle_centroid, width,
    handle_point_count) or None without a usable handle: fewer than
    ``min_cluster_points`` in the largest DBSCAN cluster, the one the grasp is made
    on (a 5-point speck among scattered predictions made a 0.5 mm "handle").
    """
    hp = np.ascontiguousarray(points[handle_mask])
    if len(hp) < max(min_points, 4):
        return None
    labels = g.dbscan(hp, eps_m, min_points)
    clustered = labels[labels >= 0]
    if len(clustered) == 0:
        return None
    sizes = np.bincount(clustered)
    largest = sizes.argmax()
    if sizes[largest] < max(min_cluster_points, 4):
        return None
    hp = np.ascontiguousarray(hp[labels == largest])
    try:
        centroid, _, _ = g.pca(hp)
    except DegenerateInputError:
        return None
    n = _unit(plane[:3])
    # The handle's footprint on the table, in the plane basis the hull uses: the grasp
    # runs parallel to the table, and on a handle lying flat the 3-D minor axis is the
    # table normal, whose leftover horizontal part is noise (a random direction).
    flat = g.plane_coordinates(hp, plane)
    flat -= flat.mean(axis=0)  # the centroid's projection (the projection is affine)
    _, eig = np.linalg.eigh(flat.T @ flat)  # ascending eigenvalues
    minor = eig[:, 0]
    norms = np.linalg.norm(flat, axis=1)
    ok = norms > 1e-6
    if not ok.any():
        return None
    cos = np.full(len(hp), -2.0)
    cos[ok] = np.abs(flat[ok] @ minor) / norms[ok]
    # The paper's point "closest in angle to the minor axis" is ill-posed on a dense
    # cloud: many points lie on that line, 1 mm from the centroid as well as on the
    # handle's side. The contact is the farthest point of the cone around the axis.
    cone = np.flatnonzero(cos >= math.cos(math.radians(HANDLE_CONTACT_CONE_DEG)))
    if len(cone):
        p0 = hp[cone[int(np.argmax(norms[cone]))]].astype(np.float64)
    else:
        p0 = hp[int(np.argmax(cos))].astype(np.float64)
    mirror = 2 * centroid - p0
    p1 = hp[int(np.argmin(np.linalg.norm(hp - mirror, axis=1)))].astype(np.float64)
    points = np.stack([p0, p1])
    points -= np.outer((points - centroid) @ n, n)  # to the centroid's height
    return points, centroid, float(np.linalg.norm(points[1] - points[0])), len(hp)


#: A cluster is the floor of a container around it (the inside bottom of a cup)
#: when it is flat (at most this thick) ...
CONTAINED_MAX_THICKNESS_M = 0.006
#: ... and low (its top at most this high above the table), ...
CONTAINED_MAX_TOP_M = 0.015
#: ... the container's walls rise at least this far above it, ...
CONTAINED_MIN_WALL_M = 0.02
#: ... it covers at most this fraction of the container's footprint rectangle
#: (a floor seen past the near rim is a sliver of it; a cup seen from straight
#: above shows its whole inside, and the ring and disk together fit a sphere
#: 11 cm across an 8 cm cup, so they are left apart: two grasps as wide as the
#: cup's outside and inside) ...
CONTAINED_MAX_AREA_FRACTION = 0.35
#: ... and the container is cup-sized: its footprint rectangle's shorter side at
#: most this (a pitcher is 15 cm across; a tray, a pan or a plate is wider, and
#: a key, a card or a coin lying in one is an object, not its floor).
CONTAINED_MAX_CONTAINER_M = 0.17
#: ... this fraction of its points lies inside the container's footprint hull ...
CONTAINED_FRACTION = 0.9
#: ... and the container's points surround its centre on the table, with no
#: angular gap wider than this (a banana's concave side or a hammer's head leaves
#: a half-plane open around a small object lying next to it).
CONTAINED_MAX_GAP_DEG = 120.0
#: Points of each cluster the hull and angular tests look at, at most (evenly
#: spaced in cluster order: the share inside and the widest gap barely move).
CONTAINED_SAMPLE = 512


def merge_contained(
    points: F32, labels: npt.NDArray[np.int32], plane: F64
) -> npt.NDArray[np.int32]:
    """Clusters that are the floor of a container, relabelled as the container.

    An open cup seen from above shows its inside bottom over the near rim, apart
    from its outside (the rim's top lies in the stereo shadow): DBSCAN made it an
    object of its own, a 2.6 cm "box" inside an 8 cm mug, which a hand aimed at
    the cup's middle would be closed on. Only a flat, low cluster (thinner than
    :data:`CONTAINED_MAX_THICKNESS_M`, no higher than :data:`CONTAINED_MAX_TOP_M`)
    inside a taller, cup-sized cluster's footprint (:data:`CONTAINED_FRACTION`,
    :data:`CONTAINED_MAX_CONTAINER_M`) and surrounded by it on the table
    (:data:`CONTAINED_MAX_GAP_DEG`) joins it:
    anything with a height of its own — a box, a ball, a knife, a marker lying in a
    tray, a bowl or a pan — is an object the user may reach for and stays one (a
    test that joined every cluster inside a container and no higher than it took
    them all into their trays). The cup's inside wall, as wide as the cup, stays
    a cluster of its own.

    O(n log n) for the n points (a sort by cluster), then per pair of clusters
    scalar tests first (thickness, heights, bounding rectangles); only a pair that
    passes those runs the hull and angular tests, on at most
    :data:`CONTAINED_SAMPLE` points of each side.
    """
    if len(labels) < 2:
        return labels
    order = np.argsort(labels, kind="stable")
    sorted_labels = labels[order]
    change = np.empty(len(labels), dtype=bool)
    change[0] = True
    np.not_equal(sorted_labels[1:], sorted_labels[:-1], out=change[1:])
    starts = np.flatnonzero(change)
    keep = sorted_labels[starts] >= 0  # not the noise run
    ends = np.append(starts[1:], len(labels))[keep]
    starts, ids = starts[keep], sorted_labels[starts[keep]]
    if len(ids) < 2:
        return labels
    # np.take: a third of the time of fancy indexing on (N, 3) rows.
    by_cluster = np.take(points, order, axis=0)
    n = _unit(np.asarray(plane[:3], dtype=np.float64))
    # f32 heights: compared with millimetre tolerances.
    height = by_cluster @ n.astype(np.float32) + np.float32(plane[3] / np.linalg.norm(plane[:3]))
    flat = g.plane_coordinates(by_cluster, plane)
    # Per cluster, in one pass each: its top and bottom and its bounding rectangle.
    top = np.maximum.reduceat(height, starts)
    bottom = np.minimum.reduceat(height, starts)
    lo = np.minimum.reduceat(flat, starts, axis=0)
    hi = np.maximum.reduceat(flat, starts, axis=0)
    floors = np.flatnonzero(
        (top - bottom <= CONTAINED_MAX_THICKNESS_M) & (top <= CONTAINED_MAX_TOP_M)
    )
    if len(floors) == 0:
        return labels
    # Python floats from here on: the pair loop is scalar work, where numpy's
    # per-call overhead (micro-seconds) would be most of its time.
    tops = top.tolist()
    box = [(*a, *b) for a, b in zip(lo.tolist(), hi.tolist())]
    area = [(b[2] - b[0]) * (b[3] - b[1]) for b in box]
    # Cup-sized clusters only, the largest first.
    containers = sorted(
        (
            j
            for j, b in enumerate(box)
            if min(b[2] - b[0], b[3] - b[1]) <= CONTAINED_MAX_CONTAINER_M
        ),
        key=lambda j: -area[j],
    )

    def sample(j: int) -> slice:
        """At most about CONTAINED_SAMPLE of cluster j's rows, evenly spaced."""
        return slice(starts[j], ends[j], max(1, (ends[j] - starts[j]) // CONTAINED_SAMPLE))

    hulls: dict[int, tuple[F64, F64] | None] = {}
    out = labels.copy()
    for f in floors.tolist():
        fx0, fy0, fx1, fy1 = box[f]
        for c in containers:
            if c == f or tops[c] < tops[f] + CONTAINED_MIN_WALL_M:
                continue
            if area[f] > CONTAINED_MAX_AREA_FRACTION * area[c]:
                continue
            # Mostly inside the hull means mostly inside its bounding rectangle.
            cx0, cy0, cx1, cy1 = box[c]
            overlap = max(0.0, min(fx1, cx1) - max(fx0, cx0)) * max(
                0.0, min(fy1, cy1) - max(fy0, cy0)
            )
            if overlap < CONTAINED_FRACTION * (fx1 - fx0) * (fy1 - fy0):
                continue
            if c not in hulls:
                rim = np.ascontiguousarray(flat[sample(c)])
                try:
                    hulls[c] = (rim, rim[g.convex_hull_2d(rim)])
                except DegenerateInputError:
                    hulls[c] = None  # collinear: no area to hold anything
            if hulls[c] is None:
                continue
            rim, hull = hulls[c]
            # The core's prism test, on any height: the hull is in the plane's basis.
            floor_pts = np.ascontiguousarray(by_cluster[sample(f)])
            inside = g.prism_crop(floor_pts, plane, hull, min_height=-1.0, max_height=1.0)
            if len(inside) < CONTAINED_FRACTION * len(floor_pts):
                continue
            around = rim - flat[sample(f)].mean(axis=0)
            angles = np.sort(np.arctan2(around[:, 1], around[:, 0]))
            gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * math.pi]))
            if math.degrees(float(gaps.max())) > CONTAINED_MAX_GAP_DEG:
                continue
            out[labels == ids[f]] = ids[c]
            break
    return out


class Pipeline:
    """Depth frame → :class:`FrameResult`. Reuse one instance across frames."""

    def __init__(
        self, config: PipelineConfig | None = None, *, segmenter: PartSegmenter | None = None
    ):
        self.config = config or PipelineConfig()
        self.config.validate()
        if segmenter is None and self.config.handle.mode == "auto":
            # The shipped ONNX model (or handle.model_path); loaded on first use.
            from pointgrasp.segmentation import OnnxPartSegmenter

            segmenter = OnnxPartSegmenter(self.config.handle.model_path)
        self.segmenter = segmenter

    # ---- public ---------------------------------------------------------------

    def process(
        self,
        depth: npt.NDArray[np.uint16] | F32,
        intrinsics: Intrinsics,
        color: npt.NDArray[np.uint8] | None = None,
        gravity: npt.ArrayLike | None = None,
        *,
        frame: str = "",
        depth_scale: float = 1000.0,
        timestamp_s: float | None = None,
    ) -> FrameResult:
        """Find the table, the objects on it, and a grasp for each.

        ``depth``: (H, W) uint16 raw units (``depth_scale`` per metre) or
        float32 metres. ``gravity``: optional camera-frame vector along
        gravity (either sign); it constrains the table normal.
        """
        cfg = self.config
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        depth = np.asarray(depth)
        if depth.ndim != 2:
            raise ValueError(f"depth must be a 2-D image, got shape {depth.shape}")
        intrinsics.check_image(depth.shape)
        if color is not None and np.asarray(color).shape[:2] != depth.shape:
            raise ValueError(
                f"color image {np.asarray(color).shape[:2]} does not match depth {depth.shape}"
            )
        gravity_vector = None if gravity is None else np.asarray(gravity, dtype=np.float64)
        if gravity_vector is not None and gravity_vector.shape != (3,):
            # A wrong shape is a caller's bug, not a bad IMU sample (those are ignored).
            raise ValueError(f"gravity must be a 3-vector, got shape {gravity_vector.shape}")
        if depth.dtype == np.float64:
            depth = depth.astype(np.float32)
        depth = np.ascontiguousarray(depth)
        if depth.dtype == np.float32:
            _check_metres(depth)

        def lap(name: str, since: float) -> float:
            now = time.perf_counter()
            timings[name] = (now - since) * 1e3
            return now

        scale = CameraScale.of(cfg, intrinsics.fx)
        stride = scale.stride
        pts, pix = g.depth_to_points(
            depth,
            intrinsics.fx,
            intrinsics.fy,
            intrinsics.cx,
            intrinsics.cy,
            depth_scale=depth_scale,
            min_depth_m=cfg.depth.min_depth_m,
            max_depth_m=cfg.depth.max_depth_m,
            border_px=cfg.depth.border_px,
            stride=stride,
        )
        t = lap("points", t0)
        empty = FrameResult(frame, None, [], timings, timestamp_s)
        if len(pts) < cfg.plane.min_inliers:
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return empty
        if cfg.coarse.voxel_m > 0:
            pts, vmap = g.voxel_down_sample(pts, cfg.coarse.voxel_m)
            first = np.zeros(len(pts), dtype=np.uint32)
            first[vmap[::-1]] = pix[::-1]  # a representative pixel per voxel
            pix = first
            t = lap("voxel", t)
        prior = None
        if gravity is not None:
            prior = gravity_vector
            if not np.all(np.isfinite(prior)) or np.linalg.norm(prior) < 1e-6:
                prior = None  # a broken IMU sample must not break the frame
        # The table's plane and outline need its shape, not every sample: RANSAC,
        # the refit and the hull run on every sample_stride-th coarse point (the
        # crop below still tests all of them).
        stride_p = cfg.plane.sample_stride
        plane_pts = np.ascontiguousarray(pts[::stride_p]) if stride_p > 1 else pts
        try:
            plane, inliers, _ = g.segment_plane(
                plane_pts,
                distance_threshold=cfg.plane.distance_threshold_m,
                max_iterations=cfg.plane.max_iterations,
                confidence=cfg.plane.confidence,
                seed=cfg.plane.seed,
                prior_normal=prior,
                max_angle_deg=cfg.plane.max_angle_deg,
            )
        except (NoModelFoundError, DegenerateInputError):
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return empty
        t = lap("plane", t)
        if len(inliers) * stride_p < cfg.plane.min_inliers or len(
            inliers
        ) < cfg.plane.min_inlier_fraction * len(plane_pts):
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return empty
        try:
            # The hull moves by at most a few samples' spacing at the table's rim.
            polygon, _, _ = g.plane_hull(plane_pts, plane, inliers)
        except DegenerateInputError:
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return empty
        t = lap("hull", t)
        # Range-adaptive floor: near the camera the D435 resolves a fork 3 mm
        # thick; far away the table's own noise would pass a fixed low bar.
        above = g.prism_crop(
            pts,
            plane,
            polygon,
            min_height=cfg.prism.min_height_m,
            max_height=cfg.prism.max_height_m,
            margin=cfg.prism.margin_m,
            noise_sigmas=cfg.prism.noise_sigmas,
            sigma_per_m2=scale.sigma_per_m2,
        )
        t = lap("crop", t)
        if prior is not None and self._table_is_undercut(plane, plane_pts, inliers, scale):
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return empty
        objects: list[ObjectResult] = []
        rejected: list[RejectedCluster] = []
        if len(above) >= cfg.cluster.min_points:
            # np.take: a third of the time of fancy indexing on (N, 3) rows.
            above_pts = np.take(pts, above, axis=0)
            eps_m = cluster_radius(
                cfg.cluster.eps_m,
                cfg.cluster.eps_spacing_factor,
                stride,
                intrinsics.fx,
                above_pts[:, 2],
            )
            labels = merge_contained(
                above_pts, g.dbscan(above_pts, eps_m, cfg.cluster.min_points), plane
            )
            t = lap("cluster", t)
            clouds = self._recover(
                depth,
                depth_scale,
                intrinsics,
                above_pts,
                np.take(pix, above),
                labels,
                plane,
                scale=scale,
                eps_m=eps_m,
            )
            t = lap("recover", t)
            objects, rejected = self._objects(clouds, plane, depth.shape, scale)
            t = lap("objects", t)
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FrameResult(frame, plane, objects, timings, timestamp_s, rejected)

    # ---- full-resolution recovery ---------------------------------------------

    def _recover(
        self,
        depth: npt.NDArray[np.uint16] | F32,
        depth_scale: float,
        intr: Intrinsics,
        coarse_pts: F32,
        coarse_pix: npt.NDArray[np.uint32],
        labels: npt.NDArray[np.int32],
        plane: F64,
        *,
        scale: CameraScale,
        eps_m: float,
    ) -> list[tuple[F32, npt.NDArray[np.uint32]]]:
        """Each cluster's full-resolution points (``geometry.recover_objects``):
        the pixels of its bounding box (grown by the coarse stride) whose points
        are in the height band above the table and within ``eps_m`` of the cluster's
        coarse points."""
        cfg = self.config
        pts, pix, offsets, _ = g.recover_objects(
            depth,
            intr.fx,
            intr.fy,
            intr.cx,
            intr.cy,
            plane,
            coarse_pts,
            coarse_pix,
            labels,
            coarse_stride=scale.stride,
            radius_m=eps_m,
            depth_scale=depth_scale,
            min_depth_m=cfg.depth.min_depth_m,
            max_depth_m=cfg.depth.max_depth_m,
            border_px=cfg.depth.border_px,
            stride=cfg.depth.stride,
            min_height_m=cfg.prism.min_height_m,
            noise_sigmas=cfg.prism.noise_sigmas,
            sigma_per_m2=scale.sigma_per_m2,
            max_height_m=cfg.prism.max_height_m,
            min_object_points=scale.min_object_points,
            # A surface seen at a grazing angle falls into strips at the coarse
            # spacing; its full-resolution pixels join them (not after voxel
            # down-sampling: the coarse points are then off the pixel grid).
            join_surfaces=cfg.coarse.voxel_m == 0,
        )
        return [(pts[a:b], pix[a:b]) for a, b in zip(offsets[:-1], offsets[1:])]

    # ---- per object -------------------------------------------------------------

    def _table_is_undercut(
        self,
        plane: F64,
        plane_pts: F32,
        inliers: npt.NDArray[np.uint32],
        scale: CameraScale,
    ) -> bool:
        """Whether many points lie just under the plane, well inside its outline.

        Nothing can be seen through a table. A plane held within ``max_angle_deg`` of a
        gravity estimate that is off (a miscalibrated IMU, the wrist accelerating) can
        instead cut through the real table a few degrees off: a strip of it becomes the
        "table", the part rising above it phantom objects, and the part sinking below it
        this test. Counted: points under the plane by more than the objects' noise floor
        and at most ``UNDERCUT_DEPTH_M`` (3 cm), at least ``UNDERCUT_INSET_M`` (4 cm)
        inside the outline. Surfaces at a table's edge (its front face, a wall or a
        screen leaning behind it) are under the top only near the outline: within
        3 cm of depth, 4 cm inside means leaning more than 53 degrees under the top.
        A true table has next to none; every misled plane of the tests had a fifth of
        its inliers' count or more (a 2 cm inset also counted 18 % for a surface
        leaning 45 degrees behind a table's far edge).
        """
        cfg = self.config
        # On the plane's own samples (every sample_stride-th coarse point), against its
        # inliers among them: a quarter of the work, and the shares separate by far.
        try:
            polygon, _, _ = g.plane_hull(plane_pts, plane, inliers)
        except DegenerateInputError:
            return False
        # prism_crop measures heights toward the camera whichever sign the plane has,
        # so "under the table" is a band of negative heights; the noise floor then
        # lowers its top to -noise_sigmas * sigma(z) (the band's side of the plane).
        below = g.prism_crop(
            plane_pts,
            plane,
            polygon,
            min_height=-UNDERCUT_DEPTH_M,
            max_height=-max(cfg.prism.min_height_m, 0.0),
            margin=-UNDERCUT_INSET_M,
            noise_sigmas=cfg.prism.noise_sigmas,
            sigma_per_m2=scale.sigma_per_m2,
        )
        return len(below) > UNDERCUT_FRACTION * len(inliers)

    def _objects(
        self,
        clouds: list[tuple[F32, npt.NDArray[np.uint32]]],
        plane: F64,
        shape: tuple[int, ...],
        scale: CameraScale,
    ) -> tuple[list[ObjectResult], list[RejectedCluster]]:
        cfg = self.config
        masks: list[npt.NDArray[np.integer] | None] = [None] * len(clouds)
        if self.segmenter is not None and cfg.handle.mode == "auto" and clouds:
            labels = self.segmenter.segment([ObjectCloud(c, plane) for c, _ in clouds])
            masks = list(_checked_masks(list(labels), [len(c) for c, _ in clouds]))
        results: list[ObjectResult] = []
        rejected: list[RejectedCluster] = []
        grasp_options = self._grasp_options(scale)
        for (obj, opix), mask in zip(clouds, masks):
            r = self._analyse(obj, opix, plane, shape, mask, grasp_options, scale)
            if isinstance(r, RejectedCluster):
                rejected.append(r)
            else:
                r.id = len(results)
                results.append(r)
        return results, rejected

    def _analyse(
        self,
        obj: F32,
        opix: npt.NDArray[np.uint32],
        plane: F64,
        shape: tuple[int, ...],
        part_mask: npt.NDArray[np.integer] | None,
        grasp_options: dict[str, float | int],
        scale: CameraScale,
    ) -> ObjectResult | RejectedCluster:
        cfg = self.config
        truncated = self._truncated(obj, opix, shape, scale.min_range_m)
        # Footprint, size and height checks, primitive fits and the grasp: Rust
        # (pg_core::grasp); {"rejected": why} when the cluster is not an object.
        m = g.grasp_object(obj, plane, **grasp_options)
        # Cut by the border and long: most likely furniture going on out of view.
        long_cut = (
            "box" in m
            and truncated
            and float(np.max(m["box"]["extent"][:2])) > cfg.cluster.max_truncated_extent_m
        )
        if "rejected" in m or long_cut:
            why = m.get("rejected", "too_large")
            return RejectedCluster(why, obj.mean(axis=0, dtype=np.float64), len(obj), truncated)
        box = OrientedBox(m["box"]["center"], m["box"]["extent"], m["box"]["rotation"])
        centroid = m["centroid"]
        # A part mask is one 0/1 label per point of ``obj`` (_checked_masks).
        parts = part_mask
        if part_mask is not None:
            hm = part_mask.astype(bool)
            if (
                hm.sum() >= cfg.handle.min_handle_points
                and hm.mean() >= cfg.handle.min_handle_fraction
            ):
                hg = handle_grasp(
                    obj,
                    hm,
                    plane,
                    eps_m=cfg.handle.dbscan_eps_m,
                    min_points=cfg.handle.dbscan_min_points,
                    min_cluster_points=cfg.handle.min_handle_points,
                )
                # As narrow as a handle, or it is body points taken for the handle
                # (see the config): the object's simple-mode grasp instead.
                if hg is not None and hg[2] <= cfg.handle.max_handle_width_m:
                    gp, hc, width, hcount = hg
                    axis = _unit(gp[1] - gp[0])
                    return ObjectResult(
                        0,
                        "handle",
                        "irregular",
                        centroid,
                        gp,
                        width,
                        axis,
                        box,
                        len(obj),
                        min(1.0, hcount / 200.0),
                        truncated,
                        hc,
                        hcount,
                        opix,
                        parts,
                    )
        return ObjectResult(
            0,
            "simple",
            m["shape"],
            centroid,
            m["grasp_points"],
            float(m["width"]),
            m["axis"],
            box,
            len(obj),
            float(m["confidence"]),
            truncated,
            pixels=opix,
            part_labels=parts,
        )

    def _grasp_options(self, scale: CameraScale) -> dict[str, float | int]:
        """The config, as ``geometry.grasp_object`` keywords, for one camera."""
        cfg = self.config
        return {
            "max_fit_points": MAX_FIT_POINTS,
            "outlier_neighbours": cfg.outlier.nb_neighbors,
            "outlier_std_ratio": cfg.outlier.std_ratio,
            "min_kept_points": scale.min_object_points // 2,
            "footprint_trim": FOOTPRINT_TRIM,
            "min_extent_m": cfg.cluster.min_object_extent_m,
            "max_extent_m": cfg.cluster.max_object_extent_m,
            "min_height_m": cfg.prism.min_height_m,
            "noise_sigmas": cfg.prism.noise_sigmas,
            "sigma_per_m2": scale.sigma_per_m2,
            "seed": cfg.shape.seed,
            "iterations": cfg.shape.fit_iterations,
            "threshold": cfg.shape.fit_threshold_m,
            "min_inlier_fraction": cfg.shape.min_inlier_fraction,
            "simpler_shape_tolerance": cfg.shape.simpler_shape_tolerance,
            "irregular_rms_m": cfg.shape.irregular_rms_m,
            "elongation_ratio": cfg.shape.elongation_ratio,
            "irregular_elongation_ratio": cfg.shape.irregular_elongation_ratio,
        }

    def _truncated(
        self, obj: F32, opix: npt.NDArray[np.uint32], shape: tuple[int, ...], min_range_m: float
    ) -> bool:
        cfg = self.config
        h, w = shape[:2]
        u = opix % w
        v = opix // w
        edge = cfg.depth.border_px + 2
        if u.min() < edge or v.min() < edge or u.max() >= w - edge or v.max() >= h - edge:
            return True
        # Near the minimum range the object's near side may have no depth.
        return bool(obj[:, 2].min() < min_range_m + cfg.depth.truncation_margin_m)
