"""Parity of ``pointgrasp.geometry`` with Open3D 0.20 on the same inputs.

Each test runs the PointGrasp stage and the Open3D function it replaces on
one seeded input and compares within the tolerance the issue sets: points to
1e-6 m, planes to 1 degree / 2 mm with inlier IoU >= 0.99, DBSCAN partitions
exactly (adjusted Rand index 1.0), statistical outlier removal to the index,
hull areas to 0.1 % of Qhull's, PCA box extents to 1 mm where the two boxes
are the same construction (see ``test_pca_box_matches_open3d_obb``: Open3D
takes the PCA of the 3-D hull's vertices, ``pca_box`` that of all points).

Open3D runs on one thread here: its RANSAC early stop races otherwise.
"""

from __future__ import annotations

import numpy as np
import pytest

import pointgrasp.geometry as g
import synthetic_frame as sf

o3d = pytest.importorskip("open3d")


@pytest.fixture(scope="module", autouse=True)
def _open3d_single_thread():
    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    yield
    o3d.utility.set_max_threads(before)


def _cloud(points: np.ndarray):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))


def _intrinsic(cam: sf.Camera):
    return o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)


def adjusted_rand_index(a: np.ndarray, b: np.ndarray) -> float:
    """Hubert & Arabie's adjusted Rand index of two labelings (noise -1 is a label)."""
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1), dtype=np.int64)
    np.add.at(table, (ai, bi), 1)

    def pairs(x: np.ndarray) -> float:
        return float((x * (x - 1) // 2).sum())

    index = pairs(table)
    rows, cols = pairs(table.sum(axis=1)), pairs(table.sum(axis=0))
    expected = rows * cols / pairs(np.array([len(a)]))
    best = (rows + cols) / 2
    return 1.0 if best == expected else (index - expected) / (best - expected)


def test_adjusted_rand_index_reference_values():
    # Sanity of the helper itself: identical up to relabelling, and a known value.
    assert adjusted_rand_index(np.array([0, 0, 1, 1]), np.array([5, 5, 2, 2])) == 1.0
    assert adjusted_rand_index(np.array([0, 0, 1, 1]), np.array([0, 1, 0, 1])) == pytest.approx(
        -0.5
    )
    assert adjusted_rand_index(
        np.array([0, 0, 0, 1, 1, 1]), np.array([0, 0, 1, 1, 2, 2])
    ) == pytest.approx(0.24242424)


def _same_point_set(ours: np.ndarray, ref: np.ndarray, tol: float) -> None:
    """Equal as sets within `tol`: a bijection of nearest neighbours both ways."""
    assert ours.shape == ref.shape
    a, b = _cloud(ours), _cloud(ref)
    assert np.max(a.compute_point_cloud_distance(b)) < tol
    assert np.max(b.compute_point_cloud_distance(a)) < tol
    # Nearest-neighbour matching is a bijection when the points are far apart
    # compared with the tolerance.
    assert np.min(b.compute_nearest_neighbor_distance()) > 4 * tol


# --- depth -> points ------------------------------------------------------------


@pytest.mark.parametrize(
    ("depth_scale", "depth_trunc", "stride"),
    [(1000.0, 1.0, 1), (1000.0, 0.45, 1), (5000.0, 1000.0, 1), (1000.0, 0.8, 3)],
)
def test_depth_uint16_matches_open3d(small_frame, depth_scale, depth_trunc, stride):
    cam = small_frame.camera
    pcd = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(small_frame.depth),
        _intrinsic(cam),
        depth_scale=depth_scale,
        depth_trunc=depth_trunc,
        stride=stride,
    )
    ref = np.asarray(pcd.points)
    points, pixels = g.depth_to_points(
        small_frame.depth,
        cam.fx,
        cam.fy,
        cam.cx,
        cam.cy,
        depth_scale=depth_scale,
        max_depth_m=depth_trunc,
        stride=stride,
    )
    assert points.dtype == np.float32 and pixels.dtype == np.uint32
    assert points.shape == ref.shape  # same pixels kept (depth_trunc is exclusive)...
    np.testing.assert_allclose(points, ref, rtol=0, atol=1e-6)  # ...in the same order
    assert np.all(np.diff(pixels.astype(np.int64)) > 0)


def test_depth_truncation_is_exclusive_like_open3d(small_frame):
    # Pixels exactly at the cut: Open3D drops z >= depth_trunc.
    depth = small_frame.depth.copy()
    depth[::7, ::5] = 600
    cam = small_frame.camera
    ref = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(depth), _intrinsic(cam), depth_scale=1000.0, depth_trunc=0.6
    )
    points, _ = g.depth_to_points(depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=0.6)
    assert len(points) == len(ref.points)
    assert points[:, 2].max() < 0.6


