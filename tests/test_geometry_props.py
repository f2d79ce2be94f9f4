"""Invariants of ``pointgrasp.geometry`` (hypothesis, bounded and derandomised).

- Rigid motions: moving the input moves planes, hulls (area preserved) and
  boxes (extents preserved, centre moved) accordingly.
- A plane's sign does not matter to the crop and the plane-aligned box: both
  measure heights toward the camera centre (PCL's viewpoint flip).
- Cluster labels do not depend on point order, up to relabelling.
- The same seed gives bit-identical results on 1 and 2 threads.

Clouds are made by numpy from a drawn seed, so every example is cheap and
reproducible; ``derandomize=True`` makes the example sequence fixed too.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import pointgrasp
import pointgrasp.geometry as g
import synthetic_frame  # benches/, on sys.path from conftest.py

PROPS = settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)

seeds = st.integers(min_value=0, max_value=2**32 - 1)
quaternions = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.2
)
translations = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


def rotation_of(q: list[float]) -> np.ndarray:
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def moved(points: np.ndarray, rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (points.astype(np.float64) @ rot.T + t).astype(np.float32)


def moved_plane(plane: np.ndarray, rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    n = rot @ plane[:3]
    return np.array([*n, plane[3] - n @ t])


def table_scene(seed: int) -> np.ndarray:
    """A noisy 40 x 30 cm table (3000 points) with two boxes and some clutter."""
    rng = np.random.default_rng(seed)
    table = np.c_[
        rng.uniform(-0.2, 0.2, 3000), rng.uniform(-0.15, 0.15, 3000), rng.normal(0, 0.001, 3000)
    ]
    boxes = [
        c + rng.uniform(-1, 1, size=(300, 3)) * [0.03, 0.02, 0.04] + [0, 0, 0.045]
        for c in (np.array([-0.1, 0.0, 0.0]), np.array([0.08, 0.05, 0.0]))
    ]
    clutter = rng.uniform([-0.3, -0.3, 0.1], [0.3, 0.3, 0.4], size=(100, 3))
    points = np.concatenate([table, *boxes, clutter]) + np.array([0.0, 0.0, 0.6])
    return points[rng.permutation(len(points))].astype(np.float32)


def blobs(seed: int) -> np.ndarray:
    """Five 1 cm Gaussian blobs 20 cm apart plus a few far, isolated points."""
    rng = np.random.default_rng(seed)
    centres = rng.permutation(np.array([[0.2 * i, 0.0, 0.5] for i in range(5)]))
    parts = [c + rng.normal(scale=0.01, size=(int(rng.integers(50, 250)), 3)) for c in centres]
    parts.append(rng.uniform([-1, 1, 2], [1, 2, 3], size=(10, 3)))
    return np.concatenate(parts).astype(np.float32)


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal labelings up to a renaming of the cluster ids (noise -1 kept)."""
    if not np.array_equal(a == -1, b == -1):
        return False
    pairs = {(int(x), int(y)) for x, y in zip(a, b)}
    return len(pairs) == len({x for x, _ in pairs}) == len({y for _, y in pairs})


# --- rigid motions --------------------------------------------------------------


@PROPS
@given(seed=seeds, q=quaternions, t=translations)
def test_rigid_motion_moves_the_plane(seed, q, t):
    rot, t = rotation_of(q), np.asarray(t)
    points = table_scene(seed)
    plane, inliers, _ = g.segment_plane(points, distance_threshold=0.005, seed=7)
    plane2, inliers2, _ = g.segment_plane(moved(points, rot, t), distance_threshold=0.005, seed=7)
    expect = moved_plane(plane, rot, t)
    if expect[:3] @ plane2[:3] < 0:  # each is oriented toward its own origin
        expect = -expect
    assert np.degrees(np.arccos(min(1.0, expect[:3] @ plane2[:3]))) < 0.05
    assert abs(expect[3] - plane2[3]) < 1e-4
    # The same points, give or take a few at the edge of the band (f32 rounding).
    a, b = set(inliers.tolist()), set(inliers2.tolist())
    assert len(a & b) / len(a | b) > 0.995


