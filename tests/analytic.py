"""Exact analytic RGB-D scenes for pipeline tests: ray casting of a table
plane and ideal primitives (sphere, yawed box, upright and lying cylinders),
with no tessellation error, so widths can be checked to a fraction of a mm.

World frame: table z = 0, z up. Camera frame: x right, y down, z forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pointgrasp.io import Intrinsics


@dataclass
class Camera:
    world_from_camera: np.ndarray  # 4x4

    @staticmethod
    def look_at(
        target, distance_m: float, elevation_deg: float, azimuth_deg: float = -90.0
    ) -> Camera:
        target = np.asarray(target, dtype=np.float64)
        el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
        pos = target + distance_m * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        fwd = target - pos
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, down, fwd, pos
        return Camera(m)

    def to_camera(self, p_world) -> np.ndarray:
        inv = np.linalg.inv(self.world_from_camera)
        p = np.asarray(p_world, dtype=np.float64)
        return p @ inv[:3, :3].T + inv[:3, 3]

    def table_plane(self) -> np.ndarray:
        """Table z=0 as [a, b, c, d] in the camera frame, normal toward the camera."""
        inv = np.linalg.inv(self.world_from_camera)
        n = inv[:3, :3] @ np.array([0.0, 0.0, 1.0])
        p = inv[:3, 3]  # world origin in camera frame
        d = -float(n @ p)
        return np.array([*n, d]) if d > 0 else -np.array([*n, d])


def _rays(intr: Intrinsics, cam: Camera):
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    dc = np.stack(
        [(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, dtype=np.float64)], -1
    )
    r = cam.world_from_camera[:3, :3]
    return cam.world_from_camera[:3, 3], dc.reshape(-1, 3) @ r.T  # t along these = camera z depth


def _sphere(o, d, c, r):
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * d @ oc
    cc = oc @ oc - r * r
    disc = b * b - 4 * a * cc
    t = np.full(len(d), np.inf)
    ok = disc >= 0
    t[ok] = (-b[ok] - np.sqrt(disc[ok])) / (2 * a[ok])
    t[t <= 0] = np.inf
    return t


def _box(o, d, center, size, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    ol = rot.T @ (o - center)
    dl = d @ rot
    half = np.asarray(size) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - ol) / dl
        t2 = (half - ol) / dl
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    t = np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
    return t


def _cylinder(o, d, center, axis, radius, length):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    tmp = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(axis, tmp)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    rot = np.stack([e1, e2, axis], 1)
    ol = rot.T @ (o - center)
    dl = d @ rot
    a = dl[:, 0] ** 2 + dl[:, 1] ** 2
    b = 2 * (ol[0] * dl[:, 0] + ol[1] * dl[:, 1])
    cc = ol[0] ** 2 + ol[1] ** 2 - radius**2
    disc = b * b - 4 * a * cc
    t = np.full(len(d), np.inf)
    ok = (disc >= 0) & (a > 1e-15)
    ts = np.full(len(d), np.inf)
    ts[ok] = (-b[ok] - np.sqrt(disc[ok])) / (2 * a[ok])
    zs = ol[2] + ts * dl[:, 2]
    side = ok & (ts > 0) & (np.abs(zs) <= length / 2)
    t[side] = ts[side]
    for zc in (-length / 2, length / 2):
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = (zc - ol[2]) / dl[:, 2]
        x = ol[0] + tc * dl[:, 0]
        y = ol[1] + tc * dl[:, 1]
        cap = (tc > 0) & (x * x + y * y <= radius**2)
        t = np.where(cap & (tc < t), tc, t)
    return t


@dataclass
class Shape:
    kind: str  # sphere | box | upright | lying
    center: tuple[float, float]  # on the table, world xy
    size: tuple[float, ...]  # sphere (r,), box (sx, sy, sz), cylinder (r, length)
    yaw_deg: float = 0.0

    def width_across(self, axis_world, through_world) -> float:
        """True grasp width: the chord of the object's footprint along the
        horizontal direction ``axis_world`` through the point ``through_world``."""
        a = np.asarray(axis_world, float)[:2]
        a /= np.linalg.norm(a)
        q = np.asarray(through_world, float)[:2] - np.asarray(self.center)
        if self.kind in ("sphere", "upright"):
            r = self.size[0]
            b = q @ a
            disc = b * b - (q @ q - r * r)
            return 2 * math.sqrt(disc) if disc > 0 else 0.0
        yaw = math.radians(self.yaw_deg)
        ux = np.array([math.cos(yaw), math.sin(yaw)])
        uy = np.array([-math.sin(yaw), math.cos(yaw)])
        half = (
            (self.size[0] / 2, self.size[1] / 2)
            if self.kind == "box"
            else (self.size[1] / 2, self.size[0])
        )
        # Slab intersection of the line q + t a with the rectangle |x.ux| <= hx, |x.uy| <= hy.
        t0, t1 = -np.inf, np.inf
        for u, h in ((ux, half[0]), (uy, half[1])):
            qa, aa = q @ u, a @ u
            if abs(aa) < 1e-12:
                if abs(qa) > h:
                    return 0.0
                continue
            lo, hi = sorted(((-h - qa) / aa, (h - qa) / aa))
            t0, t1 = max(t0, lo), min(t1, hi)
        return max(0.0, t1 - t0)


def render(
    shapes: list[Shape], cam: Camera, intr: Intrinsics, table_half_m: float = 0.5
) -> np.ndarray:
    """Float32 depth (metres, 0 = no hit) of the table and the shapes."""
    o, d = _rays(intr, cam)
    t = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        tp = -o[2] / d[:, 2]
    hit = o + tp[:, None] * d
    on_table = (tp > 0) & (np.abs(hit[:, 0]) < table_half_m) & (np.abs(hit[:, 1]) < table_half_m)
    t = np.where(on_table, tp, t)
    for s in shapes:
        cx, cy = s.center
        yaw = math.radians(s.yaw_deg)
        if s.kind == "sphere":
            ts = _sphere(o, d, np.array([cx, cy, s.size[0]]), s.size[0])
        elif s.kind == "box":
            ts = _box(o, d, np.array([cx, cy, s.size[2] / 2]), s.size, yaw)
        elif s.kind == "upright":
            ts = _cylinder(o, d, np.array([cx, cy, s.size[1] / 2]), [0, 0, 1], s.size[0], s.size[1])
        else:
            ts = _cylinder(
                o,
                d,
                np.array([cx, cy, s.size[0]]),
                [math.cos(yaw), math.sin(yaw), 0],
                s.size[0],
                s.size[1],
            )
        t = np.minimum(t, ts)
    t[~np.isfinite(t)] = 0
    return t.reshape(intr.height, intr.width).astype(np.float32)


def d435_noise(depth: np.ndarray, intr: Intrinsics, rng: np.random.Generator) -> np.ndarray:
    """Axial D435 noise sigma(z) = z^2 s / (fx B), correlated over ~2 px, 1 mm quantised."""
    sigma = depth.astype(np.float64) ** 2 * 0.08 / (intr.fx * 0.05)
    white = rng.standard_normal(depth.shape)
    k = np.array([1, 4, 6, 4, 1], float)
    k /= k.sum()
    sm = np.apply_along_axis(lambda r: np.convolve(r, k, mode="same"), 1, white)
    sm = np.apply_along_axis(lambda c: np.convolve(c, k, mode="same"), 0, sm)
    sm /= sm.std()
    noisy = depth + sigma * sm
    noisy = np.round(noisy * 1000) / 1000
    noisy[depth == 0] = 0
    return noisy.astype(np.float32)
