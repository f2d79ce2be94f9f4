"""Bad input to ``pointgrasp.geometry`` raises a clear error, never a crash.

Every rejection is a :class:`pointgrasp.errors.PointGraspError` (itself a
``ValueError``) of the documented subclass whose message names the argument
(`` `voxel` ``) or the stage (``segment_plane:``) at fault. The nastiest
inputs also run in a fresh interpreter to prove that nothing aborts it.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import pointgrasp
import pointgrasp.geometry as g
from pointgrasp.errors import (
    DegenerateInputError,
    InvalidInputError,
    NoModelFoundError,
    PointGraspError,
)

POINTS = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
DEPTH = np.full((4, 5), 1000, dtype=np.uint16)
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
TABLE = [0.0, 0.0, -1.0, 1.0]


def with_nan(points: np.ndarray, value: float = np.nan) -> np.ndarray:
    out = points.copy()
    out[37, 1] = value
    return out


def depth(**kw):
    return lambda: g.depth_to_points(
        DEPTH, **{"fx": 500.0, "fy": 500.0, "cx": 2.0, "cy": 1.5, **kw}
    )


def case(call, exc, pattern, id):
    return pytest.param(call, exc, pattern, id=id)


BAD = [
    # --- wrong ndim / shape / dtype / type
    case(
        lambda: g.voxel_down_sample(POINTS.ravel(), 0.1),
        InvalidInputError,
        r"`points`.*\(N, 3\)",
        "points-1d",
    ),
    case(
        lambda: g.dbscan(POINTS[:, :2].copy(), 0.1, 3),
        InvalidInputError,
        r"`points`.*\(N, 3\)",
        "points-Nx2",
    ),
    case(
        lambda: g.pca(np.zeros((5, 3, 1), np.float32)), InvalidInputError, r"`points`", "points-3d"
    ),
    case(
        lambda: g.pca(np.zeros((5, 3), np.int32)),
        InvalidInputError,
        r"`points`.*int32",
        "points-int32",
    ),
    case(
        lambda: g.pca(np.zeros((5, 3), np.float16)),
        InvalidInputError,
        r"`points`.*float16",
        "points-float16",
    ),
    case(lambda: g.pca(POINTS.astype(">f4")), InvalidInputError, r"`points`", "points-big-endian"),
    case(
        lambda: g.pca([[0.0, 0.0, 0.0]] * 5),
        InvalidInputError,
        r"`points`.*numpy array",
        "points-list",
    ),
    case(
        lambda: g.depth_to_points(DEPTH.ravel(), 1.0, 1.0, 0.0, 0.0),
        InvalidInputError,
        r"`depth`.*\(H, W\)",
        "depth-1d",
    ),
    case(
        lambda: g.depth_to_voxels(DEPTH.ravel(), 1.0, 1.0, 0.0, 0.0, 0.01),
        InvalidInputError,
        r"`depth`.*\(H, W\)",
        "depth-voxels-1d",
    ),
    case(
        lambda: g.depth_to_voxels(DEPTH, 1.0, 1.0, 0.0, 0.0, 0.0),
        InvalidInputError,
        r"`voxel`",
        "depth-voxels-zero-voxel",
    ),
    case(
        lambda: g.depth_to_voxels(DEPTH, 1.0, 1.0, 0.0, 0.0, float("nan")),
        InvalidInputError,
        r"`voxel`",
        "depth-voxels-nan-voxel",
    ),
    case(
        lambda: g.depth_to_voxels(DEPTH, -1.0, 1.0, 0.0, 0.0, 0.01),
        InvalidInputError,
        r"`intrinsics.fx`",
        "depth-voxels-negative-fx",
    ),
    case(
        lambda: g.depth_to_voxels(DEPTH, 1.0, 1.0, 0.0, 0.0, 1e-12),
        InvalidInputError,
        r"`voxel`.*too small",
        "depth-voxels-voxel-too-small",
    ),
    case(
        lambda: g.depth_to_points(DEPTH.astype(np.float64), 1.0, 1.0, 0.0, 0.0),
        InvalidInputError,
        r"`depth`.*uint16.*float32",
        "depth-float64",
    ),
    case(
        lambda: g.depth_to_points(DEPTH.astype(np.int32), 1.0, 1.0, 0.0, 0.0),
        InvalidInputError,
        r"`depth`",
        "depth-int32",
    ),
    case(
        lambda: g.prism_crop(POINTS, TABLE, np.zeros((4, 3)), min_height=0.0, max_height=1.0),
        InvalidInputError,
        r"`polygon`.*\(H, 2\)",
        "polygon-Hx3",
    ),
    case(
        lambda: g.plane_hull(POINTS, [0.0, 0.0, 1.0]),
        InvalidInputError,
        r"`plane`.*4 numbers",
        "plane-3-numbers",
    ),
    case(lambda: g.plane_hull(POINTS, "abcd"), InvalidInputError, r"`plane`", "plane-string"),
    case(
        lambda: g.segment_plane(POINTS, prior_normal=[0.0, 1.0]),
        InvalidInputError,
        r"`prior_normal`",
        "prior-2-numbers",
    ),
    case(
        lambda: g.plane_hull(POINTS, TABLE, np.array([0.5, 1.0])),
        InvalidInputError,
        r"`indices`.*integer",
        "indices-float",
    ),
    # --- non-contiguous
    case(
        lambda: g.pca(np.asfortranarray(POINTS)),
        InvalidInputError,
        r"`points`.*C-contiguous",
        "points-fortran",
    ),
    case(
        lambda: g.segment_plane(POINTS[::2]),
        InvalidInputError,
        r"`points`.*C-contiguous",
        "points-strided",
    ),
    case(
        lambda: g.depth_to_points(np.zeros((4, 10), np.uint16)[:, ::2], 1.0, 1.0, 0.0, 0.0),
        InvalidInputError,
        r"`depth`.*C-contiguous",
        "depth-strided",
    ),
    # --- NaN / inf
    case(
        lambda: g.segment_plane(with_nan(POINTS)),
        InvalidInputError,
        r"`points`.*point 37",
        "nan-plane",
    ),
    case(
        lambda: g.voxel_down_sample(with_nan(POINTS, np.inf), 0.1),
        InvalidInputError,
        r"`points`.*point 37",
        "inf-voxel",
    ),
    case(
        lambda: g.dbscan(with_nan(POINTS, -np.inf), 0.1, 3),
        InvalidInputError,
        r"`points`",
        "inf-dbscan",
    ),
    case(
        lambda: g.statistical_outlier_removal(with_nan(POINTS), 5, 1.0),
        InvalidInputError,
        r"`points`",
        "nan-sor",
    ),
    case(lambda: g.pca_box(with_nan(POINTS)), InvalidInputError, r"`points`", "nan-pca-box"),
    case(lambda: g.plane_hull(with_nan(POINTS), TABLE), InvalidInputError, r"`points`", "nan-hull"),
    case(
        lambda: g.prism_crop(with_nan(POINTS), TABLE, SQUARE, min_height=0.0, max_height=1.0),
        InvalidInputError,
        r"`points`",
        "nan-prism",
    ),
    case(
        lambda: g.convex_hull_2d(np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 0.0]])),
        InvalidInputError,
        r"`points`.*non-finite",
        "nan-hull-2d",
    ),
    case(
        lambda: g.plane_hull(POINTS, [np.nan, 0.0, 1.0, 0.0]),
        InvalidInputError,
        r"`plane`",
        "nan-plane-vector",
    ),
    case(
        lambda: g.segment_plane(POINTS, viewpoint=[np.inf, 0.0, 0.0]),
        InvalidInputError,
        r"`viewpoint`",
        "inf-viewpoint",
    ),
    # --- empty clouds (where geometry is needed)
    case(
        lambda: g.segment_plane(np.zeros((0, 3), np.float32)),
        DegenerateInputError,
        r"segment_plane",
        "empty-plane",
    ),
    case(lambda: g.pca(np.zeros((0, 3), np.float32)), DegenerateInputError, r"pca", "empty-pca"),
    case(
        lambda: g.plane_hull(np.zeros((0, 3), np.float32), TABLE),
        DegenerateInputError,
        r"convex_hull",
        "empty-hull",
    ),
    case(
        lambda: g.plane_aligned_box(np.zeros((0, 3), np.float32), TABLE),
        DegenerateInputError,
        r"convex_hull",
        "empty-plane-box",
    ),
    case(
        lambda: g.depth_to_points(np.zeros((0, 5), np.uint16), 1.0, 1.0, 0.0, 0.0),
        InvalidInputError,
        r"size",
        "empty-depth",
    ),
    # --- all-identical points
    case(
        lambda: g.segment_plane(np.ones((50, 3), np.float32)),
        DegenerateInputError,
        r"segment_plane.*collinear",
        "same-plane",
    ),
    case(
        lambda: g.pca(np.ones((50, 3), np.float32)),
        DegenerateInputError,
        r"pca.*identical",
        "same-pca",
    ),
    case(
        lambda: g.pca_box(np.ones((50, 3), np.float32)),
        DegenerateInputError,
        r"pca.*identical",
        "same-pca-box",
    ),
    case(
        lambda: g.plane_hull(np.ones((50, 3), np.float32), TABLE),
        DegenerateInputError,
        r"convex_hull",
        "same-hull",
    ),
    case(
        lambda: g.plane_aligned_box(np.ones((50, 3), np.float32), TABLE),
        DegenerateInputError,
        r"convex_hull",
        "same-plane-box",
    ),
    case(
        lambda: g.segment_plane(
            np.c_[np.arange(50), np.zeros(50), np.zeros(50)].astype(np.float32)
        ),
        DegenerateInputError,
        r"segment_plane",
        "collinear-plane",
    ),
    # --- fewer than three points
    case(
        lambda: g.segment_plane(POINTS[:2]),
        DegenerateInputError,
        r"segment_plane.*too few.*2",
        "two-points-plane",
    ),
    case(
        lambda: g.plane_hull(POINTS[:2], TABLE), DegenerateInputError, r"too few", "two-points-hull"
    ),
    case(
        lambda: g.convex_hull_2d(np.zeros((2, 2))),
        DegenerateInputError,
        r"too few",
        "two-points-hull-2d",
    ),
    case(
        lambda: g.prism_crop(POINTS, TABLE, SQUARE[:2], min_height=0.0, max_height=1.0),
        DegenerateInputError,
        r"polygon",
        "two-vertex-polygon",
    ),
    # --- zero / negative / non-finite intrinsics and depth options
    case(depth(fx=0.0), InvalidInputError, r"`intrinsics.fx`", "fx-zero"),
    case(depth(fx=-500.0), InvalidInputError, r"`intrinsics.fx`", "fx-negative"),
    case(depth(fy=0.0), InvalidInputError, r"`intrinsics.fy`", "fy-zero"),
    case(depth(fy=-1.0), InvalidInputError, r"`intrinsics.fy`", "fy-negative"),
    case(depth(fx=np.inf), InvalidInputError, r"`intrinsics.fx`", "fx-inf"),
    case(depth(cx=np.nan), InvalidInputError, r"`intrinsics.cx`", "cx-nan"),
    case(depth(cy=np.inf), InvalidInputError, r"`intrinsics.cy`", "cy-inf"),
    case(depth(fx=1e-30, cx=1e10), InvalidInputError, r"`intrinsics`.*overflow", "fx-tiny"),
    case(depth(depth_scale=0.0), InvalidInputError, r"`depth_scale`", "depth-scale-zero"),
    case(depth(depth_scale=-1000.0), InvalidInputError, r"`depth_scale`", "depth-scale-negative"),
    case(depth(stride=0), InvalidInputError, r"`stride`", "stride-zero"),
    case(depth(min_depth_m=-0.1), InvalidInputError, r"`min_depth_m`", "min-depth-negative"),
    case(
        depth(min_depth_m=2.0, max_depth_m=1.0),
        InvalidInputError,
        r"`max_depth_m`",
        "max-below-min",
    ),
    # --- voxel / eps <= 0 and other parameters out of range
    case(
        lambda: g.voxel_down_sample(POINTS, 0.0), InvalidInputError, r"`voxel`.*> 0", "voxel-zero"
    ),
    case(
        lambda: g.voxel_down_sample(POINTS, -0.01), InvalidInputError, r"`voxel`", "voxel-negative"
    ),
    case(lambda: g.voxel_down_sample(POINTS, np.nan), InvalidInputError, r"`voxel`", "voxel-nan"),
    case(
        lambda: g.voxel_down_sample(POINTS * 1000, 1e-9),
        InvalidInputError,
        r"`voxel`.*too small",
        "voxel-too-fine",
    ),
    case(lambda: g.dbscan(POINTS, 0.0, 3), InvalidInputError, r"`eps`.*> 0", "eps-zero"),
    case(lambda: g.dbscan(POINTS, -1.0, 3), InvalidInputError, r"`eps`", "eps-negative"),
    case(lambda: g.dbscan(POINTS, np.inf, 3), InvalidInputError, r"`eps`", "eps-inf"),
    case(
        lambda: g.dbscan(POINTS * 1000, 1e-12, 3),
        InvalidInputError,
        r"`eps`.*too small",
        "eps-too-fine",
    ),
    case(
        lambda: g.euclidean_clusters(POINTS, 0.0), InvalidInputError, r"`eps`", "euclidean-eps-zero"
    ),
    case(lambda: g.dbscan(POINTS, 0.1, 0), InvalidInputError, r"`min_points`", "min-points-zero"),
    case(
        lambda: g.euclidean_clusters(POINTS, 0.1, min_size=5, max_size=2),
        InvalidInputError,
        r"`min_size`",
        "min-size-above-max",
    ),
    case(
        lambda: g.statistical_outlier_removal(POINTS, 0, 1.0),
        InvalidInputError,
        r"`nb_neighbors`",
        "k-zero",
    ),
    case(
        lambda: g.statistical_outlier_removal(POINTS, 5, -1.0),
        InvalidInputError,
        r"`std_ratio`",
        "std-ratio-negative",
    ),
    case(
        lambda: g.segment_plane(POINTS, distance_threshold=0.0),
        InvalidInputError,
        r"`distance_threshold`",
        "threshold-zero",
    ),
    case(
        lambda: g.segment_plane(POINTS, max_iterations=0),
        InvalidInputError,
        r"`max_iterations`",
        "iterations-zero",
    ),
    case(
        lambda: g.segment_plane(POINTS, confidence=0.0),
        InvalidInputError,
        r"`confidence`",
        "confidence-zero",
    ),
    case(
        lambda: g.segment_plane(POINTS, confidence=1.5),
        InvalidInputError,
        r"`confidence`",
        "confidence-above-one",
    ),
    case(
        lambda: g.segment_plane(POINTS, prior_normal=[0.0, 0.0, 0.0]),
        InvalidInputError,
        r"`prior_normal`",
        "prior-zero",
    ),
    case(
        lambda: g.segment_plane(POINTS, max_angle_deg=-1.0),
        InvalidInputError,
        r"`max_angle_deg`.*degrees.*got -1",
        "max-angle-negative",
    ),
    case(
        lambda: g.segment_plane(POINTS, prior_normal=[1.0, 1.0, 1.0], max_angle_deg=0.0),
        NoModelFoundError,
        r"segment_plane.*prior_normal",
        "no-plane-near-prior",
    ),
    case(
        lambda: g.plane_hull(POINTS, [0.0, 0.0, 0.0, 1.0]),
        InvalidInputError,
        r"`plane`.*non-zero",
        "plane-zero-normal",
    ),
    case(
        lambda: g.plane_hull(POINTS, TABLE, np.array([0, 1, 500])),
        InvalidInputError,
        r"`indices`.*500",
        "index-too-big",
    ),
    case(
        lambda: g.plane_hull(POINTS, TABLE, np.array([0, -1])),
        InvalidInputError,
        r"`indices`",
        "index-negative",
    ),
    case(
        lambda: g.prism_crop(POINTS, TABLE, SQUARE[::-1].copy(), min_height=0.0, max_height=1.0),
        InvalidInputError,
        r"`polygon`.*counter-clockwise",
        "polygon-clockwise",
    ),
    case(
        lambda: g.prism_crop(POINTS, TABLE, SQUARE, min_height=1.0, max_height=0.0),
        InvalidInputError,
        r"`min_height`",
        "heights-swapped",
    ),
    case(
        lambda: g.prism_crop(POINTS, TABLE, SQUARE, min_height=np.nan, max_height=0.0),
        InvalidInputError,
        r"`min_height",
        "height-nan",
    ),
    case(
        lambda: g.prism_crop(
            POINTS,
            TABLE,
            SQUARE,
            min_height=0.0,
            max_height=1.0,
            noise_sigmas=-1.0,
            sigma_per_m2=0.01,
        ),
        InvalidInputError,
        r"`noise_sigmas",
        "prism-negative-noise-floor",
    ),
    case(
        lambda: g.plane_aligned_box(POINTS, TABLE, trim=0.5),
        InvalidInputError,
        r"`trim`",
        "box-trim",
    ),
    case(
        lambda: g.pca_boxes(POINTS, np.zeros(99, np.int32)),
        InvalidInputError,
        r"`labels`.*100 labels",
        "boxes-label-count",
    ),
    case(
        lambda: g.pca_boxes(POINTS, np.full(100, -2, np.int32)),
        InvalidInputError,
        r"`labels`",
        "boxes-label-below-noise",
    ),
    case(
        lambda: g.pca_boxes(POINTS, np.full(100, 2**31 - 1, np.int32)),
        InvalidInputError,
        r"`labels`.*below the point count",
        "boxes-huge-label",
    ),
    case(
        lambda: g.pca_boxes(POINTS, np.zeros(100, np.int64)),
        InvalidInputError,
        r"`labels`.*int32",
        "boxes-label-dtype",
    ),
    case(
        lambda: g.pca_boxes(POINTS, np.zeros(200, np.int32)[::2]),
        InvalidInputError,
        r"`labels`.*contiguous",
        "boxes-label-strided",
    ),
    case(
        lambda: g.plane_aligned_boxes(POINTS, np.zeros(100, np.int32), [0, 0, 0, 1]),
        InvalidInputError,
        r"`plane`",
        "boxes-zero-normal",
    ),
    case(
        lambda: g.plane_aligned_boxes(POINTS, np.zeros(100, np.int32), TABLE, trim=-0.1),
        InvalidInputError,
        r"`trim`",
        "boxes-trim",
    ),
    case(
        lambda: g.plane_aligned_boxes(with_nan(POINTS), np.zeros(100, np.int32), TABLE),
        InvalidInputError,
        r"`points`",
        "boxes-nan",
    ),
    case(
        lambda: g.grasp_object(with_nan(POINTS), TABLE),
        InvalidInputError,
        r"`points`",
        "grasp-nan",
    ),
    case(
        lambda: g.grasp_object(POINTS[:2].copy(), TABLE),
        DegenerateInputError,
        r"grasp_object",
        "grasp-two-points",
    ),
    case(
        lambda: g.grasp_object(POINTS, [0.0, 0.0, 0.0, 1.0]),
        InvalidInputError,
        r"`plane`",
        "grasp-plane",
    ),
    case(
        lambda: g.grasp_object(POINTS, TABLE, irregular_rms_m=np.nan),
        InvalidInputError,
        r"`irregular_rms_m`",
        "grasp-option-nan",
    ),
    case(lambda: pointgrasp.set_num_threads(0), InvalidInputError, r"`n`", "threads-zero"),
]


@pytest.mark.parametrize(("call", "exc", "pattern"), BAD)
def test_bad_input_raises_a_named_pointgrasp_error(call, exc, pattern):
    with pytest.raises(exc, match=pattern) as info:
        call()
    assert isinstance(info.value, PointGraspError)
    assert isinstance(info.value, ValueError)


def test_error_hierarchy():
    for cls in (InvalidInputError, DegenerateInputError, NoModelFoundError):
        assert issubclass(cls, PointGraspError)
    assert issubclass(PointGraspError, ValueError)


@pytest.mark.parametrize(
    "call",
    [
        pytest.param(lambda: g.voxel_down_sample(np.zeros((0, 3), np.float32), 0.1), id="voxel"),
        pytest.param(lambda: g.dbscan(np.zeros((0, 3), np.float32), 0.1, 3), id="dbscan"),
        pytest.param(
            lambda: g.euclidean_clusters(np.zeros((0, 3), np.float32), 0.1), id="euclidean"
        ),
        pytest.param(
            lambda: g.statistical_outlier_removal(np.zeros((0, 3), np.float32), 5, 1.0), id="sor"
        ),
        pytest.param(
            lambda: g.prism_crop(
                np.zeros((0, 3), np.float32), TABLE, SQUARE, min_height=0.0, max_height=1.0
            ),
            id="prism",
        ),
        pytest.param(
            lambda: g.depth_to_points(np.zeros((4, 5), np.uint16), 1.0, 1.0, 0.0, 0.0),
            id="depth-no-data",
        ),
    ],
)
def test_empty_input_to_per_point_stages_gives_empty_output(call):
    # Stages that map points to points have a well-defined empty answer.
    out = call()
    for a in out if isinstance(out, tuple) else (out,):
        assert isinstance(a, np.ndarray) and a.shape[0] == 0


def test_float64_input_is_accepted_and_converted():
    np.testing.assert_array_equal(
        g.dbscan(POINTS.astype(np.float64), 0.5, 3), g.dbscan(POINTS, 0.5, 3)
    )


# --- binding gaps found by these tests, now fixed (regressions) ----------------------


@pytest.mark.parametrize("make", [np.asfortranarray, lambda d: d.T], ids=["fortran", "transposed"])
def test_fortran_ordered_depth_is_rejected(make):
    with pytest.raises(InvalidInputError, match=r"`depth`"):
        g.depth_to_points(
            make(np.arange(20, dtype=np.uint16).reshape(4, 5) + 1), 1.0, 1.0, 0.0, 0.0
        )


@pytest.mark.parametrize(
    "call",
    [
        pytest.param(depth(stride=-1), id="stride"),
        pytest.param(depth(border_px=-1), id="border_px"),
        pytest.param(lambda: g.dbscan(POINTS, 0.1, -1), id="min_points"),
        pytest.param(lambda: g.statistical_outlier_removal(POINTS, -1, 1.0), id="nb_neighbors"),
        pytest.param(lambda: g.segment_plane(POINTS, max_iterations=-1), id="max_iterations"),
        pytest.param(lambda: g.segment_plane(POINTS, seed=-1), id="seed"),
        pytest.param(lambda: pointgrasp.set_num_threads(-1), id="threads"),
        pytest.param(lambda: g.grasp_object(POINTS, TABLE, iterations=-1), id="grasp-iterations"),
        pytest.param(
            lambda: g.recover_objects(
                DEPTH,
                500.0,
                500.0,
                2.0,
                1.5,
                TABLE,
                POINTS,
                np.zeros(100, np.uint32),
                np.zeros(100, np.int32),
                coarse_stride=-3,
                radius_m=0.01,
            ),
            id="recover-stride",
        ),
    ],
)
def test_negative_counts_raise_a_pointgrasp_error(call):
    with pytest.raises(PointGraspError):
        call()


# --- found by fuzzing every binding (regressions) ------------------------------------

_TRI = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], np.float32)
_POSE = np.eye(4)[None].copy()
_POSE[0, 2, 3] = 1.0
_DEPTH4 = np.full((4, 4), 1000, np.uint16)


def _scene():
    return pointgrasp._core.RenderScene([(_TRI, np.array([[0, 1, 2]]))])


def _recover(label: int):
    return lambda: g.recover_objects(
        _DEPTH4, 4.0, 4.0, 2.0, 2.0, [0.0, -1.0, 0.0, 0.3],
        np.array([[0.0, 0.0, 1.0]], np.float32), np.array([5], np.uint32),
        np.array([label], np.int32), coarse_stride=1, radius_m=0.01,
    )  # fmt: skip


FUZZED = [
    # Python ints beyond 64 bits: pyo3 raised an unnamed OverflowError.
    case(lambda: g.segment_plane(POINTS, seed=2**64), InvalidInputError, r"`seed`", "seed-2^64"),
    case(lambda: g.segment_plane(POINTS, seed=10**400), InvalidInputError, r"`seed`.*128 bits", "seed-huge"),
    case(lambda: g.dbscan(POINTS, 0.1, -(2**70)), InvalidInputError, r"`min_points`", "min-points-neg-huge"),
    case(depth(stride=2**70), InvalidInputError, r"`stride`", "stride-2^70"),
    # ...and beyond a double, as a float argument.
    case(lambda: g.voxel_down_sample(POINTS, 10**400), InvalidInputError, r"`voxel`.*inf", "voxel-1e400"),
    case(lambda: g.dbscan(POINTS, -(10**400), 3), InvalidInputError, r"`eps`", "eps-neg-1e400"),
    case(lambda: pointgrasp.set_num_threads(2**63), InvalidInputError, r"`n`", "threads-2^63"),
    case(lambda: pointgrasp._core.farthest_point_sampling(POINTS, -1), InvalidInputError, r"`m`", "fps-m-neg"),
    case(
        lambda: pointgrasp._core.farthest_point_sampling(POINTS, 2, start_index=-1),
        InvalidInputError, r"`start_index`", "fps-start-neg",
    ),
    case(lambda: pointgrasp._core.ball_query(POINTS, POINTS, 0.1, -1), InvalidInputError, r"`k`", "ball-k-neg"),
    # Sizes that allocated gigabytes up front, and aborted when that failed.
    case(lambda: pointgrasp._core.ball_query(POINTS, POINTS[:1], 0.1, 2**32), InvalidInputError, r"`k`", "ball-k-2^32"),
    case(
        lambda: pointgrasp._core.pointnet_indices(np.zeros((1, 4, 3), np.float32), [(1, 0.1, 10**12)]),
        InvalidInputError, r"`levels\[0\]\.k`", "pointnet-k-huge",
    ),
    case(
        lambda: _scene().render(_POSE, np.eye(4), 65536, 65536, 5e4, 5e4, 3.2e4, 3.2e4),
        InvalidInputError, r"`intrinsics`.*limit", "render-65536^2",
    ),
    case(lambda: _scene().render(_POSE, np.eye(4), -1, 48, 50.0, 50.0, 32.0, 24.0), InvalidInputError, r"`width`", "render-width-neg"),
    case(_recover(2**31 - 2), InvalidInputError, r"`labels`", "recover-label-2^31-2"),
    case(_recover(2**31 - 1), InvalidInputError, r"`labels`", "recover-label-i32-max"),
    case(
        lambda: pointgrasp._core.pointnet_indices(np.zeros((8, 64, 3), np.float32), [(64, 0.1, 65536)] * 16),
        InvalidInputError, r"`levels`.*exceed", "pointnet-batch-huge",
    ),
    case(
        lambda: pointgrasp._core.pointnet_indices(np.zeros((1, 64, 3), np.float32), [(8, 0.1, 4)] * 5000),
        InvalidInputError, r"`levels`", "pointnet-5000-levels",
    ),
    case(lambda: g.statistical_outlier_removal(POINTS, 2**31 - 1, 1.0), InvalidInputError, r"`nb_neighbors`", "sor-k-huge"),
    case(lambda: pointgrasp.set_num_threads(1024), InvalidInputError, r"`n`.*per core", "threads-1024"),
    # Typed extraction raised TypeError instead of the checked message.
    case(
        lambda: pointgrasp._core.pointnet_indices(np.zeros((1, 4, 3)), [(2, 0.1, 4)]),
        InvalidInputError, r"`points`.*float32", "pointnet-float64",
    ),
    case(
        lambda: pointgrasp._core.pointnet_indices(np.zeros((1, 4, 3), np.float32), [(2, 0.1)]),
        InvalidInputError, r"`levels`", "pointnet-level-short",
    ),
    case(
        lambda: _scene().shadow_mask(_POSE, np.eye(4), np.ones((48, 64)), 50.0, 50.0, 32.0, 24.0),
        InvalidInputError, r"`depth_m`.*float32", "shadow-float64",
    ),
    # Unbounded work: a budget of 2^63 hypotheses on degenerate points.
    case(
        lambda: g.segment_plane(np.zeros((4, 3), np.float32), max_iterations=2**63 - 1),
        InvalidInputError, r"`max_iterations`", "plane-iterations-2^63",
    ),
    case(lambda: g.grasp_object(POINTS, TABLE, iterations=10**9), InvalidInputError, r"`iterations`", "grasp-iterations-1e9"),
    case(
        lambda: pointgrasp._core.fit_primitives(POINTS, TABLE, iterations=10**9),
        InvalidInputError, r"`iterations`", "fit-iterations-1e9",
    ),
    # A finite focal length, a huge principal point: an infinite point.
    case(
        lambda: g.depth_to_points(np.full((1, 1), 65535, np.uint16), 0.8, 0.8, 0.5, 1e38),
        InvalidInputError, r"`depth`.*non-finite", "depth-cy-huge",
    ),
]  # fmt: skip


@pytest.mark.parametrize(("call", "exc", "pattern"), FUZZED)
def test_fuzzed_inputs_raise_a_named_pointgrasp_error(call, exc, pattern):
    with pytest.raises(exc, match=pattern) as info:
        call()
    assert isinstance(info.value, PointGraspError)


def test_pointnet_levels_may_be_lists():
    pts = np.random.default_rng(1).normal(size=(1, 8, 3)).astype(np.float32)
    as_tuples = pointgrasp._core.pointnet_indices(pts, [(2, 0.5, 4)])
    as_lists = pointgrasp._core.pointnet_indices(pts, [[2, 0.5, 4]])
    assert as_tuples.keys() == as_lists.keys()
    for key in as_tuples:
        np.testing.assert_array_equal(as_tuples[key], as_lists[key])


@pytest.mark.parametrize("huge", [2**63, 2**128, 10**400])
def test_a_huge_max_size_means_no_upper_bound(huge):
    # Found by fuzzing: max_size past 64 bits raised pyo3's unnamed OverflowError.
    labels = g.euclidean_clusters(POINTS, 0.1, max_size=huge)
    np.testing.assert_array_equal(labels, g.euclidean_clusters(POINTS, 0.1, max_size=None))


# --- no crash, even on the nastiest input -------------------------------------------

NASTY = textwrap.dedent(
    """
    import numpy as np
    import pointgrasp.geometry as g
    from pointgrasp import _core
    from pointgrasp.errors import InternalError, PointGraspError

    huge = np.array([[3e38, -3e38, 1e38], [-3e38, 3e38, 0], [1, 2, 3], [3e38, 3e38, 3e38], [0, 0, 1e-45]], np.float32)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    calls = [
        lambda: g.segment_plane(huge),
        lambda: g.pca_box(huge),
        lambda: g.plane_aligned_box(huge, [0, 0, 1, 0]),
        lambda: g.plane_hull(huge, [0, 0, 1, 0]),
        lambda: g.voxel_down_sample(huge, 1e30),
        lambda: g.dbscan(huge, 1e38, 2),
        lambda: g.dbscan(huge, 2.0**-1074, 2),
        lambda: g.statistical_outlier_removal(huge, 2**40, 1.0),
        lambda: g.prism_crop(huge, [0, 0, 1, 0], square, min_height=-1e300, max_height=1e300),
        lambda: g.convex_hull_2d(np.array([[1e308, 0], [-1e308, 0], [0, 1e308], [0, -1e308]])),
        lambda: g.depth_to_points(np.full((3, 3), 3e38, np.float32), 1e-3, 1e-3, 1e30, -1e30),
        lambda: g.depth_to_voxels(np.full((3, 3), 3e38, np.float32), 1e-3, 1e-3, 1e30, -1e30, 1.0),
        lambda: g.depth_to_voxels(np.full((3, 3), np.inf, np.float32), 1.0, 1.0, 0.0, 0.0, 1e-300),
        lambda: g.depth_to_points(np.full((2, 3), 65535, np.uint16), 1.0, 1.0, 0.0, 0.0, depth_scale=1e-300),
        lambda: g.plane_hull(huge, [0, 0, 1, 0], np.array([2**40])),
        lambda: g.euclidean_clusters(np.zeros((1000, 3), np.float32), 1.0, min_size=0, max_size=2**63),
        lambda: g.segment_plane(np.zeros((3, 3), np.float32), max_iterations=10**6, confidence=1.0),
        # Found by fuzzing: each aborted on a failed multi-gigabyte allocation.
        lambda: _core.ball_query(huge[:3], huge[:1], 1.0, 10**9),
        lambda: _core.pointnet_indices(np.zeros((1, 4, 3), np.float32), [(1, 0.1, 10**12)]),
        lambda: _core.RenderScene([(huge[:3], np.array([[0, 1, 2]]))]).render(
            np.eye(4)[None], np.eye(4), 20000, 20000, 1.6e4, 1.6e4, 1e4, 1e4
        ),
        lambda: g.recover_objects(
            np.full((4, 4), 1000, np.uint16), 4.0, 4.0, 2.0, 2.0, [0, -1, 0, 0.3],
            huge[:1], np.array([5], np.uint32), np.array([2**31 - 2], np.int32),
            coarse_stride=1, radius_m=0.01,
        ),
    ]
    for i, call in enumerate(calls):
        try:
            call()
            print(i, "ok")
        except InternalError as e:
            print(i, "INTERNAL", e)
        except PointGraspError as e:
            print(i, type(e).__name__)
    print("survived")
    """
)


def test_nastiest_inputs_do_not_abort_the_interpreter():
    run = subprocess.run([sys.executable, "-c", NASTY], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[-1] == "survived", run.stdout + run.stderr
    assert len(lines) == 22
    assert not [line for line in lines if "INTERNAL" in line], run.stdout


# --- review 21: allocation failure, dtypes, masks, alignment, argument names ------

# The end of every memory-limited script below: each of its `calls` either
# returns or raises MemoryError, a line each, and the interpreter survives.
TRY_CALLS = textwrap.dedent(
    """
    for name, call in calls.items():
        try:
            call()
            print(name, "returned")
        except MemoryError as e:
            print(name, "MemoryError", e)
    print("survived")
    """
)


def _memory_error_lines(script: str, names: list[str]) -> list[str]:
    """Run `script` + TRY_CALLS in a fresh interpreter; assert it survived and
    each call raised MemoryError; return the calls' lines."""
    run = subprocess.run(
        [sys.executable, "-c", script + TRY_CALLS], capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr[-2000:]
    lines = run.stdout.splitlines()
    assert lines[-1] == "survived", run.stdout
    for name, line in zip(names, lines):
        assert line.startswith(f"{name} MemoryError"), line
    return lines[: len(names)]


HUGE_CONVERSIONS = textwrap.dedent(
    """
    import resource
    import numpy as np
    resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
    from pointgrasp import _core
    # Zero-stride views: ~no memory themselves, gigabytes once converted.
    pts = np.broadcast_to(np.array([[0.1, 0.2, 0.3]]), (2**28, 3))
    idx = np.broadcast_to(np.array([1], np.int64), (2**30,))
    poly = np.broadcast_to(np.array([[0.1, 0.2]]), (2**28, 2))
    tri = np.broadcast_to(np.array([[0, 1, 2]], np.int64), (2**28, 3))
    small = np.eye(3, dtype=np.float32)
    calls = {
        "points": lambda: _core.pca(pts),
        "indices": lambda: _core.plane_hull(small, [0, 0, 1, 0], idx),
        "polygon": lambda: _core.prism_crop(small, [0, 0, 1, 0], poly, min_height=0, max_height=1),
        "triangles": lambda: _core.RenderScene([(small, tri)]),
    }
    """
)


def test_a_conversion_that_cannot_be_allocated_raises_memory_error():
    # It aborted the interpreter (SIGABRT, "memory allocation of 3221225472 bytes
    # failed"): the float64 -> float32 copy was reserved infallibly.
    names = ["points", "indices", "polygon", "triangles"]
    for name, line in zip(names, _memory_error_lines(HUGE_CONVERSIONS, names)):
        assert f"`{name}`" in line and "bytes" in line, line


HUGE_FRAME = textwrap.dedent(
    """
    import resource
    import numpy as np
    from pointgrasp import _core
    # A 12000 x 12000 frame: 288 MB of depth, 2.3 GB of points and pixel
    # indices, 1.3 GB of voxel tables; the limit leaves 1 GB above what the
    # process holds once the frame exists.
    h, w = 12000, 12000
    depth = np.full((h, w), 700, np.uint16)
    with open("/proc/self/status") as status:
        held = next(int(l.split()[1]) for l in status if l.startswith("VmSize:")) << 10
    resource.setrlimit(resource.RLIMIT_AS, (held + (1 << 30), resource.RLIM_INFINITY))
    intr = (500.0, 500.0, w / 2, h / 2)
    calls = {
        "depth_to_points": lambda: _core.depth_to_points(depth, *intr),
        "depth_to_voxels": lambda: _core.depth_to_voxels(depth, *intr, 0.004, pixel_map=True),
    }
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="caps memory by RLIMIT_AS")
def test_a_frame_too_large_for_memory_raises_memory_error():
    # The core's cloud and voxel tables were reserved infallibly: an abort.
    for line in _memory_error_lines(HUGE_FRAME, ["depth_to_points", "depth_to_voxels"]):
        assert "cannot allocate" in line and "bytes" in line, line


def _mesh():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    return v, np.array([[0, 1, 2], [1, 3, 2]])


@pytest.mark.parametrize(
    "triangles",
    [
        np.array([[0.9, 1.9, 2.9], [1.2, 3.7, 2.5]]),
        np.array([[0.0, 1.0, 2.0]]),
        np.array([["0", "1", "2"]]),
        np.array([[True, False, True]]),
        np.array([[0, 1, 2]], dtype=object),
    ],
    ids=["float", "integral-float", "str", "bool", "object"],
)
def test_render_scene_rejects_non_integer_triangles(triangles):
    # They were cast with astype("int64"): 1.9 became vertex 1, "2" vertex 2.
    v, _ = _mesh()
    with pytest.raises(InvalidInputError, match=r"`triangles`.*integer"):
        pointgrasp._core.RenderScene([(v, triangles)])


@pytest.mark.parametrize("dtype", ["<i1", "<u2", ">u4", ">i8", "<u8", "<i4", "<u4", "<i8"])
def test_render_scene_takes_any_integer_triangles(dtype):
    v, t = _mesh()
    cam = np.eye(4)
    cam[2, 3] = 1.0
    want = pointgrasp._core.RenderScene([(v, t)]).render(np.eye(4)[None], cam, 16, 16, 16, 16, 8, 8)
    got = pointgrasp._core.RenderScene([(v, t.astype(dtype))]).render(
        np.eye(4)[None], cam, 16, 16, 16, 16, 8, 8
    )
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("value", [2**32, 2**63 + 5], ids=["2^32", "above-int64"])
def test_render_scene_range_checks_uint64_triangles(value):
    # uint64 past int64's range must not wrap to a small index.
    v, _ = _mesh()
    with pytest.raises(InvalidInputError, match=r"`triangles`.*out of range"):
        pointgrasp._core.RenderScene([(v, np.array([[0, 1, value]], np.uint64))])


def _masked(a: np.ndarray) -> np.ma.MaskedArray:
    m = np.ma.masked_array(a, mask=np.zeros(a.shape, bool))
    m[(0,) * a.ndim] = np.ma.masked
    return m


_M_DEPTH = np.full((6, 8), 800, np.uint16)
_M_LABELS = np.zeros(100, np.int32)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: g.pca(_masked(POINTS)), "points"),
        (lambda: g.pca(_masked(POINTS.astype(np.float64))), "points"),
        (lambda: g.depth_to_points(_masked(_M_DEPTH), 5, 5, 4, 3), "depth"),
        (lambda: g.depth_to_voxels(_masked(_M_DEPTH), 5, 5, 4, 3, 0.01), "depth"),
        (lambda: g.plane_hull(POINTS, TABLE, _masked(np.arange(10, dtype=np.uint32))), "indices"),
        (lambda: g.pca_boxes(POINTS, _masked(_M_LABELS)), "labels"),
        (lambda: g.prism_crop(POINTS, TABLE, _masked(SQUARE), min_height=0, max_height=1), "polygon"),
        (lambda: g.plane_coordinates(POINTS, _masked(np.array(TABLE))), "plane"),
        (lambda: pointgrasp._core.RenderScene([(_masked(_mesh()[0]), _mesh()[1])]), "vertices"),
        (lambda: pointgrasp._core.RenderScene([(_mesh()[0], _masked(_mesh()[1]))]), "triangles"),
    ],
    ids=["points", "points-f64", "depth", "depth-voxels", "indices", "labels", "polygon", "plane",
         "vertices", "triangles"],
)  # fmt: skip
def test_masked_arrays_are_rejected_by_name(call, name):
    # The mask was ignored: pca averaged the masked rows, depth_to_points
    # back-projected the masked pixels.
    with pytest.raises(InvalidInputError, match=rf"`{name}`.*masked.*filled"):
        call()


def _unaligned(a: np.ndarray) -> np.ndarray:
    buf = np.zeros(a.nbytes + 1, np.uint8)
    u = np.frombuffer(buf.data, dtype=a.dtype, count=a.size, offset=1).reshape(a.shape)
    u[...] = a
    assert u.flags.c_contiguous and not u.flags.aligned
    return u


def test_unaligned_arrays_are_copied_not_rejected():
    # They were rejected with "must be C-contiguous (use np.ascontiguousarray)",
    # which returns the same unaligned array.
    depth = np.full((4, 6), 1000, np.uint16)
    np.testing.assert_array_equal(
        g.depth_to_points(_unaligned(depth), 5, 5, 3, 2)[0], g.depth_to_points(depth, 5, 5, 3, 2)[0]
    )
    fdepth = np.full((4, 6), 0.8, np.float32)
    np.testing.assert_array_equal(
        g.depth_to_voxels(_unaligned(fdepth), 5, 5, 3, 2, 0.01)[0],
        g.depth_to_voxels(fdepth, 5, 5, 3, 2, 0.01)[0],
    )
    for a, b in zip(g.pca(_unaligned(POINTS)), g.pca(POINTS)):
        np.testing.assert_array_equal(a, b)
    labels = (np.arange(100) % 3).astype(np.int32)
    for a, b in zip(g.pca_boxes(POINTS, _unaligned(labels)), g.pca_boxes(POINTS, labels)):
        np.testing.assert_array_equal(a, b)
    idx = np.arange(0, 100, 3, dtype=np.uint32)
    for a, b in zip(g.plane_hull(POINTS, TABLE, _unaligned(idx)), g.plane_hull(POINTS, TABLE, idx)):
        np.testing.assert_array_equal(a, b)
    batch = POINTS[:96].reshape(2, 48, 3).copy()
    got = pointgrasp._core.pointnet_indices(_unaligned(batch), [(8, 0.5, 4)])
    want = pointgrasp._core.pointnet_indices(batch, [(8, 0.5, 4)])
    for key in want:
        np.testing.assert_array_equal(got[key], want[key])


def test_a_non_contiguous_array_message_says_contiguous_and_aligned():
    depth = np.asfortranarray(np.full((4, 6), 1000, np.uint16))
    with pytest.raises(InvalidInputError, match=r"`depth`.*C-contiguous"):
        g.depth_to_points(depth, 5, 5, 3, 2)


@pytest.mark.parametrize(
    ("call", "pattern"),
    [
        (lambda: g.segment_plane(POINTS, prior_normal=[0, 0, 1], max_angle_deg=-5),
         r"`max_angle_deg`.*got -5"),
        (lambda: g.segment_plane(POINTS, max_angle_deg=np.nan), r"`max_angle_deg`"),
        (lambda: g.ball_query(POINTS, POINTS, 0.0, 4), r"`radius_m`.*got 0"),
        (lambda: g.ball_query(POINTS, POINTS, np.inf, 4), r"`radius_m`"),
        (lambda: pointgrasp._core.pointnet_indices(POINTS[:96].reshape(2, 48, 3).copy(), [(8, 0.1, 4), (4, np.nan, 4)]),
         r"`levels\[1\]\.radius`.*NaN"),
        (lambda: pointgrasp._core.pointnet_indices(POINTS[:96].reshape(2, 48, 3).copy(), [(8, 0.1, 0)]),
         r"`levels\[0\]\.k`"),
        (lambda: pointgrasp._core.pointnet_indices(POINTS[:96].reshape(2, 48, 3).copy(), [(8, 0.1, 70000)]),
         r"`levels\[0\]\.k`.*65536"),
        (lambda: pointgrasp._core.pointnet_indices(POINTS[:96].reshape(2, 48, 3).copy(), [(0, 0.1, 4)]),
         r"`levels\[0\]\.m`"),
        (lambda: g.pca(np.array([[1e39, 0, 0], [0, 1, 0], [0, 0, 1.0]])),
         r"`points`.*point 0.*1e39.*overflows float32"),
        (lambda: g.voxel_down_sample(np.array([[0, 0, 0], [0, -3.5e38, 1.0]]), 0.1),
         r"`points`.*point 1 coordinate 1.*overflows float32"),
    ],
    ids=["max-angle-deg", "max-angle-deg-nan", "radius-m", "radius-m-inf", "levels-radius",
         "levels-k", "levels-k-huge", "levels-m", "f64-overflow", "f64-overflow-negative"],
)  # fmt: skip
def test_messages_name_the_callers_argument(call, pattern):
    with pytest.raises(InvalidInputError, match=pattern):
        call()


def test_float64_infinities_are_still_reported_as_non_finite():
    with pytest.raises(InvalidInputError, match=r"`points`.*non-finite"):
        g.pca(np.array([[np.inf, 0, 0], [0, 1, 0], [0, 0, 1.0]]))
