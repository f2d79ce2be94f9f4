"""FPS, ball query and 3-NN (pointgrasp._core, crate pg-core `sampling`)
against straightforward numpy references."""

from __future__ import annotations

import numpy as np
import pytest

from pointgrasp import _core
from pointgrasp.errors import DegenerateInputError, InvalidInputError


def fps_reference(points: np.ndarray, m: int, start: int) -> np.ndarray:
    p = points.astype(np.float64)
    nearest = np.full(len(p), np.inf)
    out = [start]
    for _ in range(1, m):
        d = ((p - p[out[-1]]) ** 2).sum(axis=1)
        nearest = np.minimum(nearest, d)
        out.append(int(np.argmax(nearest)))  # argmax: first index among ties
    return np.array(out, dtype=np.int64)


def ball_query_reference(
    points: np.ndarray, queries: np.ndarray, radius: float, k: int
) -> np.ndarray:
    p, q = points.astype(np.float64), queries.astype(np.float64)
    rows = []
    for x in q:
        d = ((p - x) ** 2).sum(axis=1)
        hit = np.flatnonzero(d < radius * radius)[:k]
        if len(hit) == 0:
            hit = np.array([int(np.argmin(d))])
        rows.append(np.concatenate([hit, np.full(k - len(hit), hit[0])]))
    return np.array(rows, dtype=np.int64)


def three_nn_reference(known: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k, q = known.astype(np.float64), queries.astype(np.float64)
    d = ((q[:, None, :] - k[None, :, :]) ** 2).sum(axis=2)
    idx = np.argsort(d, axis=1, kind="stable")[:, :3]
    dist = np.sqrt(np.take_along_axis(d, idx, axis=1))
    w = 1.0 / (dist + 1e-8)
    return idx, w / w.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fps_matches_reference(seed):
    rng = np.random.default_rng(seed)
    pts = (rng.normal(size=(1500, 3)) * [0.05, 0.03, 0.02]).astype(np.float32)
    start = int(rng.integers(len(pts)))
    got = _core.farthest_point_sampling(pts, 200, start_index=start)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, fps_reference(pts, 200, start))


def test_fps_is_deterministic_and_float64_is_accepted():
    rng = np.random.default_rng(5)
    pts = rng.random((300, 3))
    a = _core.farthest_point_sampling(pts, 50, start_index=7)
    b = _core.farthest_point_sampling(pts.astype(np.float32), 50, start_index=7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, _core.farthest_point_sampling(pts, 50, start_index=7))


def test_fps_bad_arguments_raise():
    pts = np.zeros((5, 3), np.float32)
    with pytest.raises(DegenerateInputError):
        _core.farthest_point_sampling(pts, 6)
    with pytest.raises(DegenerateInputError):
        _core.farthest_point_sampling(np.zeros((0, 3), np.float32), 1)
    with pytest.raises(InvalidInputError):
        _core.farthest_point_sampling(pts, 2, start_index=5)
    with pytest.raises(InvalidInputError):
        _core.farthest_point_sampling(np.zeros((5, 2), np.float32), 2)
    bad = pts.copy()
    bad[2, 0] = np.nan
    with pytest.raises(InvalidInputError):
        _core.farthest_point_sampling(bad, 2)


@pytest.mark.parametrize("seed", [0, 1])
def test_ball_query_matches_reference(seed):
    rng = np.random.default_rng(seed)
    pts = (rng.random((2000, 3)) * 0.2).astype(np.float32)
    centers = _core.farthest_point_sampling(pts, 128, start_index=0)
    queries = np.ascontiguousarray(pts[centers])
    got = _core.ball_query(pts, queries, 0.02, 16)
    assert got.shape == (128, 16) and got.dtype == np.int64
    np.testing.assert_array_equal(got, ball_query_reference(pts, queries, 0.02, 16))


def test_ball_query_far_queries_get_their_nearest_point():
    rng = np.random.default_rng(3)
    pts = (rng.random((200, 3)) * 0.1).astype(np.float32)
    queries = (rng.random((20, 3)) * 0.1 + 0.5).astype(np.float32)
    np.testing.assert_array_equal(
        _core.ball_query(pts, queries, 0.01, 4), ball_query_reference(pts, queries, 0.01, 4)
    )
    with pytest.raises(InvalidInputError):
        _core.ball_query(pts, queries, 0.0, 4)
    with pytest.raises(InvalidInputError):
        _core.ball_query(pts, queries, 0.01, 0)


def test_three_nn_matches_reference():
    rng = np.random.default_rng(9)
    known = rng.random((256, 3)).astype(np.float32)
    queries = rng.random((1000, 3)).astype(np.float32)
    idx, w = _core.three_nn(known, queries)
    ref_idx, ref_w = three_nn_reference(known, queries)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(w, ref_w, rtol=1e-5, atol=1e-6)
    assert w.dtype == np.float32


def test_three_nn_with_fewer_than_three_known_points():
    idx, w = _core.three_nn(
        np.array([[0, 0, 0], [1, 0, 0]], np.float32), np.array([[0.1, 0, 0]], np.float32)
    )
    assert idx.shape == (1, 3) and set(idx[0].tolist()) <= {0, 1}
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-6)


def test_pointnet_indices_batch_equals_separate_calls():
    rng = np.random.default_rng(11)
    pts = rng.random((2, 400, 3)).astype(np.float32)
    levels = [(64, 0.1, 8), (16, 0.3, 4)]
    out = _core.pointnet_indices(pts, levels)
    assert out["sa1_groups"].shape == (2, 64, 8) and out["fp1_weight"].shape == (2, 400, 3)
    for b in range(2):
        c1 = _core.farthest_point_sampling(pts[b], 64)
        p1 = np.ascontiguousarray(pts[b][c1])
        np.testing.assert_array_equal(out["sa1_centers"][b], c1)
        np.testing.assert_array_equal(out["sa1_groups"][b], _core.ball_query(pts[b], p1, 0.1, 8))
        idx, w = _core.three_nn(p1, pts[b])
        np.testing.assert_array_equal(out["fp1_index"][b], idx)
        np.testing.assert_array_equal(out["fp1_weight"][b], w)
    with pytest.raises(InvalidInputError):
        _core.pointnet_indices(pts, [])


def test_nearest_neighbour_matches_reference():
    rng = np.random.default_rng(12)
    known = rng.random((300, 3)).astype(np.float32)
    queries = rng.random((2000, 3)).astype(np.float32)
    d = ((queries[:, None, :].astype(np.float64) - known[None].astype(np.float64)) ** 2).sum(axis=2)
    np.testing.assert_array_equal(_core.nearest_neighbour(known, queries), np.argmin(d, axis=1))
