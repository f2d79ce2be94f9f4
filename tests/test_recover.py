"""Full-resolution object recovery (``geometry.recover_objects``) against a
brute-force numpy reference on rendered frames, plus its bad-input errors."""

from __future__ import annotations

import numpy as np
import pytest

import pointgrasp.geometry as g
import synthetic_frame as sf
from pointgrasp.errors import InvalidInputError

STRIDE = 3
EPS = 0.02
MIN_H, SIGMAS, K_SIGMA, MAX_H = 0.0025, 3.0, 0.08 / (450 * 0.05), 0.35
MIN_POINTS = 60


def _coarse(frame: sf.Frame):
    cam = frame.camera
    pts, pix = g.depth_to_points(
        frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=1.2, border_px=8, stride=STRIDE
    )
    plane, inliers, _ = g.segment_plane(pts, distance_threshold=0.01, seed=1)
    polygon, _, _ = g.plane_hull(pts, plane, inliers)
    above = g.prism_crop(pts, plane, polygon, min_height=0.006, max_height=MAX_H)
    labels = g.dbscan(np.ascontiguousarray(pts[above]), EPS, 5)
    return plane, np.ascontiguousarray(pts[above]), pix[above], labels


def _reference(frame: sf.Frame, plane, cpts, cpix, labels):
    """Per cluster: every pixel of the grown, border-clamped box whose
    full-frame point is in the height band and strictly within EPS (f32) of
    one of the cluster's coarse points."""
    cam = frame.camera
    h_img, w_img = frame.depth.shape
    full, full_pix = g.depth_to_points(frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=1.2)
    point_of = np.full(h_img * w_img, -1, dtype=np.int64)
    point_of[full_pix] = np.arange(len(full_pix))
    n = np.asarray(plane[:3]) / np.linalg.norm(plane[:3])
    d = plane[3] / np.linalg.norm(plane[:3])
    out = []
    for k in range(int(labels.max()) + 1 if len(labels) else 0):
        idx = np.flatnonzero(labels == k)
        if len(idx) == 0 or len(idx) * STRIDE * STRIDE < MIN_POINTS:
            continue
        u, v = cpix[idx] % w_img, cpix[idx] // w_img
        u0, u1 = max(int(u.min()) - STRIDE, 8), min(int(u.max()) + STRIDE, w_img - 9)
        v0, v1 = max(int(v.min()) - STRIDE, 8), min(int(v.max()) + STRIDE, h_img - 9)
        box = (np.arange(v0, v1 + 1)[:, None] * w_img + np.arange(u0, u1 + 1)[None]).ravel()
        box = box[point_of[box] >= 0]
        p = full[point_of[box]]
        z = p[:, 2].astype(np.float64)
        height = p.astype(np.float64) @ n + d
        band = (height >= np.maximum(MIN_H, SIGMAS * K_SIGMA * z * z)) & (height <= MAX_H)
        p, box = p[band], box[band]
        q = cpts[idx]
        diff = p[:, None, :] - q[None, :, :]
        d2 = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1] + diff[..., 2] * diff[..., 2]
        near = (d2 < np.float32(EPS * EPS)).any(axis=1)
        if near.sum() >= MIN_POINTS:
            out.append((k, box[near], p[near]))
    return out


