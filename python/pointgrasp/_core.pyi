# Type stubs for the private extension module `pointgrasp._core` (crate pg-py).
# Checked against the compiled module by `mypy.stubtest` in `make lint`.
#
# Array inputs: numpy masked arrays are rejected (InvalidInputError naming the
# argument; pass `x.filled(...)` or the unmasked entries); unaligned arrays are
# copied once (aligned input stays zero-copy); a conversion copy that cannot be
# allocated raises MemoryError naming the argument and the size.

from collections.abc import Sequence
from typing import Any, final

import numpy as np
import numpy.typing as npt

__version__: str
#: Most hypotheses a RANSAC fit may draw (`max_iterations`, `iterations`).
MAX_RANSAC_ITERATIONS: int
#: Most neighbours `statistical_outlier_removal` takes.
MAX_OUTLIER_NEIGHBOURS: int
__all__ = [
    "MAX_OUTLIER_NEIGHBOURS",
    "MAX_RANSAC_ITERATIONS",
    "DegenerateInputError",
    "InternalError",
    "InvalidInputError",
    "NoModelFoundError",
    "PointGraspError",
    "RenderScene",
    "__version__",
    "ball_query",
    "convex_hull_2d",
    "dbscan",
    "depth_to_points",
    "depth_to_voxels",
    "euclidean_clusters",
    "farthest_point_sampling",
    "fit_primitives",
    "get_num_threads",
    "grasp_object",
    "nearest_neighbour",
    "pca",
    "pca_box",
    "pca_boxes",
    "plane_aligned_box",
    "plane_aligned_boxes",
    "plane_coordinates",
    "plane_hull",
    "pointnet_indices",
    "points_near",
    "prism_crop",
    "recover_objects",
    "segment_plane",
    "set_num_threads",
    "statistical_outlier_removal",
    "three_nn",
    "voxel_down_sample",
]

class PointGraspError(ValueError): ...
class InvalidInputError(PointGraspError): ...
class DegenerateInputError(PointGraspError): ...
class NoModelFoundError(PointGraspError): ...
class InternalError(PointGraspError): ...

_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_U32 = npt.NDArray[np.uint32]
_I32 = npt.NDArray[np.int32]
_Vec = npt.ArrayLike | Sequence[float]

def set_num_threads(n: int) -> None: ...
def get_num_threads() -> int: ...
def depth_to_points(
    depth: npt.NDArray[np.uint16] | _F32,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    *,
    depth_scale: float = 1000.0,
    min_depth_m: float = 0.0,
    max_depth_m: float = ...,
    border_px: int = 0,
    stride: int = 1,
) -> tuple[_F32, _U32]: ...
def depth_to_voxels(
    depth: npt.NDArray[np.uint16] | _F32,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    voxel: float,
    *,
    depth_scale: float = 1000.0,
    min_depth_m: float = 0.0,
    max_depth_m: float = ...,
    border_px: int = 0,
    stride: int = 1,
    pixel_map: bool = False,
) -> tuple[_F32, _I32 | None]: ...
def voxel_down_sample(points: _F32 | _F64, voxel: float) -> tuple[_F32, _U32]: ...
def segment_plane(
    points: _F32 | _F64,
    *,
    distance_threshold: float = 0.01,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    seed: int = 0,
    prior_normal: _Vec | None = None,
    max_angle_deg: float = 20.0,
    viewpoint: _Vec | None = None,
) -> tuple[_F64, _U32, int]: ...
def plane_hull(
    points: _F32 | _F64, plane: _Vec, indices: npt.ArrayLike | None = None
) -> tuple[_F64, _F32, _U32]: ...
def convex_hull_2d(points: _F64 | _F32) -> _U32: ...
def plane_coordinates(points: _F32 | _F64, plane: _Vec) -> _F64: ...
def prism_crop(
    points: _F32 | _F64,
    plane: _Vec,
    polygon: _F64 | _F32,
    *,
    min_height: float,
    max_height: float,
    margin: float = 0.0,
    noise_sigmas: float = 0.0,
    sigma_per_m2: float = 0.0,
) -> _U32:
    """Points above `plane` in [min_height, max_height] inside `polygon` (PCL
    ExtractPolygonalPrismData). Heights are positive toward the camera centre (the
    origin) whichever sign `plane` has: a plane facing away (d < 0) is flipped first,
    as PCL does; a plane through the origin (d == 0) keeps its sign. Negative heights
    are under the plane. The noise floor applies on the band's side of the plane."""

