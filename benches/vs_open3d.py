"""Time the geometry chain in PointGrasp and in Open3D 0.20, same frames, same process.

The chain, per frame (both libraries, same parameters):

    depth (uint16 mm, cut at 1 m) -> points -> voxel down-sample 4 mm
    -> plane RANSAC (1 cm, 1000 iterations) -> hull of the plane inliers
    -> prism crop (1-50 cm above the table, inside the hull)
    -> DBSCAN (eps 2 cm, 10 points) -> boxes per cluster

PointGrasp's chain goes from depth to voxels in one call,
``depth_to_voxels``, which gives exactly ``voxel_down_sample`` of
``depth_to_points``' cloud (tested) without materialising the cloud; its
``depth`` and ``voxel`` rows time those two functions alone, outside the
chain. Open3D's ``depth+voxel`` is the sum of its two stages.

Open3D has no polygonal-prism crop, so its hull + crop is: Qhull
(``compute_convex_hull(joggle_inputs=True)``) of the inlier cloud; the cloud
rotated into the plane's frame (``transform``); the hull vertices projected on
the plane and ordered by angle (numpy, a few dozen points); then
``SelectionPolygonVolume`` (axis Z, heights 1-50 cm) ``.crop_point_cloud``.
PointGrasp's boxes per cluster are ``plane_aligned_box`` + ``pca_box``;
Open3D's are ``get_oriented_bounding_box`` (PCA of the hull).

Frames are ``synthetic_frame.render`` (a table seen from 30 cm with three
boxes and two spheres 0.3-0.6 m away, D435 noise), seeded. Thread counts are
set for both libraries (``pointgrasp.set_num_threads``,
``open3d.utility.set_max_threads``). Each stage is timed inside full chain
runs, and the two libraries take turns run by run, so a drifting machine
(a VM's noisy neighbours) weighs on both alike and each starts from the
caches the other left (``--blocked``: back to back, warm caches); the table
shows medians over all runs and frames, in milliseconds, and the
Open3D / PointGrasp ratio.

Usage: ``python benches/vs_open3d.py [--quick] [--blocked] [--threads 1 2] [--sizes 848x480]``
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import open3d as o3d

import pointgrasp
import pointgrasp.geometry as g
import synthetic_frame as sf

VOXEL_M = 0.004
MAX_DEPTH_M = 1.0
PLANE_THRESHOLD_M = 0.01
PLANE_ITERATIONS = 1000
MIN_HEIGHT_M, MAX_HEIGHT_M = 0.01, 0.5
EPS_M, MIN_POINTS = 0.02, 10
STAGES = ("depth", "voxel", "depth+voxel", "plane", "hull", "crop", "dbscan", "boxes")

Timings = dict[str, float]


class Clock:
    """Records the time since the previous lap under a stage name."""

    def __init__(self) -> None:
        self.laps: Timings = {}
        self.start = self.last = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.laps[stage] = (now - self.last) * 1e3
        self.last = now

    def total(self) -> Timings:
        self.laps["chain"] = (self.last - self.start) * 1e3
        return self.laps


def pointgrasp_chain(frame: sf.Frame, seed: int) -> tuple[Timings, int]:
    cam = frame.camera
    clock = Clock()
    down, _ = g.depth_to_voxels(
        frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, VOXEL_M, max_depth_m=MAX_DEPTH_M
    )
    clock.lap("depth+voxel")
    plane, inliers, _ = g.segment_plane(
        down, distance_threshold=PLANE_THRESHOLD_M, max_iterations=PLANE_ITERATIONS, seed=seed
    )
    clock.lap("plane")
    polygon, _, _ = g.plane_hull(down, plane, inliers)
    clock.lap("hull")
    # np.take: a third of the time of fancy indexing on (N, 3) rows.
    objects = np.take(
        down,
        g.prism_crop(down, plane, polygon, min_height=MIN_HEIGHT_M, max_height=MAX_HEIGHT_M),
        axis=0,
    )
    clock.lap("crop")
    labels = g.dbscan(objects, EPS_M, MIN_POINTS)
    clock.lap("dbscan")
    # Both boxes of every cluster, one call each (Open3D has no batched OBB).
    g.plane_aligned_boxes(objects, labels, plane)
    g.pca_boxes(objects, labels)
    clock.lap("boxes")
    return clock.total(), int(labels.max() + 1)


def pointgrasp_unfused(frame: sf.Frame) -> tuple[Timings, int]:
    """The chain's first two stages as separate calls (the table's depth and voxel rows)."""
    cam = frame.camera
    clock = Clock()
    points, _ = g.depth_to_points(
        frame.depth, cam.fx, cam.fy, cam.cx, cam.cy, max_depth_m=MAX_DEPTH_M
    )
    clock.lap("depth")
    g.voxel_down_sample(points, VOXEL_M)
    clock.lap("voxel")
    return clock.laps, 0


def plane_frame(normal: np.ndarray) -> np.ndarray:
    """Rotation whose rows are an in-plane basis (u, v) and the normal."""
    helper = np.eye(3)[np.argmin(np.abs(normal))]
    u = np.cross(helper, normal)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u), normal])


def open3d_chain(frame: sf.Frame, intrinsic, seed: int) -> tuple[Timings, int]:
    clock = Clock()
    pcd = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(frame.depth),
        intrinsic,
        depth_scale=frame.depth_scale,
        depth_trunc=MAX_DEPTH_M,
    )
    clock.lap("depth")
    down = pcd.voxel_down_sample(VOXEL_M)
    clock.lap("voxel")
    o3d.utility.random.seed(seed)
    model, inliers = down.segment_plane(PLANE_THRESHOLD_M, 3, PLANE_ITERATIONS)
    clock.lap("plane")
    hull, _ = down.select_by_index(inliers).compute_convex_hull(joggle_inputs=True)
    clock.lap("hull")
    model = np.asarray(model) / np.linalg.norm(np.asarray(model)[:3])
    if model[3] < 0:  # normal toward the camera at the origin, so heights are positive above
        model = -model
    rot = plane_frame(model[:3])
    transform = np.eye(4)
    transform[:3, :3] = rot
    transform[:3, 3] = rot @ (model[3] * model[:3])  # p -> rot (p - p0), p0 = -d n on the plane
    in_plane = o3d.geometry.PointCloud(down).transform(transform)
    corners = (np.asarray(hull.vertices) @ rot.T + transform[:3, 3])[:, :2]
    order = np.argsort(np.arctan2(*(corners - corners.mean(axis=0)).T[::-1]))
    volume = o3d.visualization.SelectionPolygonVolume()
    volume.orthogonal_axis = "Z"
    volume.axis_min, volume.axis_max = MIN_HEIGHT_M, MAX_HEIGHT_M
    volume.bounding_polygon = o3d.utility.Vector3dVector(
        np.c_[corners[order], np.zeros(len(order))]
    )
    objects = volume.crop_point_cloud(in_plane)
    clock.lap("crop")
    labels = np.asarray(objects.cluster_dbscan(EPS_M, MIN_POINTS))
    clock.lap("dbscan")
    for k in range(labels.max() + 1):
        objects.select_by_index(np.flatnonzero(labels == k)).get_oriented_bounding_box()
    clock.lap("boxes")
    laps = clock.total()
    laps["depth+voxel"] = laps["depth"] + laps["voxel"]
    return laps, int(labels.max() + 1)


def timed_runs(
    runners: list[Callable[[], tuple[Timings, int]]], reps: int, blocked: bool
) -> list[tuple[dict[str, list[float]], int]]:
    """Laps of each runner over `reps` runs.

    By default the runners take turns run by run, so both libraries see the
    same machine (load, clock and a VM's noisy neighbours drift over seconds)
    and each run starts with the caches the other library left, as a frame
    does in a live loop that also segments, decides and talks to the glove.
    `blocked` runs each runner `reps` times in a row instead: the
    steady state of a loop doing nothing else, warm caches.
    """
    for run in runners:
        run()  # warm-up (allocator, caches, thread pools)
    out: list[dict[str, list[float]]] = [defaultdict(list) for _ in runners]
    clusters = [0] * len(runners)
    order = (
        [(k, r) for k in range(len(runners)) for r in range(reps)]
        if blocked
        else [(k, r) for r in range(reps) for k in range(len(runners))]
    )
    for k, _ in order:
        laps, clusters[k] = runners[k]()
        for stage, v in laps.items():
            out[k][stage].append(v)
    return list(zip(out, clusters))


def set_threads(n: int) -> str:
    pointgrasp.set_num_threads(n)
    if hasattr(o3d.utility, "set_max_threads"):
        o3d.utility.set_max_threads(n)
        return ""
    return " (this Open3D has no set_max_threads: it uses all cores)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 frames x 3 runs instead of 3 x 10")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--sizes", nargs="+", default=["640x480", "848x480", "1280x720"])
    parser.add_argument(
        "--blocked",
        action="store_true",
        help="run each library's repetitions back to back (warm caches) instead of in turns",
    )
    args = parser.parse_args()
    frames_per_size, reps = (2, 3) if args.quick else (3, 10)

    print(
        f"pointgrasp {pointgrasp.__version__}, open3d {o3d.__version__}, python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs ({platform.processor() or platform.machine()})"
    )
    mode = "back to back (warm)" if args.blocked else "the libraries in turns"
    print(
        f"{frames_per_size} frames x {reps} runs per size and thread count, {mode}; medians in ms\n"
    )
    header = f"{'size':>9} {'thr':>3} {'stage':>11} {'PointGrasp':>11} {'Open3D':>9} {'O3D/PG':>7}"
    print(header)
    print("-" * len(header))
    summary = []
    for size in args.sizes:
        width, height = (int(x) for x in size.split("x"))
        frames = [sf.render(width, height, seed=100 + i) for i in range(frames_per_size)]
        cam = frames[0].camera
        intrinsic = o3d.camera.PinholeCameraIntrinsic(width, height, cam.fx, cam.fy, cam.cx, cam.cy)
        for n in args.threads:
            note = set_threads(n)
            pg: dict[str, list[float]] = defaultdict(list)
            ref: dict[str, list[float]] = defaultdict(list)
            for i, frame in enumerate(frames):
                (chain, n_pg), (unfused, _), (runs, n_ref) = timed_runs(
                    [
                        lambda f=frame, s=i: pointgrasp_chain(f, s),
                        lambda f=frame: pointgrasp_unfused(f),
                        lambda f=frame, s=i, k=intrinsic: open3d_chain(f, k, s),
                    ],
                    reps,
                    args.blocked,
                )
                for k, v in (*chain.items(), *unfused.items()):
                    pg[k].extend(v)
                for k, v in runs.items():
                    ref[k].extend(v)
                if n_pg != n_ref:
                    print(f"  note: frame {i}: {n_pg} clusters (PointGrasp) vs {n_ref} (Open3D)")
            for stage in (*STAGES, "chain"):
                a, b = statistics.median(pg[stage]), statistics.median(ref[stage])
                print(
                    f"{size:>9} {n:>3} {stage:>11} {a:>11.3f} {b:>9.3f} {b / a:>7.1f}{note if stage == 'chain' else ''}"
                )
                if stage == "chain":
                    summary.append((size, n, a, b))
            print()
    print("whole chain (median ms):")
    for size, n, a, b in summary:
        print(
            f"  {size:>9}, {n} thread{'s' if n > 1 else ' '}: PointGrasp {a:7.2f}  Open3D {b:7.2f}  ({b / a:.1f}x)"
        )


if __name__ == "__main__":
    main()
