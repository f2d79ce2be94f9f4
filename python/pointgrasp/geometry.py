"""The geometry core, as typed Python functions over numpy arrays.

Each function is implemented in Rust (``pointgrasp._core``, crate ``pg-core``):
inputs are checked, borrowed without copying when they are C-contiguous
float32, processed with the GIL released, and returned as new numpy arrays.
Points are ``(N, 3)`` float32 in the camera frame (metres, x right, y down,
z forward); float64 input is accepted and converted. Unaligned arrays are copied
once; numpy masked arrays are rejected (``InvalidInputError``: pass
``x.filled(...)`` or the unmasked entries, the mask is not applied for you).

Planes may come with either sign: ``prism_crop``, ``plane_aligned_box(es)``,
``fit_primitives``, ``grasp_object`` and ``recover_objects`` measure heights toward
the camera centre (the origin), flipping a plane that faces away, as PCL's
ExtractPolygonalPrismData does. ``pca_box`` is the PCA box of all
points, not Open3D's OBB (PCA of the 3-D hull's vertices); see its docstring.

See each function's docstring (``help(pointgrasp.geometry.segment_plane)``)
for its semantics and reference.
"""

from pointgrasp._core import (
    ball_query,
    convex_hull_2d,
    dbscan,
    depth_to_points,
    depth_to_voxels,
    euclidean_clusters,
    farthest_point_sampling,
    fit_primitives,
    get_num_threads,
    grasp_object,
    nearest_neighbour,
    pca,
    pca_box,
    pca_boxes,
    plane_aligned_box,
    plane_aligned_boxes,
    plane_coordinates,
    plane_hull,
    points_near,
    prism_crop,
    recover_objects,
    segment_plane,
    set_num_threads,
    statistical_outlier_removal,
    three_nn,
    voxel_down_sample,
)

__all__ = [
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
    "points_near",
    "prism_crop",
    "recover_objects",
    "segment_plane",
    "set_num_threads",
    "statistical_outlier_removal",
    "three_nn",
    "voxel_down_sample",
]
