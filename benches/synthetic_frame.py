"""Seeded synthetic RealSense-like depth frames: a table with objects on it.

Shared by the tests (``tests/conftest.py`` puts ``benches/`` on ``sys.path``)
and by ``benches/vs_open3d.py``; ``benches/core.rs`` builds the same default
scene in Rust.

The scene, in a world frame with z up and the table top at z = 0:

- a camera ``CAMERA_HEIGHT_M`` above the table, pitched down by
  ``CAMERA_PITCH_DEG``, looking along +y;
- a 1.2 m x 1.0 m table top (x in [-0.6, 0.6], y in [0.0, 1.0]) and a floor
  ``TABLE_HEIGHT_M`` below it (seen only past the table's edges);
- boxes (yawed about z) and spheres standing on the table, their centres
  0.3-0.6 m from the camera.

Each pixel's ray is intersected analytically with every surface; the nearest
hit gives the depth ``z`` (metres along the optical axis). Noise follows the
D435 stereo model ``RMS(z) = z^2 * s / (fx * B)`` (s = 0.08 px subpixel RMS,
B = 50 mm) times ``noise_scale``, a fraction ``dropout`` of pixels get no data
(0), and uint16 frames are quantised to ``1 / depth_scale`` metres.

Intrinsics approximate the D435 depth modes: fx = fy = W / 2 for 16:9 modes
(about 90 deg HFOV), 0.6 W for 4:3 (640x480), principal point at the centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

CAMERA_HEIGHT_M = 0.30
CAMERA_PITCH_DEG = 50.0
TABLE_HEIGHT_M = 0.72
TABLE_X_M = (-0.6, 0.6)
TABLE_Y_M = (0.0, 1.0)
STEREO_BASELINE_M = 0.050
SUBPIXEL_RMS_PX = 0.08


@dataclass(frozen=True)
class Box:
    """An upright box: footprint centre (x, y) on the table, yaw about z."""

    center_xy_m: tuple[float, float]
    size_m: tuple[float, float, float]  # along its own x, y; height
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class Sphere:
    """A sphere resting on the table at (x, y)."""

    center_xy_m: tuple[float, float]
    radius_m: float


# The benchmark scene (mirrored in benches/core.rs): three boxes and two
# spheres, footprints at least 5 cm apart, centres 0.3-0.6 m from the camera.
DEFAULT_OBJECTS: tuple[Box | Sphere, ...] = (
    Box((-0.12, 0.28), (0.08, 0.06, 0.12), 0.4),
    Box((0.10, 0.22), (0.10, 0.07, 0.05), -0.3),
    Box((0.02, 0.45), (0.06, 0.06, 0.15), 0.9),
    Sphere((-0.16, 0.45), 0.04),
    Sphere((0.18, 0.40), 0.03),
)


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics, pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def d435(cls, width: int = 848, height: int = 480) -> Camera:
        f = 0.5 * width if width / height > 1.5 else 0.6 * width
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class Frame:
    """A rendered frame and what is known about it."""

    depth: np.ndarray  # (H, W) uint16 (units of 1/depth_scale m) or float32 metres
    camera: Camera
    depth_scale: float
    objects: tuple[Box | Sphere, ...]
    # Table plane in the camera frame, [a, b, c, d] with unit normal facing the camera.
    table_plane: np.ndarray = field(repr=False)
    # camera_from_world rotation (3, 3) and camera centre in world (3,).
    camera_from_world: np.ndarray = field(repr=False)
    camera_in_world_m: np.ndarray = field(repr=False)


def camera_pose(
    height_m: float = CAMERA_HEIGHT_M, pitch_deg: float = CAMERA_PITCH_DEG
) -> tuple[np.ndarray, np.ndarray]:
    """(camera_from_world rotation, camera centre in world) for the scene's camera."""
    t = math.radians(pitch_deg)
    # Camera axes expressed in world: x right, y down (image), z forward (optical axis).
    x_c = np.array([1.0, 0.0, 0.0])
    z_c = np.array([0.0, math.cos(t), -math.sin(t)])
    y_c = np.cross(z_c, x_c)
    world_from_camera = np.stack([x_c, y_c, z_c], axis=1)
    return world_from_camera.T, np.array([0.0, 0.0, height_m])


def random_objects(seed: int, n_boxes: int = 3, n_spheres: int = 2) -> tuple[Box | Sphere, ...]:
    """A random layout like DEFAULT_OBJECTS: footprints >= 5 cm apart, centres 0.3-0.6 m away."""
    rng = np.random.default_rng(seed)
    placed: list[tuple[np.ndarray, float]] = []  # (centre xy, footprint radius)
    objects: list[Box | Sphere] = []
    kinds = ["box"] * n_boxes + ["sphere"] * n_spheres
    _, cam = camera_pose()
    for kind in kinds:
        for _ in range(1000):
            xy = np.array([rng.uniform(-0.25, 0.25), rng.uniform(0.12, 0.55)])
            if kind == "box":
                size = (rng.uniform(0.04, 0.10), rng.uniform(0.04, 0.10), rng.uniform(0.04, 0.15))
                radius = 0.5 * math.hypot(size[0], size[1])
                centre_z = size[2] / 2
            else:
                r = rng.uniform(0.025, 0.05)
                size = (2 * r, 2 * r, 2 * r)
                radius = r
                centre_z = r
            dist = float(np.linalg.norm(np.array([xy[0], xy[1], centre_z]) - cam))
            if not 0.3 <= dist <= 0.6:
                continue
            if all(np.linalg.norm(xy - c) >= radius + rc + 0.05 for c, rc in placed):
                placed.append((xy, radius))
                if kind == "box":
                    objects.append(
                        Box((float(xy[0]), float(xy[1])), size, rng.uniform(-np.pi, np.pi))
                    )
                else:
                    objects.append(Sphere((float(xy[0]), float(xy[1])), size[0] / 2))
                break
    return tuple(objects)