@PROPS
@given(seed=seeds, q=quaternions, t=translations)
def test_rigid_motion_preserves_hull_area(seed, q, t):
    rot, t = rotation_of(q), np.asarray(t)
    points = table_scene(seed)
    plane, inliers, _ = g.segment_plane(points, distance_threshold=0.005, seed=1)
    polygon, _, _ = g.plane_hull(points, plane, inliers)
    polygon2, _, _ = g.plane_hull(moved(points, rot, t), moved_plane(plane, rot, t), inliers)

    def area(p: np.ndarray) -> float:
        return 0.5 * float(
            np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1))
        )

    assert area(polygon) > 0 and area(polygon2) > 0  # counter-clockwise both times
    assert area(polygon2) == pytest.approx(area(polygon), rel=1e-5)


@PROPS
@given(seed=seeds)
def test_hull_indices_in_any_layout_give_the_same_hull(seed):
    # uint32 contiguous indices are borrowed, every other layout is converted:
    # the same hull either way.
    points = table_scene(seed)
    plane, inliers, _ = g.segment_plane(points, distance_threshold=0.005, seed=1)
    want = g.plane_hull(points, plane, inliers)
    strided = np.repeat(inliers, 2)[::2]
    assert not strided.flags["C_CONTIGUOUS"]
    for layout in (strided, inliers.astype(np.int64), inliers.tolist()):
        got = g.plane_hull(points, plane, layout)
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)


@PROPS
@given(seed=seeds, q=quaternions, t=translations)
def test_rigid_motion_moves_boxes(seed, q, t):
    rot, t = rotation_of(q), np.asarray(t)
    rng = np.random.default_rng(seed)
    # An anisotropic blob: distinct principal axes, so PCA is well defined.
    points = (rng.normal(size=(2000, 3)) * [0.05, 0.02, 0.008] + [0.0, 0.0, 0.5]).astype(np.float32)
    center, extent, rotation = g.pca_box(points)
    center2, extent2, rotation2 = g.pca_box(moved(points, rot, t))
    np.testing.assert_allclose(extent2, extent, rtol=0, atol=2e-5)
    np.testing.assert_allclose(center2, rot @ center + t, rtol=0, atol=2e-5)
    # Axes move with the cloud (up to the sign convention).
    assert np.allclose(np.abs(np.sum(rotation2 * (rot @ rotation), axis=0)), 1.0, atol=1e-4)
    # The plane-aligned box too, on the plane moved alongside, as long as the camera
    # (which does not move) stays on the blob's side of it: the box stands on the
    # camera's side of the plane, whichever its sign.
    plane = np.array([0.0, 0.0, -1.0, 0.53])  # 3 cm behind the blob, facing the camera
    assume(moved_plane(plane, rot, t)[3] > 0.05)
    c, e, _ = g.plane_aligned_box(points, plane)
    c2, e2, _ = g.plane_aligned_box(moved(points, rot, t), moved_plane(plane, rot, t))
    np.testing.assert_allclose(e2, e, rtol=0, atol=2e-5)
    np.testing.assert_allclose(c2, rot @ c + t, rtol=0, atol=2e-5)


