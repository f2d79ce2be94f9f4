"""The per-frame PointGrasp pipeline: depth frame → objects with grasp points.

Stages (the paper's Sec. II-C, with the changes documented in
``docs/pipeline.md``):

1. depth → points (border band and depth range masked) — :func:`geometry.depth_to_points`
2. voxel down-sampling (plane and clustering run on voxel centroids)
3. support plane by seeded RANSAC, constrained by gravity when given
4. convex hull of the plane inliers, extruded along the normal (prism crop)
5. DBSCAN objects; each object's full-resolution points are recovered
   through the voxel map
6. per object: statistical outlier removal, primitive fitting (sphere,
   upright/lying cylinder, box) chosen by residual, grasp from the fitted
   shape; plane-aligned footprint box for irregular shapes
7. optional handle mode: a :class:`PartSegmenter` labels handle points and
   the paper's handle rule places the grasp on the handle.

All heavy geometry runs in Rust (``pointgrasp._core``); this module only
orchestrates with numpy. Deterministic: the same frame and config give the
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
from pointgrasp.io import Intrinsics
from pointgrasp.results import FrameResult, ObjectResult, OrientedBox

__all__ = ["ObjectCloud", "PartSegmenter", "Pipeline", "handle_grasp"]

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
#: Fitting more points than this adds time, not accuracy (noise already averages out).
MAX_FIT_POINTS = 1000
#: D435 axial noise model (facts.md): sigma(z) = z^2 * s / (fx * B).
D435_SUBPIXEL_PX = 0.08
D435_BASELINE_M = 0.05
_SIMPLICITY = {"sphere": 0, "cylinder": 1, "box": 2}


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


def _unit(v: F64) -> F64:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def _sigma_m(z_m: npt.ArrayLike, fx_px: float = 450.0) -> npt.NDArray[np.float64]:
    """D435 axial depth noise at range z (facts.md), elementwise."""
    z = np.asarray(z_m, dtype=np.float64)
    return z * z * D435_SUBPIXEL_PX / (fx_px * D435_BASELINE_M)


def _heights(points: npt.ArrayLike, plane: F64) -> npt.NDArray[np.float64]:
    """Signed heights above ``plane`` (positive toward the camera), in metres."""
    norm = float(np.linalg.norm(plane[:3]))
    return np.asarray(points, dtype=np.float64) @ (plane[:3] / norm) + plane[3] / norm


#: Footprint extents are trimmed quantiles, not min/max: the hull of noisy
#: points grows by the noise; trimming q per side and rescaling by 1/(1-2q)
#: is unbiased for a uniformly covered face.
FOOTPRINT_TRIM = 0.004


def _robust_footprint(pts: F32, box: OrientedBox) -> OrientedBox:
    rot = np.asarray(box.rotation, dtype=np.float64)
    local = (pts.astype(np.float64) - box.center) @ rot[:, :2]
    lo = np.quantile(local, FOOTPRINT_TRIM, axis=0)
    hi = np.quantile(local, 1 - FOOTPRINT_TRIM, axis=0)
    mid = (lo + hi) / 2
    extent = np.asarray(box.extent, dtype=np.float64).copy()
    extent[:2] = np.minimum((hi - lo) / (1 - 2 * FOOTPRINT_TRIM), extent[:2])
    center = box.center + rot[:, :2] @ mid
    return OrientedBox(center, extent, rot)


def handle_grasp(
    points: F32, handle_mask: npt.NDArray[np.bool_], plane: F64, *, eps_m: float, min_points: int
) -> tuple[F64, F64, float, int] | None:
    """The paper's handle rule: DBSCAN-denoised handle points → PCA → the
    point whose vector from the handle centroid makes the smallest angle with
    the minor axis (taken parallel to the table), and its mirror about the
    centroid, snapped to the nearest handle point. Returns (grasp_points (2,3),
    handle_centroid, width, handle_point_count) or None without a usable handle.
    """
    hp = np.ascontiguousarray(points[handle_mask])
    if len(hp) < max(min_points, 4):
        return None
    labels = g.dbscan(hp, eps_m, min_points)
    if (labels >= 0).sum() < 4:
        return None
    largest = np.bincount(labels[labels >= 0]).argmax()
    hp = np.ascontiguousarray(hp[labels == largest])
    try:
        centroid, _, axes = g.pca(hp)
    except DegenerateInputError:
        return None
    n = _unit(plane[:3])
    minor = axes[2] - n * float(axes[2] @ n)  # parallel to the table
    if np.linalg.norm(minor) < 1e-6:
        minor = axes[1] - n * float(axes[1] @ n)
    minor = _unit(minor)
    vec = hp.astype(np.float64) - centroid
    norms = np.linalg.norm(vec, axis=1)
    ok = norms > 1e-6
    if not ok.any():
        return None
    cos = np.full(len(hp), -2.0)
    cos[ok] = np.abs(vec[ok] @ minor) / norms[ok]
    p0 = hp[int(np.argmax(cos))].astype(np.float64)
    mirror = 2 * centroid - p0
    p1 = hp[int(np.argmin(np.linalg.norm(hp - mirror, axis=1)))].astype(np.float64)
    return np.stack([p0, p1]), centroid, float(np.linalg.norm(p1 - p0)), len(hp)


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
        if depth.dtype == np.float64:
            depth = depth.astype(np.float32)
        depth = np.ascontiguousarray(depth)

        def lap(name: str, since: float) -> float:
            now = time.perf_counter()
            timings[name] = (now - since) * 1e3
            return now

        stride = cfg.coarse.stride_px * cfg.depth.stride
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
            prior = np.asarray(gravity, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(prior)) or np.linalg.norm(prior) < 1e-6:
                prior = None  # a broken IMU sample must not break the frame
        try:
            plane, inliers, _ = g.segment_plane(
                pts,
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
        if len(inliers) < cfg.plane.min_inliers or len(
            inliers
        ) < cfg.plane.min_inlier_fraction * len(pts):
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return empty
        try:
            # Every hull_stride-th inlier: the hull moves by at most a few pixels'
            # spacing at the table's rim, and its sort is that many times shorter.
            polygon, _, _ = g.plane_hull(pts, plane, inliers[:: cfg.plane.hull_stride])
        except DegenerateInputError:
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return empty
        t = lap("hull", t)
        above = g.prism_crop(
            pts,
            plane,
            polygon,
            min_height=cfg.prism.min_height_m,
            max_height=cfg.prism.max_height_m,
            margin=cfg.prism.margin_m,
        )
        # Range-adaptive floor: near the camera the D435 resolves a fork 3 mm
        # thick; far away the table's own noise would pass a fixed low bar.
        h = _heights(pts[above], plane)
        above = above[h >= self._min_height(pts[above, 2])]
        t = lap("crop", t)
        objects: list[ObjectResult] = []
        if len(above) >= cfg.cluster.min_points:
            above_pts = np.ascontiguousarray(pts[above])
            labels = g.dbscan(above_pts, cfg.cluster.eps_m, cfg.cluster.min_points)
            t = lap("cluster", t)
            clouds = self._recover(
                depth, depth_scale, intrinsics, above_pts, pix[above], labels, plane
            )
            t = lap("recover", t)
            objects = self._objects(clouds, plane, intrinsics, depth.shape)
            t = lap("objects", t)
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FrameResult(frame, plane, objects, timings, timestamp_s)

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
    ) -> list[tuple[F32, npt.NDArray[np.uint32]]]:
        """Each cluster's full-resolution points: the pixels of its bounding
        box (grown by the coarse stride) whose points are above the table and
        within eps of the cluster's coarse points."""
        cfg = self.config
        h_img, w_img = depth.shape
        s = cfg.coarse.stride_px * cfg.depth.stride
        b = cfg.depth.border_px
        valid = labels >= 0
        if not valid.any():
            return []
        # Coarse label image: every coarse sample's cluster (-1 none) and point, so
        # most full-resolution pixels are assigned by an O(1) look-up of their
        # nearest coarse sample; only the rest need a neighbour search.
        hc, wc = (h_img + s - 1) // s, (w_img + s - 1) // s
        coarse_label = np.full((hc, wc), -1, dtype=np.int32)
        coarse_xyz = np.zeros((hc, wc, 3), dtype=np.float32)
        cu, cv = coarse_pix % w_img // s, coarse_pix // w_img // s
        coarse_label[cv, cu] = labels
        coarse_xyz[cv, cu] = coarse_pts
        eps2 = cfg.cluster.eps_m**2
        order = np.flatnonzero(valid)[np.argsort(labels[valid], kind="stable")]
        counts = np.bincount(labels[valid])
        clouds = []
        for idx in np.split(order, np.cumsum(counts)[:-1]):
            if len(idx) * s * s < cfg.cluster.min_object_points:
                continue
            u = coarse_pix[idx] % w_img
            v = coarse_pix[idx] // w_img
            u0, u1 = max(int(u.min()) - s, b), min(int(u.max()) + s, w_img - 1 - b)
            v0, v1 = max(int(v.min()) - s, b), min(int(v.max()) + s, h_img - 1 - b)
            sub = np.ascontiguousarray(depth[v0 : v1 + 1, u0 : u1 + 1])
            roi_pts, roi_pix = g.depth_to_points(
                sub,
                intr.fx,
                intr.fy,
                intr.cx - u0,
                intr.cy - v0,
                depth_scale=depth_scale,
                min_depth_m=cfg.depth.min_depth_m,
                max_depth_m=cfg.depth.max_depth_m,
                stride=cfg.depth.stride,
            )
            if len(roi_pts) == 0:
                continue
            height = _heights(roi_pts, plane)
            band = np.flatnonzero(
                (height >= self._min_height(roi_pts[:, 2])) & (height <= cfg.prism.max_height_m)
            )
            w_roi = u1 - u0 + 1
            k = labels[idx[0]]
            pu = u0 + roi_pix[band] % w_roi
            pv = v0 + roi_pix[band] // w_roi
            nu = np.minimum((pu + s // 2) // s, wc - 1)
            nv = np.minimum((pv + s // 2) // s, hc - 1)
            d2 = ((roi_pts[band] - coarse_xyz[nv, nu]) ** 2).sum(axis=1)
            sure = (coarse_label[nv, nu] == k) & (d2 < eps2)
            unsure = band[~sure]
            found = unsure[
                g.points_near(
                    np.ascontiguousarray(coarse_pts[idx]),
                    np.ascontiguousarray(roi_pts[unsure]),
                    cfg.cluster.eps_m,
                )
            ]
            near = np.sort(np.concatenate([band[sure], found]))
            if len(near) < cfg.cluster.min_object_points:
                continue
            full_pix = ((v0 + roi_pix[near] // w_roi) * w_img + u0 + roi_pix[near] % w_roi).astype(
                np.uint32
            )
            clouds.append((np.ascontiguousarray(roi_pts[near]), full_pix))
        return clouds

    # ---- per object -------------------------------------------------------------

    def _objects(
        self,
        clouds: list[tuple[F32, npt.NDArray[np.uint32]]],
        plane: F64,
        intr: Intrinsics,
        shape: tuple[int, ...],
    ) -> list[ObjectResult]:
        cfg = self.config
        masks: list[npt.NDArray[np.integer] | None] = [None] * len(clouds)
        if self.segmenter is not None and cfg.handle.mode == "auto" and clouds:
            masks = list(self.segmenter.segment([ObjectCloud(c, plane) for c, _ in clouds]))
        results = []
        for (obj, opix), mask in zip(clouds, masks):
            r = self._analyse(obj, opix, plane, intr, shape, mask)
            if r is not None:
                r.id = len(results)
                results.append(r)
        return results

    def _analyse(
        self,
        obj: F32,
        opix: npt.NDArray[np.uint32],
        plane: F64,
        intr: Intrinsics,
        shape: tuple[int, ...],
        part_mask: npt.NDArray[np.integer] | None,
    ) -> ObjectResult | None:
        cfg = self.config
        n = _unit(plane[:3])
        truncated = self._truncated(obj, opix, shape)
        fit_pts = obj
        if len(fit_pts) > MAX_FIT_POINTS:
            fit_pts = np.ascontiguousarray(fit_pts[:: math.ceil(len(fit_pts) / MAX_FIT_POINTS)])
        if cfg.outlier.nb_neighbors > 0:
            kept = g.statistical_outlier_removal(
                fit_pts, cfg.outlier.nb_neighbors, cfg.outlier.std_ratio
            )
            if len(kept) >= cfg.cluster.min_object_points // 2:
                fit_pts = np.ascontiguousarray(fit_pts[kept])
        try:
            fbox = g.plane_aligned_box(fit_pts, plane)
        except DegenerateInputError:
            return None
        box = _robust_footprint(fit_pts, OrientedBox(*fbox))
        if float(np.max(box.extent[:2])) > cfg.cluster.max_object_extent_m:
            return None
        if float(np.min(box.extent[:2])) < cfg.cluster.min_object_extent_m:
            return None
        # A "cluster" no taller than the noise band is table noise (far, grazing
        # table regions), not an object.
        if float(box.extent[2]) < float(self._min_height(np.median(fit_pts[:, 2]))) + 0.0015:
            return None
        centroid = obj.astype(np.float64).mean(axis=0)
        # The hand approaches from the camera: "lateral" is the table-parallel
        # direction across the line of sight, left to right in the image.
        approach = centroid - n * float(centroid @ n)
        lateral = _unit(np.cross(n, _unit(approach)))
        if lateral[0] < 0:
            lateral = -lateral

        if part_mask is not None:
            hm = np.asarray(part_mask).astype(bool)
            if (
                hm.sum() >= cfg.handle.min_handle_points
                and hm.mean() >= cfg.handle.min_handle_fraction
                and len(hm) == len(obj)
            ):
                hg = handle_grasp(
                    obj,
                    hm,
                    plane,
                    eps_m=cfg.handle.dbscan_eps_m,
                    min_points=cfg.handle.dbscan_min_points,
                )
                if hg is not None:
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
                    )

        shape_name, center, axis, width, confidence = self._grasp_from_shape(
            fit_pts, plane, box, lateral
        )
        gp = np.stack([center - axis * width / 2, center + axis * width / 2])
        return ObjectResult(
            0,
            "simple",
            shape_name,
            centroid,
            gp,
            width,
            axis,
            box,
            len(obj),
            confidence,
            truncated,
            pixels=opix,
        )

    def _min_height(self, z_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Lowest height above the table that counts as an object at range z:
        ``max(prism.min_height_m, prism.noise_sigmas * sigma(z))``."""
        p = self.config.prism
        return np.maximum(p.min_height_m, p.noise_sigmas * _sigma_m(z_m))

    def _truncated(self, obj: F32, opix: npt.NDArray[np.uint32], shape: tuple[int, ...]) -> bool:
        cfg = self.config
        h, w = shape[:2]
        u = opix % w
        v = opix // w
        edge = cfg.depth.border_px + 2
        if u.min() < edge or v.min() < edge or u.max() >= w - edge or v.max() >= h - edge:
            return True
        return bool(obj[:, 2].min() < cfg.depth.min_depth_m + cfg.depth.truncation_margin_m)

    def _grasp_from_shape(
        self, pts: F32, plane: F64, box: OrientedBox, lateral: F64
    ) -> tuple[str, F64, F64, float, float]:
        cfg = self.config.shape
        n = _unit(plane[:3])
        fits = g.fit_primitives(
            pts, plane, seed=cfg.seed, iterations=cfg.fit_iterations, threshold=cfg.fit_threshold_m
        )
        # Sensor noise at this range sets how small a residual can be.
        sigma = float(_sigma_m(np.median(pts[:, 2])))
        candidates = [
            f
            for f in fits
            if f["shape"] == "box"
            or (
                float(f["inlier_fraction"]) >= cfg.min_inlier_fraction
                and self._plausible(f, plane, box)
            )  # type: ignore[arg-type]
        ]
        chosen = None
        if candidates:
            best_rms = min(float(f["rms"]) for f in candidates)  # type: ignore[arg-type]
            ok = [
                f
                for f in candidates
                if float(f["rms"]) <= best_rms * cfg.simpler_shape_tolerance + 1e-5
            ]  # type: ignore[arg-type]
            chosen = min(ok, key=lambda f: (_SIMPLICITY[str(f["shape"])], float(f["rms"])))  # type: ignore[arg-type]
            if best_rms > cfg.irregular_rms_m + 2 * sigma:
                chosen = None
        if chosen is None:
            return self._irregular_grasp(pts, box, lateral)
        rms = float(chosen["rms"])  # type: ignore[arg-type]
        confidence = float(chosen["inlier_fraction"]) * math.exp(
            -rms / (cfg.irregular_rms_m + 2 * sigma)
        )  # type: ignore[arg-type]
        kind = str(chosen["shape"])
        if kind == "sphere":
            c = np.asarray(chosen["center"], dtype=np.float64)
            return "sphere", c, lateral, 2 * float(chosen["radius"]), confidence  # type: ignore[arg-type]
        if kind == "cylinder":
            c = np.asarray(chosen["center"], dtype=np.float64)
            r = float(chosen["radius"])  # type: ignore[arg-type]
            if chosen["upright"]:
                return "cylinder", c, lateral, 2 * r, confidence
            axis = _unit(np.cross(n, np.asarray(chosen["axis"], dtype=np.float64)))
            if axis @ lateral < 0:
                axis = -axis
            return "cylinder", c, axis, 2 * r, confidence
        return self._box_grasp("box", box, lateral, confidence)

    @staticmethod
    def _plausible(fit: dict[str, object], plane: F64, box: OrientedBox) -> bool:
        """Reject curved fits that explain the points but not the object.

        The visible points' footprint can never be wider than the solid they lie
        on (a lying cylinder seen from elevation e shows r (1 + sin e) to 2r of
        its width), and the camera sees at least half of the solid's width
        across the line of sight: so the solid's diameter must lie between the
        footprint's extent (minus noise) and ~1.3x it. Balls and lying cylinders
        rest on the table: their centre is ~r above it. This rejects a huge
        sphere through a flat face and a "cylinder" fitted to a studded brick.
        """
        r = float(fit["radius"])  # type: ignore[arg-type]
        foot_long, foot_short = float(box.extent[0]), float(box.extent[1])
        over = 1.3  # the solid may be wider than what is seen of it
        under = 1.1  # ... but not narrower than the seen footprint (noise margin)
        noise_m = 0.003
        if fit["shape"] == "cylinder" and fit["upright"]:
            return foot_long <= under * 2 * r + noise_m and 2 * r <= over * foot_long
        center_height = float(_heights(np.asarray(fit["center"], dtype=np.float64), plane))
        resting = abs(center_height - r) <= max(0.3 * r, 0.006)
        if fit["shape"] == "sphere":
            return resting and foot_long <= under * 2 * r + noise_m and 2 * r <= over * foot_long
        across = foot_short
        return (
            resting
            and across <= under * 2 * r + noise_m
            and 2 * r <= over * max(across, float(box.extent[2]))
        )

    def _irregular_grasp(
        self, pts: F32, box: OrientedBox, lateral: F64
    ) -> tuple[str, F64, F64, float, float]:
        """No primitive fits: grip across the line of sight (the silhouette gives
        that width exactly), unless the footprint is clearly elongated, then across
        its narrow side. The width is the trimmed extent of the points along the
        chosen axis, measured directly rather than read off a rotated box."""
        long_m, short_m = float(box.extent[0]), float(box.extent[1])
        p = pts.astype(np.float64)
        axis = lateral
        along = np.cross(_unit(box.rotation[:, 2]), lateral)
        if long_m > self.config.shape.irregular_elongation_ratio * short_m:
            axis = box.rotation[:, 1] if box.rotation[:, 1] @ lateral >= 0 else -box.rotation[:, 1]
            along = box.rotation[:, 0]
        # Grip where the object is, not at its box's centre (which for a banana
        # lies beside it): the slice of points across the grasp line through the
        # median position along the other axis.
        s = (p - box.center) @ along
        mid = float(np.median(s))
        slab = p[np.abs(s - mid) <= max(0.1 * long_m, 0.004)]
        if len(slab) < 20:
            slab = p
        t = (slab - box.center) @ axis
        lo, hi = np.quantile(t, [FOOTPRINT_TRIM, 1 - FOOTPRINT_TRIM])
        width = float(hi - lo) / (1 - 2 * FOOTPRINT_TRIM)
        center = np.asarray(box.center, dtype=np.float64) + along * mid + axis * float(lo + hi) / 2
        return "irregular", center, axis, width, 0.5

    def _box_grasp(
        self, kind: str, box: OrientedBox, lateral: F64, confidence: float
    ) -> tuple[str, F64, F64, float, float]:
        ax_long, ax_short = box.rotation[:, 0], box.rotation[:, 1]
        long_m, short_m = float(box.extent[0]), float(box.extent[1])
        cfg = self.config.shape
        ratio = cfg.elongation_ratio if kind == "box" else cfg.irregular_elongation_ratio
        if long_m > ratio * short_m:
            axis, width = ax_short, short_m  # across the narrow side, as the paper's minor axis
        elif abs(ax_long @ lateral) >= abs(ax_short @ lateral):
            axis, width = ax_long, long_m
        else:
            axis, width = ax_short, short_m
        axis = axis if axis @ lateral >= 0 else -axis
        return kind, np.asarray(box.center, dtype=np.float64), axis, width, confidence