def _ray_box(o: np.ndarray, d: np.ndarray, box: Box) -> np.ndarray:
    """Ray parameter of the first hit with an upright yawed box (inf if none); o (3,), d (N, 3)."""
    c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
    # Into the box frame: rotate by -yaw about z around the footprint centre.
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    ob = rot @ (o - np.array([box.center_xy_m[0], box.center_xy_m[1], 0.0]))
    db = d @ rot.T
    lo = np.array([-box.size_m[0] / 2, -box.size_m[1] / 2, 0.0])
    hi = np.array([box.size_m[0] / 2, box.size_m[1] / 2, box.size_m[2]])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / db
        t1 = (lo - ob) * inv
        t2 = (hi - ob) * inv
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (t_near <= t_far) & (t_near > 0)
    return np.where(hit, t_near, np.inf)


def _ray_sphere(o: np.ndarray, d: np.ndarray, sph: Sphere) -> np.ndarray:
    centre = np.array([sph.center_xy_m[0], sph.center_xy_m[1], sph.radius_m])
    oc = o - centre
    b = d @ oc
    a = np.einsum("ij,ij->i", d, d)
    disc = b * b - a * (oc @ oc - sph.radius_m**2)
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / a
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _ray_plane_z(o: np.ndarray, d: np.ndarray, z: float) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - o[2]) / d[:, 2]
    return np.where(t > 0, t, np.inf)


def render(
    width: int = 848,
    height: int = 480,
    *,
    seed: int = 0,
    objects: tuple[Box | Sphere, ...] | None = None,
    noise_scale: float = 1.0,
    dropout: float = 0.01,
    dtype: type = np.uint16,
    depth_scale: float = 1000.0,
    pitch_deg: float = CAMERA_PITCH_DEG,
) -> Frame:
    """Render a seeded table-with-objects depth frame (see the module doc).

    ``dtype`` is ``np.uint16`` (quantised to ``1 / depth_scale`` m) or
    ``np.float32`` (metres, unquantised).
    """
    objects = DEFAULT_OBJECTS if objects is None else objects
    cam = Camera.d435(width, height)
    camera_from_world, cam_w = camera_pose(pitch_deg=pitch_deg)
    world_from_camera = camera_from_world.T
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    # Ray with unit z in the camera frame, so the ray parameter is the depth z.
    d_cam = np.stack(
        [(u.ravel() - cam.cx) / cam.fx, (v.ravel() - cam.cy) / cam.fy, np.ones(u.size)], axis=1
    )
    d_w = d_cam @ world_from_camera.T
    t = np.full(u.size, np.inf)
    t_table = _ray_plane_z(cam_w, d_w, 0.0)
    hit = cam_w[:2] + t_table[:, None] * d_w[:, :2]
    on_table = (
        (hit[:, 0] >= TABLE_X_M[0])
        & (hit[:, 0] <= TABLE_X_M[1])
        & (hit[:, 1] >= TABLE_Y_M[0])
        & (hit[:, 1] <= TABLE_Y_M[1])
    )
    t = np.where(on_table, t_table, t)
    t = np.minimum(t, _ray_plane_z(cam_w, d_w, -TABLE_HEIGHT_M))
    for obj in objects:
        t_obj = _ray_box(cam_w, d_w, obj) if isinstance(obj, Box) else _ray_sphere(cam_w, d_w, obj)
        t = np.minimum(t, t_obj)

    rng = np.random.default_rng(seed)
    z = t
    sigma = z**2 * SUBPIXEL_RMS_PX / (cam.fx * STEREO_BASELINE_M) * noise_scale
    finite = np.isfinite(z)
    z = np.where(finite, z + rng.standard_normal(z.size) * np.where(finite, sigma, 0.0), 0.0)
    z[rng.random(z.size) < dropout] = 0.0
    z = z.reshape(height, width)
    if np.dtype(dtype) == np.uint16:
        depth = np.clip(np.rint(z * depth_scale), 0, 65535).astype(np.uint16)
    elif np.dtype(dtype) == np.float32:
        depth = z.astype(np.float32)
    else:
        raise ValueError(f"dtype must be uint16 or float32, got {dtype}")

    up_c = camera_from_world @ np.array([0.0, 0.0, 1.0])
    # Table: up . (p_w) = 0 with p_w = world_from_camera p_c + cam_w  ->  up_c . p_c + h = 0.
    plane = np.array([*up_c, cam_w[2]])
    return Frame(depth, cam, depth_scale, tuple(objects), plane, camera_from_world, cam_w)


def points_of(frame: Frame, max_depth_m: float = np.inf) -> np.ndarray:
    """Independent numpy back-projection (row-major, no-data dropped), float32 (N, 3)."""
    cam = frame.camera
    if frame.depth.dtype == np.uint16:
        z = frame.depth.astype(np.float32) / np.float32(frame.depth_scale)
    else:
        z = frame.depth.astype(np.float32)
    z = z.astype(np.float64).ravel()
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    keep = (z > 0) & (z < max_depth_m)
    x = (u.ravel() - cam.cx) * z / cam.fx
    y = (v.ravel() - cam.cy) * z / cam.fy
    return np.stack([x, y, z], axis=1)[keep].astype(np.float32)