def test_depth_float32_metres_matches_open3d():
    frame = sf.render(424, 240, seed=5, dtype=np.float32)
    cam = frame.camera
    # Open3D 0.20 divides float depth by depth_scale too, so metres need
    # depth_scale=1; PointGrasp takes float32 as metres and ignores it.
    pcd = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(frame.depth), _intrinsic(cam), depth_scale=1.0
    )
    points, pixels = g.depth_to_points(
        frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, depth_scale=123.0
    )
    assert points.shape == np.asarray(pcd.points).shape
    np.testing.assert_allclose(points, np.asarray(pcd.points), rtol=0, atol=1e-6)
    # And the pixel indices are those of the independent numpy back-projection.
    np.testing.assert_allclose(points, sf.points_of(frame), rtol=0, atol=1e-6)
    assert np.array_equal(pixels, np.flatnonzero(frame.depth.ravel() > 0))


# --- voxel down-sampling ----------------------------------------------------------


@pytest.mark.parametrize("voxel", [0.004, 0.01, 0.0137])
def test_voxel_down_sample_matches_open3d(small_frame, voxel):
    cam = small_frame.camera
    points, _ = g.depth_to_points(
        small_frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=1.0
    )
    ref = np.asarray(_cloud(points).voxel_down_sample(voxel).points)
    ours, voxel_of_input = g.voxel_down_sample(points, voxel)
    _same_point_set(ours, ref, 1e-6)
    # The map to inputs is consistent: each output point is its inputs' mean.
    counts = np.bincount(voxel_of_input, minlength=len(ours))
    assert counts.min() >= 1
    means = np.stack(
        [np.bincount(voxel_of_input, weights=points[:, k].astype(np.float64)) for k in range(3)],
        axis=1,
    )
    np.testing.assert_allclose(ours, means / counts[:, None], rtol=0, atol=1e-6)


def test_voxel_down_sample_random_cloud_matches_open3d(rng):
    # Off-image data: no pixel order, coordinates far from the origin.
    points = (rng.normal(size=(20000, 3)) * [0.3, 0.2, 0.1] + [3.0, -2.0, 7.0]).astype(np.float32)
    ours, _ = g.voxel_down_sample(points, 0.02)
    _same_point_set(ours, np.asarray(_cloud(points).voxel_down_sample(0.02).points), 1e-6)


@pytest.mark.parametrize("voxel", [0.004, 0.0137])
@pytest.mark.parametrize(("stride", "border_px"), [(1, 0), (1, 5), (2, 5)])
def test_depth_to_voxels_matches_open3d(small_frame, voxel, stride, border_px):
    cam = small_frame.camera
    depth = small_frame.depth.copy()
    depth[::7, ::5] = 0  # holes, so no-data pixels sit inside runs
    kwargs = dict(max_depth_m=1.0, stride=stride, border_px=border_px)
    points, pixels = g.depth_to_points(depth, cam.fx, cam.fy, cam.cx, cam.cy, **kwargs)
    ours, voxel_of_pixel = g.depth_to_voxels(
        depth, cam.fx, cam.fy, cam.cx, cam.cy, voxel, pixel_map=True, **kwargs
    )
    # Exactly the down-sampling of depth_to_points' cloud: values and order.
    down, voxel_of_input = g.voxel_down_sample(points, voxel)
    np.testing.assert_array_equal(ours, down)
    assert voxel_of_pixel is not None and voxel_of_pixel.shape == depth.shape
    expected = np.full(depth.size, -1, np.int32)
    expected[pixels] = voxel_of_input
    np.testing.assert_array_equal(voxel_of_pixel.ravel(), expected)
    # And Open3D's down-sampling of those points. (Open3D's own
    # create_from_depth_image agrees with depth_to_points to 1e-6 m, not to the
    # bit, so a point within that of a voxel boundary may change voxels.)
    _same_point_set(ours, np.asarray(_cloud(points).voxel_down_sample(voxel).points), 1e-6)
    without_map = g.depth_to_voxels(depth, cam.fx, cam.fy, cam.cx, cam.cy, voxel, **kwargs)
    np.testing.assert_array_equal(without_map[0], ours)
    assert without_map[1] is None


# --- plane RANSAC -------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_segment_plane_matches_open3d(noisy_frame, seed):
    cam = noisy_frame.camera
    points, _ = g.depth_to_points(
        noisy_frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=1.0
    )
    down, _ = g.voxel_down_sample(points, 0.004)
    o3d.utility.random.seed(seed)
    model, ref_inliers = _cloud(down).segment_plane(0.01, 3, 1000)
    model = np.asarray(model) / np.linalg.norm(np.asarray(model)[:3])
    plane, inliers, _ = g.segment_plane(
        down, distance_threshold=0.01, max_iterations=1000, seed=seed
    )
    if model[:3] @ plane[:3] < 0:
        model = -model
    angle_deg = np.degrees(np.arccos(np.clip(model[:3] @ plane[:3], -1.0, 1.0)))
    assert angle_deg < 1.0
    assert abs(model[3] - plane[3]) < 0.002
    a, b = set(np.asarray(ref_inliers).tolist()), set(inliers.tolist())
    assert len(a & b) / len(a | b) >= 0.99
    # Both found the rendered table, not a box top.
    assert np.degrees(np.arccos(abs(plane[:3] @ noisy_frame.table_plane[:3]))) < 1.0