def dbscan(points: _F32 | _F64, eps: float, min_points: int) -> _I32: ...
def euclidean_clusters(
    points: _F32 | _F64, eps: float, *, min_size: int = 1, max_size: int | None = None
) -> _I32: ...
def statistical_outlier_removal(
    points: _F32 | _F64, nb_neighbors: int, std_ratio: float
) -> _U32: ...
def pca(points: _F32 | _F64) -> tuple[_F64, _F64, _F64]: ...
def pca_box(points: _F32 | _F64) -> tuple[_F64, _F64, _F64]:
    """Box along the PCA axes of ALL points. Open3D's get_oriented_bounding_box takes
    the PCA of the 3-D hull's vertices instead: equal for an evenly sampled symmetric
    solid, up to ~1 cm apart on an ordinary camera view (a box seen on three faces)."""

def plane_aligned_box(
    points: _F32 | _F64, plane: _Vec, *, trim: float = 0.0
) -> tuple[_F64, _F64, _F64]:
    """Box standing on `plane`, its height toward the camera centre (the origin)
    whichever sign `plane` has (flipped first when d < 0, as PCL does; kept when
    d == 0)."""

def pca_boxes(points: _F32 | _F64, labels: _I32) -> tuple[_F64, _F64, _F64]: ...
def plane_aligned_boxes(
    points: _F32 | _F64, labels: _I32, plane: _Vec, *, trim: float = 0.0
) -> tuple[_F64, _F64, _F64]:
    """`plane_aligned_box` per cluster; `plane` of either sign (see there)."""

def fit_primitives(
    points: _F32 | _F64,
    plane: _Vec,
    *,
    seed: int = 0,
    iterations: int = 200,
    threshold: float = 0.002,
) -> list[dict[str, object]]: ...
def grasp_object(
    points: _F32 | _F64,
    plane: _Vec,
    *,
    max_fit_points: int | None = None,
    outlier_neighbours: int | None = None,
    outlier_std_ratio: float | None = None,
    min_kept_points: int | None = None,
    footprint_trim: float | None = None,
    min_extent_m: float | None = None,
    max_extent_m: float | None = None,
    min_height_m: float | None = None,
    noise_sigmas: float | None = None,
    sigma_per_m2: float | None = None,
    seed: int | None = None,
    iterations: int | None = None,
    threshold: float | None = None,
    min_inlier_fraction: float | None = None,
    simpler_shape_tolerance: float | None = None,
    irregular_rms_m: float | None = None,
    elongation_ratio: float | None = None,
    irregular_elongation_ratio: float | None = None,
) -> dict[str, Any]: ...
def points_near(reference: _F32 | _F64, queries: _F32 | _F64, radius: float) -> _U32: ...
def recover_objects(
    depth: npt.NDArray[np.uint16] | _F32,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    plane: _Vec,
    coarse_points: _F32 | _F64,
    coarse_pixels: npt.ArrayLike,
    labels: _I32,
    *,
    coarse_stride: int,
    radius_m: float,
    depth_scale: float = 1000.0,
    min_depth_m: float = 0.0,
    max_depth_m: float = ...,
    border_px: int = 0,
    stride: int = 1,
    min_height_m: float = 0.0,
    noise_sigmas: float = 0.0,
    sigma_per_m2: float = 0.0,
    max_height_m: float = 0.5,
    min_object_points: int = 1,
    join_surfaces: bool = False,
) -> tuple[_F32, _U32, _U32, _I32]: ...

# ---- sampling (issue 6: PointNet++ indices) ------------------------------------
_I64 = npt.NDArray[np.int64]

def farthest_point_sampling(points: _F32 | _F64, m: int, *, start_index: int = 0) -> _I64: ...
def ball_query(points: _F32 | _F64, queries: _F32 | _F64, radius_m: float, k: int) -> _I64: ...
def three_nn(known: _F32 | _F64, queries: _F32 | _F64) -> tuple[_I64, _F32]: ...
def nearest_neighbour(known: _F32 | _F64, queries: _F32 | _F64) -> _I64: ...
def pointnet_indices(
    points: _F32, levels: Sequence[tuple[int, float, int]]
) -> dict[str, _I64 | _F32]: ...

# ---- rendering (issue 3: synthetic RGB-D scenes) ---------------------------------
@final
class RenderScene:
    """Triangle meshes with their BVHs, built once; render many camera poses."""

    def __new__(cls, meshes: Sequence[tuple[_F32 | _F64, npt.ArrayLike]]) -> RenderScene: ...
    @property
    def num_meshes(self) -> int: ...
    @property
    def triangle_counts(self) -> list[int]: ...
    def render(
        self,
        world_from_mesh: _F64,
        camera_from_world: _F64,
        width: int,
        height: int,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
    ) -> tuple[_F32, _I32, _I32, _F32, _F32]: ...
    def shadow_mask(
        self,
        world_from_mesh: _F64,
        camera_from_world: _F64,
        depth_m: _F32,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        *,
        centre_cam: _Vec | None = None,
        tolerance_m: float = 0.0005,
    ) -> npt.NDArray[np.bool_]: ...