@PROPS
@given(seed=seeds)
def test_either_sign_of_the_plane_crops_and_boxes_toward_the_camera(seed):
    # Open3D's segment_plane returns either sign; a plane facing away from the camera
    # cropped nothing and gave boxes of height 0 (PCL flips it toward the viewpoint).
    points = table_scene(seed)
    points[:, 2] = 1.2 - points[:, 2]  # the objects on the camera's side of the table
    plane, inliers, _ = g.segment_plane(points, distance_threshold=0.005, seed=1)
    assert plane[3] > 0  # segment_plane's own: facing the camera
    crops, unders = [], []
    for p in (plane, -plane, -2.5 * plane):
        polygon, _, _ = g.plane_hull(points, p, inliers)
        crops.append(g.prism_crop(points, p, polygon, min_height=0.01, max_height=0.5))
        unders.append(g.prism_crop(points, p, polygon, min_height=-0.5, max_height=-0.004))
    assert len(crops[0]) >= 500  # most of the two boxes (600 points) and clutter
    assert len(unders[0]) < len(crops[0])
    for crop, under in zip(crops[1:], unders[1:]):
        np.testing.assert_array_equal(crop, crops[0])
        np.testing.assert_array_equal(under, unders[0])
    objects = points[crops[0]]
    labels = g.dbscan(objects, 0.02, 8)
    want = g.plane_aligned_box(objects, plane)
    assert want[1][2] > 0.07  # the boxes stand ~9 cm tall, clutter higher
    for p in (-plane, -2.5 * plane):
        for a, b in zip(g.plane_aligned_box(objects, p), want):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        for a, b in zip(
            g.plane_aligned_boxes(objects, labels, p), g.plane_aligned_boxes(objects, labels, plane)
        ):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@PROPS
@given(seed=seeds, trim=st.sampled_from([0.0, 0.05]))
def test_cluster_boxes_are_the_per_cluster_boxes(seed, trim):
    points = blobs(seed)
    labels = g.dbscan(points, 0.02, 8)
    plane = np.array([0.0, 0.0, -1.0, 0.53])
    batched = (g.pca_boxes(points, labels), g.plane_aligned_boxes(points, labels, plane, trim=trim))
    assert all(len(part) == labels.max() + 1 for boxes in batched for part in boxes)
    for k in range(labels.max() + 1):
        cluster = points[labels == k]
        singles = (g.pca_box(cluster), g.plane_aligned_box(cluster, plane, trim=trim))
        for boxes, single in zip(batched, singles):
            for part, want in zip(boxes, single):
                np.testing.assert_array_equal(part[k], want)


def test_cluster_boxes_mark_clusters_without_a_box():
    points = blobs(1)
    labels = np.full(len(points), -1, np.int32)
    labels[:60] = 0
    labels[60] = 2  # one point: no PCA axes (label 1 has none at all)
    centers, extents, rotations = g.pca_boxes(points, labels)
    assert centers.shape == extents.shape == (3, 3) and rotations.shape == (3, 3, 3)
    assert np.isfinite(centers[0]).all() and np.isfinite(rotations[0]).all()
    assert np.isnan(centers[1:]).all() and np.isnan(extents[1:]).all()
    assert np.isnan(rotations[1:]).all()
    empty = g.pca_boxes(points, np.full(len(points), -1, np.int32))
    assert [part.shape for part in empty] == [(0, 3), (0, 3), (0, 3, 3)]


# --- point order --------------------------------------------------------------------


@PROPS
@given(seed=seeds, order_seed=seeds)
def test_dbscan_labels_do_not_depend_on_point_order(seed, order_seed):
    points = blobs(seed)
    perm = np.random.default_rng(order_seed).permutation(len(points))
    labels = g.dbscan(points, 0.02, 8)
    labels_perm = g.dbscan(points[perm], 0.02, 8)
    back = np.empty_like(labels_perm)
    back[perm] = labels_perm
    assert same_partition(labels, back)
    assert labels.max() == 4  # five blobs, the far points are noise
    # Clusters are numbered by their first point in input order.
    first = [np.flatnonzero(labels == k)[0] for k in range(labels.max() + 1)]
    assert first == sorted(first)


@PROPS
@given(seed=seeds, order_seed=seeds)
def test_euclidean_clusters_do_not_depend_on_point_order(seed, order_seed):
    # Connected components are order-free on any cloud, border points or not.
    rng = np.random.default_rng(seed)
    points = rng.uniform(0, 0.3, size=(800, 3)).astype(np.float32)
    perm = np.random.default_rng(order_seed).permutation(len(points))
    labels = g.euclidean_clusters(points, 0.02, min_size=3)
    back = np.empty_like(labels)
    back[perm] = g.euclidean_clusters(points[perm], 0.02, min_size=3)
    assert same_partition(labels, back)


