"""Ray-cast rendering: PointGrasp's renderer against Open3D's RaycastingScene.

Both cast the same 848x480 pixel rays (one per pixel, through the integer
pixel coordinates) at the same scene — five YCB meshes (~16k triangles
each) on a table with a floor — on one thread, in the same process, and
the script prints the median times and their ratio. Targets (issue 3):
PointGrasp < 150 ms per frame on one core and at most 3x Open3D.

PointGrasp builds its BVHs once (``RenderScene``) and renders depth, mesh and
triangle ids, normals and barycentrics; Open3D's ``cast_rays`` returns the
same set (t_hit, geometry/primitive ids, normals, uvs). The stereo-shadow
pass and a full ``synth.render_frame`` (shadow, noise, colour, labels, ground
truth) are timed too, for context.

Run: ``.venv/bin/python benches/render_vs_open3d.py [--repeats 15] [--threads 1]``
(needs the YCB meshes: ``$POINTGRASP_YCB_DIR`` or ``<repo>/../shared/ycb``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import open3d as o3d

import pointgrasp
from pointgrasp import synth
from pointgrasp.io import Intrinsics

OBJECTS = ["004_sugar_box", "025_mug", "035_power_drill", "048_hammer", "013_apple"]


def median_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall-clock and process-CPU milliseconds per call. On a busy
    machine the CPU time (all threads of this process) is the steadier of the
    two; with one worker thread both measure the same work."""
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    scene = synth.generate_scene(rng, objects=OBJECTS, clutter=False)
    if len(scene.objects) != len(OBJECTS):
        print(f"only {len(scene.objects)} objects fitted on the table", file=sys.stderr)
        return 1
    intr = Intrinsics.d435(848, 480)
    centre = np.mean([o.footprint.centre_m for o in scene.objects], axis=0)
    wfc = synth.look_at(centre + np.array([0.0, -0.35, 0.4]), centre)
    cfw = np.linalg.inv(wfc)
    poses = np.ascontiguousarray(scene.world_from_mesh)
    rs = scene.render_scene
    pointgrasp.set_num_threads(args.threads)

    def ours() -> object:
        return rs.render(poses, cfw, intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)

    depth = ours()[0]

    def shadow() -> object:
        return rs.shadow_mask(poses, cfw, depth, intr.fx, intr.fy, intr.cx, intr.cy)

    def frame() -> object:
        return synth.render_frame(scene, wfc, intrinsics=intr, rng=np.random.default_rng(1))

    # Open3D: the same meshes in world coordinates, the same rays.
    o3d_scene = o3d.t.geometry.RaycastingScene()
    for mesh, pose in zip(scene.meshes, scene.world_from_mesh):
        v = mesh.vertices_m.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
        o3d_scene.add_triangles(
            o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(mesh.triangles)
        )
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    dirs = (
        np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], axis=-1)
        @ wfc[:3, :3].T
    )
    rays = o3d.core.Tensor(
        np.concatenate([np.broadcast_to(wfc[:3, 3], dirs.shape), dirs], axis=-1).astype(np.float32)
    )

    def theirs() -> object:
        return o3d_scene.cast_rays(rays, nthreads=args.threads)

    t_hit = theirs()["t_hit"].numpy()
    both = (depth > 0) & np.isfinite(t_hit)
    agree = float(np.abs(depth[both] - t_hit[both]).max())

    (ours_ms, ours_cpu), (theirs_ms, theirs_cpu) = (
        median_ms(ours, args.repeats),
        median_ms(theirs, args.repeats),
    )
    shadow_ms, shadow_cpu = median_ms(shadow, args.repeats)
    frame_ms, frame_cpu = median_ms(frame, max(3, args.repeats // 3))
    tri = sum(m.triangle_count for m in scene.meshes)
    print(
        f"scene: {len(scene.objects)} YCB objects + table + floor, {tri} triangles, {intr.width}x{intr.height}, {args.threads} thread(s)"
    )
    print(
        f"objects cover {np.isin(ours()[1], range(len(scene.objects))).mean():.1%} of the image; depth agreement max |diff| {agree * 1e3:.4f} mm"
    )
    print("                                   median wall    median CPU")
    print(
        f"pointgrasp RenderScene.render      {ours_ms:8.1f} ms   {ours_cpu:8.1f} ms   (target < 150 ms)"
    )
    print(f"open3d RaycastingScene.cast_rays   {theirs_ms:8.1f} ms   {theirs_cpu:8.1f} ms")
    print(
        f"ratio pointgrasp / open3d          {ours_ms / theirs_ms:8.2f}      {ours_cpu / theirs_cpu:8.2f}      (target <= 3)"
    )
    print(f"pointgrasp shadow_mask             {shadow_ms:8.1f} ms   {shadow_cpu:8.1f} ms")
    print(f"synth.render_frame (everything)    {frame_ms:8.1f} ms   {frame_cpu:8.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