# --- DBSCAN -------------------------------------------------------------------


def _blobs(rng: np.random.Generator, n_blobs: int = 6) -> np.ndarray:
    """Well-separated Gaussian blobs (centres >= 25 cm apart, sigma 1 cm) plus far noise."""
    centres = np.array([[0.25 * i, 0.1 * (i % 2), 0.5] for i in range(n_blobs)])
    blobs = [c + rng.normal(scale=0.01, size=(int(rng.integers(80, 400)), 3)) for c in centres]
    noise = rng.uniform([-1, 1, 2], [2, 2, 3], size=(40, 3))
    points = np.concatenate([*blobs, noise])
    return points[rng.permutation(len(points))].astype(np.float32)


def test_dbscan_matches_open3d_on_blobs(rng):
    points = _blobs(rng)
    ref = np.asarray(_cloud(points).cluster_dbscan(0.02, 10))
    ours = g.dbscan(points, 0.02, 10)
    assert ours.dtype == np.int32
    assert np.array_equal(ours == -1, ref == -1)
    assert adjusted_rand_index(ours, ref) == 1.0
    assert ours.max() == ref.max() == 5


def test_dbscan_matches_open3d_on_frame_objects(small_frame):
    # The chain's clustering input: points 1-50 cm above the table.
    cam = small_frame.camera
    points, _ = g.depth_to_points(
        small_frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=1.0
    )
    down, _ = g.voxel_down_sample(points, 0.004)
    plane, inliers, _ = g.segment_plane(down, distance_threshold=0.01)
    polygon, _, _ = g.plane_hull(down, plane, inliers)
    objects = down[g.prism_crop(down, plane, polygon, min_height=0.01, max_height=0.5)]
    ref = np.asarray(_cloud(objects).cluster_dbscan(0.02, 10))
    ours = g.dbscan(objects, 0.02, 10)
    assert adjusted_rand_index(ours, ref) == 1.0
    assert ours.max() + 1 == len(small_frame.objects)


# --- statistical outlier removal ------------------------------------------------------


@pytest.mark.parametrize(("nb_neighbors", "std_ratio"), [(20, 2.0), (8, 1.0), (30, 0.5)])
def test_statistical_outlier_removal_matches_open3d(rng, nb_neighbors, std_ratio):
    surface = rng.uniform(-0.1, 0.1, size=(3000, 3)) * [1, 1, 0.05]
    outliers = rng.uniform(-0.3, 0.3, size=(60, 3))
    duplicates = np.repeat(surface[:5], 4, axis=0)  # mean distance 0 for small k
    points = np.concatenate([surface, outliers, duplicates]).astype(np.float32)
    _, ref = _cloud(points).remove_statistical_outlier(nb_neighbors, std_ratio)
    ours = g.statistical_outlier_removal(points, nb_neighbors, std_ratio)
    assert ours.dtype == np.uint32
    assert np.array_equal(ours, np.asarray(ref))


# --- hull ---------------------------------------------------------------------


