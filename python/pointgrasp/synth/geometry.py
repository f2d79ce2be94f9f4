"""Rigid transforms, resting poses and footprint ground truth.

- Transforms are 4x4 float64 row-major matrices named ``a_from_b`` (maps
  points in frame b to frame a).
- :func:`settle`: the stable resting orientation of a rigid body nearest to
  a given "down" direction. With ``d`` the down direction in the model frame
  and ``c`` the centre of mass, the centre's height above the support plane
  is ``H(d) = max_v v.d - c.d``; a stable rest is a local minimum of ``H``
  over directions (a face of the convex hull with the centre above it),
  found by pattern search (O(V) per evaluation, ~200 evaluations).
- :func:`footprint`: the grasp ground truth of a mesh standing on the
  table (world frame, z up): the convex hull of its vertical projection,
  the hull polygon's area centroid and principal axes (exact polygon
  moments), and along each axis the *width through the centre* — the
  extent along the axis of the mesh's cross-section by the vertical plane
  through the centre containing the axis (exact mesh-plane intersection) —
  and the full *extent* of the projection. For a convex footprint (box,
  sphere, cylinder, ellipsoid) both equal the true grasp width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pointgrasp.geometry import convex_hull_2d
from pointgrasp.synth.errors import SynthError

__all__ = [
    "Footprint",
    "HandleGeometry",
    "footprint",
    "handle_geometry",
    "look_at",
    "rotation_about",
    "rotation_between",
    "settle",
    "transform",
]

F64 = npt.NDArray[np.float64]


def transform(
    rotation: npt.ArrayLike | None = None, translation: npt.ArrayLike | None = None
) -> F64:
    """A 4x4 rigid transform from a 3x3 rotation and a translation."""
    m = np.eye(4)
    if rotation is not None:
        m[:3, :3] = np.asarray(rotation, dtype=np.float64)
    if translation is not None:
        m[:3, 3] = np.asarray(translation, dtype=np.float64)
    return m


def rotation_about(axis: npt.ArrayLike, angle_rad: float) -> F64:
    """Rodrigues rotation about ``axis`` (any length) by ``angle_rad``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.asarray(np.eye(3) + math.sin(angle_rad) * k + (1 - math.cos(angle_rad)) * (k @ k))


