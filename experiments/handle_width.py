"""Handle-mode grasp width against the true handle width: ``handle_grasp`` on each
object's true handle points (the renderer's part labels, so the segmenter's errors
are left out), for procedural handle objects and, when ``../shared/ycb`` is there,
the YCB objects with handle rules; one object per scene on the table, five yaws
and two camera elevations at 0.4 m, D435 noise.

Run: ``.venv/bin/python experiments/handle_width.py`` (about a minute), or name the
objects: ``... handle_width.py mug 035_power_drill``. Prints per object and overall
the RMSE, median and 90th percentile of the width error.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from pointgrasp.config import PipelineConfig
from pointgrasp.io import Intrinsics
from pointgrasp.pipeline import handle_grasp
from pointgrasp.synth import meshes
from pointgrasp.synth.geometry import look_at
from pointgrasp.synth.scene import load_ycb, render_frame, scene_from_objects, ycb_dir
from pointgrasp.train.data import crops_from_frame

PROCEDURAL = ("mug", "hammer", "knife", "screwdriver", "pan", "spoon")
YAWS_DEG = (0, 30, 60, 90, 135)
ELEVATIONS_DEG = (40, 60)


def ycb_handle_objects() -> list[str]:
    rules = Path(meshes.__file__).with_name("handle_rules.json")
    names = [k for k in json.loads(rules.read_text()) if not k.startswith("_")]
    try:
        folder = ycb_dir()
    except Exception:  # no ../shared/ycb: procedural objects only
        return []
    return [n for n in names if (folder / f"{n}.ply").exists()]


def errors_of(name: str) -> list[float]:
    intr = Intrinsics.d435()
    model = getattr(meshes, name)() if hasattr(meshes, name) else load_ycb(name)
    cfg = PipelineConfig()
    cfg.handle.mode = "auto"
    out = []
    for yaw_deg in YAWS_DEG:
        for elevation_deg in ELEVATIONS_DEG:
            yaw, el = math.radians(yaw_deg), math.radians(elevation_deg)
            pose = np.eye(4)
            pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
            aim = np.array([0.0, 0.0, 0.03])
            eye = aim + 0.4 * np.array([0.0, -math.cos(el), math.sin(el)])
            frame = render_frame(
                scene_from_objects([(model, pose)]),
                look_at(eye, aim),
                intrinsics=intr,
                rng=np.random.default_rng(yaw_deg + elevation_deg),
            )
            crops = crops_from_frame(
                frame.depth_m, frame.labels, frame.gt, {1: (name, "")}, intr, cfg
            )
            for crop in crops:
                if crop.labels.sum() < cfg.handle.min_handle_points:
                    continue
                grasp = handle_grasp(
                    crop.points,
                    crop.labels.astype(bool),
                    crop.plane,
                    eps_m=cfg.handle.dbscan_eps_m,
                    min_points=cfg.handle.dbscan_min_points,
                )
                if grasp is not None:
                    out.append(grasp[2] - crop.handle_width_m)
    return out


def line(label: str, errors: list[float]) -> str:
    e = np.abs(np.asarray(errors))
    if not len(e):
        return f"{label:26s} no visible handle"
    rmse = math.sqrt(float(np.mean(e**2)))
    return (
        f"{label:26s} n {len(e):3d}  RMSE {rmse * 1000:5.1f} mm  median {np.median(e) * 1000:5.1f} mm"
        f"  p90 {np.percentile(e, 90) * 1000:5.1f} mm"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("objects", nargs="*", help="procedural names or YCB folder names")
    args = parser.parse_args()
    groups = (
        {"given": args.objects}
        if args.objects
        else {"procedural": list(PROCEDURAL), "YCB": ycb_handle_objects()}
    )
    for group, names in groups.items():
        if not names:
            print(f"{group}: none (no ../shared/ycb)")
            continue
        everything: list[float] = []
        for name in names:
            errors = errors_of(name)
            everything += errors
            print(line(name, errors))
        print(line(f"ALL {group}", everything), "\n")


if __name__ == "__main__":
    main()