def test_same_partition_helper_can_fail():
    assert same_partition(np.array([0, 0, 1, -1]), np.array([3, 3, 0, -1]))
    assert not same_partition(np.array([0, 0, 1, 1]), np.array([0, 1, 1, 1]))
    assert not same_partition(np.array([0, 0, -1]), np.array([0, 0, 1]))


# --- thread counts ------------------------------------------------------------------


@contextmanager
def threads(n: int) -> Iterator[None]:
    before = pointgrasp.get_num_threads()
    pointgrasp.set_num_threads(n)
    try:
        yield
    finally:
        pointgrasp.set_num_threads(before)


def run_stages(points: np.ndarray, seed: int) -> list[np.ndarray]:
    plane, inliers, iterations = g.segment_plane(points, distance_threshold=0.005, seed=seed)
    down, voxel_of_input = g.voxel_down_sample(points, 0.007)
    return [
        plane,
        inliers,
        np.array([iterations]),
        g.dbscan(points, 0.015, 6),
        down,
        voxel_of_input,
        g.statistical_outlier_removal(points, 12, 1.5),
    ]


@PROPS
@given(seed=seeds)
def test_same_seed_same_result_on_one_and_two_threads(seed):
    points = table_scene(seed)
    with threads(1):
        one = run_stages(points, seed)
    with threads(2):
        assert pointgrasp.get_num_threads() == 2
        two = run_stages(points, seed)
    for a, b in zip(one, two):
        assert a.dtype == b.dtype and np.array_equal(a, b)


@PROPS
@given(
    seed=seeds,
    voxel=st.floats(0.002, 0.3),
    metres=st.booleans(),
    pixel_map=st.booleans(),
)
def test_depth_to_voxels_is_the_same_on_one_two_and_three_threads(seed, voxel, metres, pixel_map):
    # The same voxels, order, sums and pixel map bit for bit, whatever the
    # thread count: with n > 1 this 424x240 frame is read in n bands of rows
    # on threads of the call's own, merged (pg-core's voxel tests also check
    # the bands on a rayon pool).
    frame = synthetic_frame.render(
        424,
        240,
        seed=seed % 2**31,
        objects=synthetic_frame.random_objects(seed % 2**31),
        dtype=np.float32 if metres else np.uint16,
    )
    cam = frame.camera
    results = []
    for n in (1, 2, 3):
        with threads(n):
            results.append(
                g.depth_to_voxels(
                    frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, voxel, pixel_map=pixel_map
                )
            )
    (one_points, one_map), *others = results
    assert len(one_points) > 0
    for points, voxel_map in others:
        assert points.tobytes() == one_points.tobytes()
        if pixel_map:
            assert np.array_equal(voxel_map, one_map)
        else:
            assert voxel_map is None and one_map is None


def test_thread_count_round_trips():
    with threads(1):
        assert pointgrasp.get_num_threads() == 1
    with threads(2):
        assert pointgrasp.get_num_threads() == 2


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="counts threads in /proc")
def test_depth_to_voxels_and_the_thread_count_start_no_pool():
    # In a fresh interpreter: asking for the thread count, and a depth -> voxel
    # call (its bands run on threads of its own, joined before it returns),
    # leave no thread behind; the pool's workers start only with a call that
    # uses the pool.
    script = textwrap.dedent(
        """
        import os, numpy as np, pointgrasp.geometry as g
        def tasks():
            return len(os.listdir("/proc/self/task"))
        depth = np.full((480, 848), 700, np.uint16)
        before = tasks()
        n = g.get_num_threads()
        g.depth_to_voxels(depth, 600.0, 600.0, 424.0, 240.0, 0.004)
        after_voxels = tasks()
        pts = np.random.default_rng(0).random((300_000, 3)).astype(np.float32)
        g.segment_plane(pts, distance_threshold=0.01, seed=0)
        print(n, before, after_voxels, tasks())
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    ).stdout.split()
    n, before, after_voxels, after_pool = map(int, out)
    assert after_voxels == before
    if n > 1:
        assert after_pool == before + n, "the pool starts with a call that uses it"