def rotation_between(a: npt.ArrayLike, b: npt.ArrayLike) -> F64:
    """The smallest rotation taking direction ``a`` to direction ``b``."""
    u = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    v = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(u @ v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # Opposite: half a turn about any axis perpendicular to u.
        perp = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        return rotation_about(perp, math.pi)
    return rotation_about(axis, math.atan2(s, c))


def look_at(
    eye_m: npt.ArrayLike,
    target_m: npt.ArrayLike,
    *,
    roll_rad: float = 0.0,
    up: npt.ArrayLike = (0, 0, 1),
) -> F64:
    """``world_from_camera`` of a camera at ``eye_m`` looking at ``target_m``
    (RealSense convention: x right, y down, z forward), rolled about its
    optical axis by ``roll_rad`` (positive turns the image clockwise)."""
    eye = np.asarray(eye_m, dtype=np.float64)
    z = np.asarray(target_m, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise SynthError("look_at: the viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    return transform(np.stack([x, y, z], axis=1), eye)


def _height_of_centre(v: F64, c: F64, d: F64) -> float:
    return float((v @ d).max() - c @ d)


def settle(
    vertices_m: npt.ArrayLike,
    centre_m: npt.ArrayLike,
    down: npt.ArrayLike,
    *,
    max_tilt_deg: float = 30.0,
) -> tuple[F64, float] | None:
    """Rotation (3x3) that rests the body stably on a plane, starting from
    the model direction ``down`` pointing at the table, and the tilt (deg)
    from ``down`` to the resting direction. None when the search leaves the
    ``max_tilt_deg`` cone (the body rolls away from that side).

    The returned rotation maps the resting down direction to world -z."""
    v = np.asarray(vertices_m, dtype=np.float64)
    c = np.asarray(centre_m, dtype=np.float64)
    d0 = np.asarray(down, dtype=np.float64)
    d0 = d0 / np.linalg.norm(d0)
    e1 = np.cross(d0, [1.0, 0.0, 0.0] if abs(d0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d0, e1)

    def direction(p: tuple[float, float]) -> F64:
        # Tangent-plane coordinates (radians) -> unit direction.
        w = d0 + math.tan(p[0]) * e1 + math.tan(p[1]) * e2
        return np.asarray(w / np.linalg.norm(w))

    p = (0.0, 0.0)
    h = _height_of_centre(v, c, direction(p))
    step = math.radians(2.0)
    while step > math.radians(0.005):
        best = None
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            q = (p[0] + dx * step, p[1] + dy * step)
            hq = _height_of_centre(v, c, direction(q))
            if hq < h - 1e-9 and (best is None or hq < best[1]):
                best = (q, hq)
        if best is None:
            step /= 2.0
        else:
            p, h = best
        if math.degrees(math.hypot(*p)) > max_tilt_deg:
            return None
    d = direction(p)
    tilt = math.degrees(math.acos(float(np.clip(d @ d0, -1.0, 1.0))))
    return rotation_between(d, [0.0, 0.0, -1.0]), tilt


def tilt_stiffness(
    vertices_m: npt.ArrayLike,
    centre_m: npt.ArrayLike,
    down: npt.ArrayLike,
    *,
    tilt_deg: float = 5.0,
) -> float:
    """How much the centre of mass rises (m) when the body resting along
    ``down`` is tilted by ``tilt_deg`` in the easiest of eight directions:
    about 0 for neutral equilibria (a ball, a cylinder rolling), a few mm
    for a body resting on a face."""
    v = np.asarray(vertices_m, dtype=np.float64)
    c = np.asarray(centre_m, dtype=np.float64)
    d0 = np.asarray(down, dtype=np.float64)
    d0 = d0 / np.linalg.norm(d0)
    e1 = np.cross(d0, [1.0, 0.0, 0.0] if abs(d0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d0, e1)
    h0 = _height_of_centre(v, c, d0)
    t = math.tan(math.radians(tilt_deg))
    rises = []
    for k in range(8):
        a = 2 * math.pi * k / 8
        d = d0 + t * (math.cos(a) * e1 + math.sin(a) * e2)
        rises.append(_height_of_centre(v, c, d / np.linalg.norm(d)) - h0)
    return float(min(rises))


def support_margin(
    vertices_m: npt.ArrayLike, centre_m: npt.ArrayLike, *, contact_m: float = 1e-3
) -> float:
    """Signed distance (m) of the centre's vertical projection inside the
    support polygon (hull of the vertices within ``contact_m`` of the lowest
    point); negative or zero when the body would tip or roll."""
    v = np.asarray(vertices_m, dtype=np.float64)
    low = v[v[:, 2] <= v[:, 2].min() + contact_m][:, :2]
    if len(np.unique(np.round(low, 6), axis=0)) < 3:
        return 0.0
    try:
        poly = low[convex_hull_2d(np.ascontiguousarray(low))]
    except ValueError:
        return 0.0
    if len(poly) < 3:
        return 0.0
    c = np.asarray(centre_m, dtype=np.float64)[:2]
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    # Counter-clockwise polygon: inward normals are -normals.
    return float(np.min(-((c - poly) * normals).sum(axis=1)))


@dataclass(frozen=True)
class Footprint:
    """Grasp ground truth of a body on the table, in one frame.

    ``centre_m``: the footprint centre on the table plane (3,); ``axes``:
    (2, 3) unit principal axes of the footprint in the table plane, major
    first, with ``axes[1] = normal x axes[0]``; ``width_m``: width through
    the centre along each axis; ``extent_m``: full extent of the footprint
    along each axis; ``height_m``: top above the table; ``exact``: values
    come from the analytic shape rather than the mesh; ``symmetric``: the
    footprint is (nearly) a disc, so any horizontal axis is principal."""

    centre_m: F64
    axes: F64
    width_m: F64
    extent_m: F64
    height_m: float
    exact: bool = False
    symmetric: bool = False

    def transformed(self, a_from_b: F64) -> Footprint:
        """The footprint expressed in frame a (``a_from_b`` 4x4)."""
        r, t = a_from_b[:3, :3], a_from_b[:3, 3]
        return Footprint(
            r @ self.centre_m + t,
            self.axes @ r.T,
            self.width_m,
            self.extent_m,
            self.height_m,
            self.exact,
            self.symmetric,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "centre_m": _r(self.centre_m),
            "axes": _r(self.axes),
            "width_m": _r(self.width_m),
            "extent_m": _r(self.extent_m),
            "height_m": round(float(self.height_m), 6),
            "exact": self.exact,
            "symmetric": self.symmetric,
        }


@dataclass(frozen=True)
class HandleGeometry:
    """A handle's own ground truth: area-weighted ``centroid_m`` (3,) of its
    surface, principal ``axes`` (3, 3) of the surface (rows, major first,
    right-handed), ``length_m`` its extent along the major axis, and its
    ``footprint`` on the table (``footprint.width_m[1]`` is the width across
    the handle, parallel to the table, through its centre)."""

    centroid_m: F64
    axes: F64
    length_m: float
    footprint: Footprint

    def transformed(self, a_from_b: F64) -> HandleGeometry:
        r, t = a_from_b[:3, :3], a_from_b[:3, 3]
        return HandleGeometry(
            r @ self.centroid_m + t,
            self.axes @ r.T,
            self.length_m,
            self.footprint.transformed(a_from_b),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "centroid_m": _r(self.centroid_m),
            "axes": _r(self.axes),
            "length_m": round(float(self.length_m), 6),
            "width_m": round(float(self.footprint.width_m[1]), 6),
            "footprint": self.footprint.to_json(),
        }


def _r(a: npt.ArrayLike, nd: int = 6) -> Any:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def _polygon_moments(poly: F64) -> tuple[F64, F64]:
    """Area centroid and 2x2 second central moment of a simple polygon."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    area = cr.sum() / 2.0
    if abs(area) < 1e-14:
        raise SynthError("footprint: degenerate (zero-area) footprint")
    cx = ((x + xn) * cr).sum() / (6 * area)
    cy = ((y + yn) * cr).sum() / (6 * area)
    ixx = ((x * x + x * xn + xn * xn) * cr).sum() / 12.0
    iyy = ((y * y + y * yn + yn * yn) * cr).sum() / 12.0
    ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cr).sum() / 24.0
    m = np.array([[ixx, ixy], [ixy, iyy]]) / area - np.outer([cx, cy], [cx, cy])
    return np.array([cx, cy]), m


def _min_area_rect_axis(hull: F64) -> F64:
    """Unit direction of the longer side of the minimum-area rectangle that
    encloses a convex polygon (one of its sides is collinear with an edge)."""
    edges = np.roll(hull, -1, axis=0) - hull
    lengths = np.linalg.norm(edges, axis=1)
    keep = lengths > 1e-12
    dirs = edges[keep] / lengths[keep, None]
    best, best_area, best_dims = dirs[0], math.inf, (0.0, 0.0)
    for d in dirs:
        n = np.array([-d[1], d[0]])
        a, b = hull @ d, hull @ n
        dims = (float(a.max() - a.min()), float(b.max() - b.min()))
        if dims[0] * dims[1] < best_area - 1e-15:
            best, best_area, best_dims = d, dims[0] * dims[1], dims
    return best if best_dims[0] >= best_dims[1] else np.array([-best[1], best[0]])


def _slice_extent(v: F64, tris: npt.NDArray[np.uint32], centre_xy: F64, axis_xy: F64) -> float:
    """Extent along ``axis_xy`` of the intersection of the triangles
    ``tris`` (indices into ``v``) with the vertical plane through
    ``centre_xy`` containing ``axis_xy``."""
    normal = np.array([-axis_xy[1], axis_xy[0]])
    s = (v[:, :2] - centre_xy) @ normal
    t = (v[:, :2] - centre_xy) @ axis_xy
    # Vertices on the plane count only if one of ``tris`` uses them: ``v``
    # may be a whole mesh's vertices with ``tris`` one part of it (a handle).
    used = np.unique(tris)
    pts = [t[used][s[used] == 0.0]]
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = tris[:, i], tris[:, j]
        sa, sb = s[a], s[b]
        cross = (sa * sb) < 0
        f = sa[cross] / (sa[cross] - sb[cross])
        pts.append(t[a[cross]] + f * (t[b[cross]] - t[a[cross]]))
    allt = np.concatenate(pts)
    if len(allt) == 0:
        return 0.0
    return float(allt.max() - allt.min())


def footprint(
    vertices_world_m: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    table_z_m: float = 0.0,
    reference_axis: npt.ArrayLike | None = None,
) -> Footprint:
    """Footprint ground truth of a mesh standing on the table plane z =
    ``table_z_m`` (world frame). ``reference_axis`` (3,) fixes the sign of
    the major axis (positive dot) and the axes of a symmetric footprint."""
    v = np.asarray(vertices_world_m, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.uint32)
    used = np.unique(tris)
    xy = np.ascontiguousarray(v[used, :2])
    hull = xy[convex_hull_2d(xy)]
    centre, m = _polygon_moments(hull)
    evals, evecs = np.linalg.eigh(m)
    major = evecs[:, 1]
    symmetric = bool(evals[0] > 0.98 * evals[1])
    ref = np.asarray(
        reference_axis if reference_axis is not None else (1.0, 0.0, 0.0), dtype=np.float64
    )[:2]
    if symmetric:
        # Isotropic moments (a disc, a square): PCA axes are arbitrary, so use
        # the sides of the minimum-area bounding rectangle (well defined for
        # a square; any direction is as good for a disc).
        major = _min_area_rect_axis(hull)
    if major @ ref < 0:
        major = -major
    minor = np.array([-major[1], major[0]])
    widths = np.array([_slice_extent(v, tris, centre, a) for a in (major, minor)])
    proj = (xy - centre) @ np.stack([major, minor], axis=1)
    extents = proj.max(axis=0) - proj.min(axis=0)
    axes3 = np.array([[major[0], major[1], 0.0], [minor[0], minor[1], 0.0]])
    height = float(v[used, 2].max() - table_z_m)
    return Footprint(
        np.array([centre[0], centre[1], table_z_m]),
        axes3,
        widths,
        extents,
        height,
        False,
        symmetric,
    )


def handle_geometry(
    vertices_world_m: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    table_z_m: float = 0.0,
    reference_axis: npt.ArrayLike | None = None,
) -> HandleGeometry:
    """Ground truth of a handle given its triangles (world frame)."""
    v = np.asarray(vertices_world_m, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.uint32)
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    cent = (a + b + c) / 3.0
    w = area / area.sum()
    centroid = (cent * w[:, None]).sum(axis=0)
    d = cent - centroid
    cov = (d * w[:, None]).T @ d
    _, evecs = np.linalg.eigh(cov)
    axes = evecs[:, ::-1].T.copy()
    ref = np.asarray(
        reference_axis if reference_axis is not None else (1.0, 0.0, 0.0), dtype=np.float64
    )
    if axes[0] @ ref < 0:
        axes[0] = -axes[0]
    if axes[2, 2] < 0:
        axes[2] = -axes[2]
    axes[1] = np.cross(axes[2], axes[0])
    used = np.unique(tris)
    proj = (v[used] - centroid) @ axes[0]
    fp = footprint(v, tris, table_z_m=table_z_m, reference_axis=axes[0])
    return HandleGeometry(centroid, axes, float(proj.max() - proj.min()), fp)