def _recover(frame, plane, cpts, cpix, labels, **overrides):
    cam = frame.camera
    kwargs = dict(
        coarse_stride=STRIDE,
        radius_m=EPS,
        max_depth_m=1.2,
        border_px=8,
        min_height_m=MIN_H,
        noise_sigmas=SIGMAS,
        sigma_per_m2=K_SIGMA,
        max_height_m=MAX_H,
        min_object_points=MIN_POINTS,
    )
    kwargs.update(overrides)
    return g.recover_objects(
        frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, plane, cpts, cpix, labels, **kwargs
    )


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_matches_brute_force_reference(seed):
    frame = sf.render(424, 240, seed=seed, objects=sf.random_objects(seed, n_boxes=2, n_spheres=2))
    plane, cpts, cpix, labels = _coarse(frame)
    assert labels.max() >= 1, "the scene should have objects"
    pts, pix, offsets, got_labels = _recover(frame, plane, cpts, cpix, labels)
    want = _reference(frame, plane, cpts, cpix, labels)
    assert [k for k, _, _ in want] == got_labels.tolist()
    assert offsets[0] == 0 and offsets[-1] == len(pts) == len(pix)
    for (k, want_pix, want_pts), a, b in zip(want, offsets[:-1], offsets[1:]):
        np.testing.assert_array_equal(pix[a:b], want_pix, err_msg=f"cluster {k}")
        # Bit-identical to the full-frame back-projection of the same pixel.
        np.testing.assert_array_equal(pts[a:b], want_pts)


@pytest.mark.parametrize("seed", [0, 1])
def test_either_sign_of_the_plane_recovers_and_grasps_the_same(seed):
    # Open3D's segment_plane returns either sign: heights are measured toward
    # the camera whichever the caller passes, as prism_crop measures them.
    frame = sf.render(424, 240, seed=seed, objects=sf.random_objects(seed, n_boxes=2, n_spheres=2))
    plane, cpts, cpix, labels = _coarse(frame)
    away = -np.asarray(plane)
    toward = _recover(frame, plane, cpts, cpix, labels)
    flipped = _recover(frame, away, cpts, cpix, labels)
    assert len(toward[3]) >= 2
    for a, b in zip(toward, flipped):
        np.testing.assert_array_equal(a, b)
    pts, _, offsets, _ = toward
    for a, b in zip(offsets[:-1], offsets[1:]):
        obj = np.ascontiguousarray(pts[a:b])
        assert repr(g.grasp_object(obj, plane)) == repr(g.grasp_object(obj, away))
        assert repr(g.fit_primitives(obj, plane)) == repr(g.fit_primitives(obj, away))


def test_noise_labels_and_small_clusters_recover_nothing():
    frame = sf.render(424, 240, seed=5)
    plane, cpts, cpix, labels = _coarse(frame)
    pts, _, offsets, got = _recover(frame, plane, cpts, cpix, np.full_like(labels, -1))
    assert len(pts) == 0 and offsets.tolist() == [0] and len(got) == 0
    pts, _, offsets, got = _recover(frame, plane, cpts, cpix, labels, min_object_points=10**9)
    assert len(pts) == 0 and len(got) == 0


def test_bad_input_names_the_argument():
    frame = sf.render(424, 240, seed=6)
    plane, cpts, cpix, labels = _coarse(frame)
    with pytest.raises(InvalidInputError, match="labels"):
        _recover(frame, plane, cpts, cpix, labels.astype(np.int64))
    with pytest.raises(InvalidInputError, match="labels"):
        _recover(frame, plane, cpts, cpix, labels[:-1])
    with pytest.raises(InvalidInputError, match="coarse_pixels"):
        _recover(frame, plane, cpts, np.full_like(cpix, 424 * 240), labels)
    with pytest.raises(InvalidInputError, match="plane"):
        _recover(frame, [0.0, 0.0, 0.0, 1.0], cpts, cpix, labels)
    with pytest.raises(InvalidInputError, match="coarse_stride"):
        _recover(frame, plane, cpts, cpix, labels, coarse_stride=0)
    with pytest.raises(InvalidInputError, match="radius_m"):
        _recover(frame, plane, cpts, cpix, labels, radius_m=float("nan"))
    with pytest.raises(InvalidInputError, match="coarse_points"):
        bad = cpts.copy()
        bad[0, 0] = np.nan
        _recover(frame, plane, bad, cpix, labels)
    cam = frame.camera
    with pytest.raises(InvalidInputError, match="depth"):
        g.recover_objects(
            frame.depth.astype(np.int32), cam.fx, cam.fy, cam.cx, cam.cy, plane, cpts, cpix,
            labels, coarse_stride=STRIDE, radius_m=EPS,
        )  # fmt: skip
