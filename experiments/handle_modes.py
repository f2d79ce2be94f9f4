"""End to end in handle mode: one handle object per scene on the table, the full
pipeline with the shipped segmenter, four yaws and two camera elevations; per object
the grasps found, their mode, their width against the true handle width, and each
grasp point's distance to the nearest true handle pixel (the renderer's labels).

Run: ``.venv/bin/python experiments/handle_modes.py [names...]`` (procedural names or
YCB folder names; default: the procedural pan and the YCB power drill and mug, about
half a minute). A row per grasp: name, yaw, elevation, mode, width and true handle
width (mm), distances of the two grasp points to the handle (mm).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from pointgrasp.config import PipelineConfig
from pointgrasp.io import Intrinsics
from pointgrasp.pipeline import Pipeline
from pointgrasp.synth import meshes
from pointgrasp.synth.geometry import look_at
from pointgrasp.synth.scene import load_ycb, render_frame, scene_from_objects

YAWS_DEG = (0, 45, 90, 135)
VIEWS = ((40, 0.4), (60, 0.35))  # elevation (deg), distance to the aim point (m)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("objects", nargs="*", default=["pan", "035_power_drill", "025_mug"])
    args = parser.parse_args()
    intr = Intrinsics.d435()
    cfg = PipelineConfig()
    cfg.handle.mode = "auto"
    pipeline = Pipeline(cfg)
    for name in args.objects:
        model = getattr(meshes, name)() if hasattr(meshes, name) else load_ycb(name)
        for yaw_deg in YAWS_DEG:
            for el_deg, dist in VIEWS:
                yaw, el = math.radians(yaw_deg), math.radians(el_deg)
                pose = np.eye(4)
                pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
                aim = np.array([0.0, 0.0, 0.03])
                eye = aim + dist * np.array([0.0, -math.cos(el), math.sin(el)])
                frame = render_frame(
                    scene_from_objects([(model, pose)]),
                    look_at(eye, aim),
                    intrinsics=intr,
                    rng=np.random.default_rng(yaw_deg + el_deg),
                )
                result = pipeline.process(
                    frame.depth_m, intr, gravity=frame.gt["gravity_cam_mps2"], depth_scale=1.0
                )
                part, instance = frame.labels % 4, frame.labels // 4
                v, u = np.nonzero((part == 1) & (instance == 1))
                z = frame.depth_m[v, u]
                ok = np.isfinite(z) & (z > 0)
                handle = np.stack(
                    [
                        (u[ok] - intr.cx) * z[ok] / intr.fx,
                        (v[ok] - intr.cy) * z[ok] / intr.fy,
                        z[ok],
                    ],
                    axis=1,
                )
                truth = [o["handle"]["width_m"] for o in frame.gt["objects"] if o.get("handle")]
                true_w = truth[0] * 1e3 if truth else float("nan")
                if not result.objects:
                    print(f"{name:24s} {yaw_deg:3d} {el_deg:2d}  no object")
                for o in result.objects:
                    d = [
                        float(np.min(np.linalg.norm(handle - p, axis=1))) * 1e3
                        if len(handle)
                        else float("nan")
                        for p in o.grasp_points
                    ]
                    print(
                        f"{name:24s} {yaw_deg:3d} {el_deg:2d}  {o.mode:6s} width {o.width * 1e3:6.1f}"
                        f" (handle {true_w:5.1f}) mm, to the handle {d[0]:6.1f} {d[1]:6.1f} mm"
                    )


if __name__ == "__main__":
    main()