def monotone_chain_area(xy: np.ndarray) -> float:
    """Independent reference: Andrew's monotone chain + shoelace, in numpy/Python."""
    pts = sorted(map(tuple, np.unique(xy, axis=0)))

    def half(seq):
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2:
                (ox, oy), (ax, ay) = out[-2], out[-1]
                if (ax - ox) * (p[1] - oy) - (ay - oy) * (p[0] - ox) > 0:
                    break
                out.pop()
            out.append(p)
        return out[:-1]

    hull = np.array(half(pts) + half(pts[::-1]))
    x, y = hull[:, 0], hull[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_plane_hull_area_matches_qhull(small_frame):
    cam = small_frame.camera
    points, _ = g.depth_to_points(
        small_frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=1.0
    )
    down, _ = g.voxel_down_sample(points, 0.004)
    plane, inliers, _ = g.segment_plane(down, distance_threshold=0.01)
    polygon, vertices, vertex_index = g.plane_hull(down, plane, inliers)
    x, y = polygon[:, 0], polygon[:, 1]
    area = 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert area > 0.1  # counter-clockwise, and a table-sized region
    xy = g.plane_coordinates(down[inliers], plane)
    assert area == pytest.approx(monotone_chain_area(xy), rel=1e-9)
    # Qhull (3-D only): the projected points lifted into a 1 mm slab; its
    # volume over the thickness is the polygon's area.
    thickness = 1e-3
    slab = np.concatenate([np.c_[xy, np.zeros(len(xy))], np.c_[xy, np.full(len(xy), thickness)]])
    qhull, _ = _cloud(slab).compute_convex_hull(joggle_inputs=True)
    assert area == pytest.approx(qhull.get_volume() / thickness, rel=1e-3)
    # Vertices lie on the plane, and are inlier points' projections.
    np.testing.assert_allclose(vertices @ plane[:3] + plane[3], 0, atol=1e-6)
    assert set(vertex_index.tolist()) <= set(inliers.tolist())


# --- boxes ----------------------------------------------------------------------


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize("case", range(4))
def test_pca_box_matches_open3d_obb(rng, case):
    """``pca_box`` equals Open3D's ``get_oriented_bounding_box`` to 1 mm when both
    PCAs see the same axes -- here, not in general.

    Open3D takes the PCA of the vertices of the points' 3-D convex hull;
    ``pca_box`` takes the PCA of all the points (both then span every point
    along their axes). They agree when the hull's vertices have the cloud's
    principal axes: a symmetric solid sampled evenly, as this cuboid (hull
    vertices = its 8 corners, a symmetric grid inside). On an ordinary
    depth-camera view (a box seen on three faces, 1 mm noise) the two axes differ
    by degrees and the extents by up to ~1 cm
    (``test_pca_box_differs_from_open3d_on_a_camera_view``). pointgrasp keeps PCA
    of all points on purpose: every observed point weighs in, so the few silhouette
    outliers that become hull vertices do not turn the box.
    """
    # Well-conditioned: a cuboid with distinct sides given by its 8 corners
    # and a symmetric grid strictly inside, rotated and moved at random. Open3D's
    # OBB is PCA of the hull vertices -- here exactly the corners. (A grid that
    # includes the faces is ill-conditioned for Open3D: after f32 rounding the
    # face points are not coplanar, Qhull keeps an arbitrary subset of them as
    # vertices, and its axes tilt by degrees.)
    sides = np.array([0.12, 0.07, 0.03]) * (1 + 0.2 * case)
    axes = [np.linspace(-0.4 * s, 0.4 * s, n) for s, n in zip(sides, (25, 15, 7))]
    inside = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    corners = (
        np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]) * sides
    )
    grid = np.concatenate([corners, inside])
    rot, centre = _rotation(rng), rng.uniform(-0.5, 0.5, size=3) + np.array([0.0, 0.0, 0.6])
    points = (grid @ rot.T + centre).astype(np.float32)
    obb = _cloud(points).get_oriented_bounding_box()
    center, extent, rotation = g.pca_box(points)
    np.testing.assert_allclose(np.sort(extent), np.sort(np.asarray(obb.extent)), rtol=0, atol=1e-3)
    np.testing.assert_allclose(center, np.asarray(obb.center), rtol=0, atol=1e-3)
    np.testing.assert_allclose(np.sort(extent)[::-1], np.sort(sides)[::-1], rtol=0, atol=1e-5)
    # Same axes up to sign and order.
    cos = np.abs(rotation.T @ np.asarray(obb.R))
    assert np.allclose(np.sort(cos.max(axis=1)), 1.0, atol=1e-4)


def test_pca_box_differs_from_open3d_on_a_camera_view(rng):
    """The documented difference: on a box seen on three faces (what a depth camera
    sees, 1 mm noise), ``pca_box`` of all points and Open3D's OBB differ by
    millimetres to about a centimetre, and ``pca_box`` of the 3-D hull's vertices
    (Open3D's construction) is Open3D's box."""
    sides = np.array([0.12, 0.07, 0.05])
    faces = []
    for ax in range(3):
        u = rng.uniform(-0.5, 0.5, (3000, 3)) * sides
        u[:, ax] = 0.5 * sides[ax]
        faces.append(u)
    pts = np.concatenate(faces) + rng.normal(scale=0.001, size=(9000, 3))
    points = (pts @ _rotation(rng).T + [0.1, 0.0, 0.6]).astype(np.float32)
    cloud = _cloud(points)
    obb = cloud.get_oriented_bounding_box()
    ref = np.sort(np.asarray(obb.extent))
    _, extent, _ = g.pca_box(points)
    assert 1e-3 < np.max(np.abs(np.sort(extent) - ref)) < 0.02
    hull, _ = cloud.compute_convex_hull()
    _, extent_h, _ = g.pca_box(np.asarray(hull.vertices))
    np.testing.assert_allclose(np.sort(extent_h), ref, rtol=0, atol=1e-4)
