"""The ray-cast renderer (``pointgrasp._core.RenderScene``) against analytic
geometry and against Open3D's ``RaycastingScene`` on a YCB mesh."""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import numpy as np
import pytest

import pointgrasp
from pointgrasp import synth
from pointgrasp._core import RenderScene
from pointgrasp.errors import InvalidInputError
from pointgrasp.geometry import depth_to_points
from pointgrasp.io import Intrinsics
from pointgrasp.synth import meshes as pm
from pointgrasp.synth.geometry import transform

INTR = Intrinsics.d435(424, 240)


def _camera_points(depth_m: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    pts, pix = depth_to_points(depth_m, intr.fx, intr.fy, intr.cx, intr.cy)
    return pts.astype(np.float64), pix


def _world(points_cam: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
    return points_cam @ world_from_camera[:3, :3].T + world_from_camera[:3, 3]


def test_sphere_points_lie_on_the_sphere() -> None:
    radius = 0.04
    sphere = pm.sphere(radius)
    centre = np.array([0.05, 0.02, radius])
    scene = synth.scene_from_objects([(sphere, transform(translation=[centre[0], centre[1], 0.0]))])
    wfc = synth.look_at([0.05, -0.25, 0.3], centre, roll_rad=math.radians(5))
    depth, _, labels, gt = synth.render_frame(scene, wfc, intrinsics=INTR, noise=False)
    pts, pix = _camera_points(depth, INTR)
    on_sphere = labels.ravel()[pix] // 4 == 1
    dist = np.linalg.norm(_world(pts[on_sphere], wfc) - centre, axis=1)
    assert np.abs(dist - radius).max() < 1e-4
    # Not vacuous: the silhouette covers the disc the sphere subtends.
    d = np.linalg.norm(centre - wfc[:3, 3])
    disc_px = math.pi * (INTR.fx * math.tan(math.asin(radius / d))) ** 2
    assert abs(on_sphere.sum() - disc_px) / disc_px < 0.05
    assert gt["objects"][0]["visible_px"] == on_sphere.sum()


def test_plane_depth_matches_the_analytic_value() -> None:
    scene = synth.scene_from_objects([])
    wfc = synth.look_at([0.1, -0.3, 0.4], [0.0, 0.05, 0.0], roll_rad=math.radians(-7))
    depth, _, labels, gt = synth.render_frame(scene, wfc, intrinsics=INTR, noise=False)
    a, b, c, d = gt["table_plane_cam"]
    assert d > 0  # the normal faces the camera
    v, u = np.nonzero(depth > 0)
    x, y = (u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy
    z_plane = -d / (a * x + b * y + c)
    on_table = np.abs(depth[v, u] - z_plane) < 0.05  # the floor is seen past the table edge
    assert on_table.mean() > 0.8
    np.testing.assert_allclose(depth[v, u][on_table], z_plane[on_table], atol=1e-4)
    assert (labels == 0).all()


def test_matches_open3d_raycasting_on_a_ycb_mesh(ycb_root: str) -> None:
    o3d = pytest.importorskip("open3d")
    mug = synth.load_ycb("025_mug", ycb_root).mesh
    pose = transform(synth.geometry.rotation_about([0, 0, 1], 0.7), [0.01, -0.02, 0.0005])
    rs = RenderScene([(mug.vertices_m, mug.triangles)])
    wfc = synth.look_at([0.1, -0.22, 0.2], [0.0, 0.0, 0.04], roll_rad=0.1)
    cfw = np.linalg.inv(wfc)
    depth, _, tri_id, *_ = rs.render(
        pose[None], cfw, INTR.width, INTR.height, INTR.fx, INTR.fy, INTR.cx, INTR.cy
    )
    # The same pixel rays, in the world frame, for Open3D.
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    dirs = (
        np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones(u.shape)], axis=-1)
        @ wfc[:3, :3].T
    )
    rays = np.concatenate([np.broadcast_to(wfc[:3, 3], dirs.shape), dirs], axis=-1).astype(
        np.float32
    )
    world = (mug.vertices_m.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(world), o3d.core.Tensor(mug.triangles))
    ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
    t_hit = ans["t_hit"].numpy()
    ours, theirs = depth > 0, np.isfinite(t_hit)
    both = ours & theirs
    assert both.sum() > 2000
    assert np.abs(depth[both] - t_hit[both]).max() < 1e-4
    # Only rays grazing a silhouette may disagree about hitting.
    assert (ours != theirs).sum() <= 0.002 * both.sum()
    same_tri = tri_id[both] == ans["primitive_ids"].numpy().astype(np.int64)[both]
    assert same_tri.mean() > 0.99


def test_stereo_shadow_band_has_the_analytic_width() -> None:
    # A 10 cm square 0.5 m away in front of a wall at 1 m, seen head-on: the
    # right imager (B = 50 mm) misses a band of B f (1/0.5 - 1/1) pixels of
    # the wall just left of the square.
    square = pm.box_mesh("square", (0.1, 0.1, 0.001), color=(1, 1, 1))
    wall = pm.box_mesh("wall", (3.0, 3.0, 0.001), color=(1, 1, 1))
    rs = RenderScene([(square.vertices_m, square.triangles), (wall.vertices_m, wall.triangles)])
    poses = np.stack([transform(translation=[0, 0, 0.5]), transform(translation=[0, 0, 1.0])])
    i = INTR
    depth, mesh_id, *_ = rs.render(poses, np.eye(4), i.width, i.height, i.fx, i.fy, i.cx, i.cy)
    shadow = rs.shadow_mask(
        poses, np.eye(4), depth, i.fx, i.fy, i.cx, i.cy, centre_cam=[0.05, 0.0, 0.0]
    )
    row = i.height // 2
    band = np.flatnonzero(shadow[row])
    left_edge = np.flatnonzero(mesh_id[row] == 0)[0]
    expected = 0.05 * i.fx * (1 / 0.5 - 1 / 1.0)
    assert abs(len(band) - expected) <= 1.5
    assert band.max() == left_edge - 1 and (mesh_id[row, band] == 1).all()
    assert not shadow[row, left_edge:].any()
    # A centre on the other side moves the shadow to the right edge.
    mirrored = rs.shadow_mask(
        poses, np.eye(4), depth, i.fx, i.fy, i.cx, i.cy, centre_cam=[-0.05, 0.0, 0.0]
    )
    assert np.flatnonzero(mirrored[row]).min() > np.flatnonzero(mesh_id[row] == 0)[-1]


def test_results_do_not_depend_on_the_thread_count() -> None:
    sphere = pm.sphere(0.05).mesh
    rs = RenderScene([(sphere.vertices_m, sphere.triangles)])
    pose = transform(translation=[0.0, 0.0, 0.4])[None]
    args = (pose, np.eye(4), 160, 120, 140.0, 140.0, 79.5, 59.5)
    before = pointgrasp.get_num_threads()
    try:
        pointgrasp.set_num_threads(1)
        one = rs.render(*args)
        pointgrasp.set_num_threads(2)
        two = rs.render(*args)
    finally:
        pointgrasp.set_num_threads(before)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_long_render_stops_on_ctrl_c(threads: int) -> None:
    """A render of a big image of a triangle soup (whose BVH prunes little)
    takes about 45 s here; SIGINT half a second in must raise
    KeyboardInterrupt within a few rows, and leave the scene usable."""
    rng = np.random.default_rng(0)
    vertices = (rng.random((9000, 3)) * 0.2 - 0.1).astype(np.float32)
    vertices[:, 2] += 0.5
    soup = RenderScene([(vertices, np.arange(9000, dtype=np.uint32).reshape(-1, 3))])
    pose, depth = np.eye(4)[None], np.full((4096, 4096), 0.5, np.float32)
    calls = {
        "render": lambda: soup.render(pose, np.eye(4), 4096, 4096, 3200.0, 3200.0, 2047.5, 2047.5),
        "shadow_mask": lambda: soup.shadow_mask(
            pose, np.eye(4), depth, 3200.0, 3200.0, 2047.5, 2047.5
        ),
    }
    before = pointgrasp.get_num_threads()
    pointgrasp.set_num_threads(threads)
    try:
        for name, call in calls.items():
            timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
            start = time.perf_counter()
            timer.start()
            try:
                with pytest.raises(KeyboardInterrupt):
                    call()
            finally:
                timer.cancel()
            assert time.perf_counter() - start < 10.0, f"{name} took long to stop"
        small = soup.render(pose, np.eye(4), 32, 24, 25.0, 25.0, 15.5, 11.5)
        assert (small[0] > 0).any(), "the scene renders nothing after an interrupt"
    finally:
        pointgrasp.set_num_threads(before)


def test_bad_input_is_rejected_clearly() -> None:
    tri = np.array([[0, 1, 2]], dtype=np.uint32)
    v = np.zeros((3, 3), dtype=np.float32)
    with pytest.raises(InvalidInputError, match="indexes past"):
        RenderScene([(v, np.array([[0, 1, 5]], dtype=np.uint32))])
    with pytest.raises(InvalidInputError, match="at least one mesh"):
        RenderScene([])
    with pytest.raises(InvalidInputError, match="triangles"):
        RenderScene([(v, np.zeros((1, 4), dtype=np.uint32))])
    with pytest.raises(InvalidInputError, match="out of range"):
        RenderScene([(v, np.array([[0, 1, -2]]))])
    rs = RenderScene([(np.eye(3, dtype=np.float32), tri)])
    with pytest.raises(InvalidInputError, match="one per mesh"):
        rs.render(np.zeros((0, 4, 4)), np.eye(4), 8, 8, 10.0, 10.0, 3.5, 3.5)
    scaled = np.eye(4)[None].copy()
    scaled[0, 0, 0] = 2.0
    with pytest.raises(InvalidInputError, match="orthonormal"):
        rs.render(scaled, np.eye(4), 8, 8, 10.0, 10.0, 3.5, 3.5)
    with pytest.raises(InvalidInputError, match="fx"):
        rs.render(np.eye(4)[None], np.eye(4), 8, 8, -1.0, 10.0, 3.5, 3.5)
    with pytest.raises(InvalidInputError, match="depth_m"):
        rs.shadow_mask(
            np.eye(4)[None], np.eye(4), np.zeros((8, 8), np.float32)[:, ::2], 10.0, 10.0, 3.5, 3.5
        )
