"""Overlay images for people to look at: each object's outline, its grasp
points and the grasp width, drawn on the colour image (or on a depth colour
map when there is no colour). Pillow only; about 2 ms per 848x480 frame.
"""

from __future__ import annotations

import os

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from pointgrasp.io import Intrinsics
from pointgrasp.results import FrameResult

__all__ = ["depth_colormap", "draw_overlay", "project"]

_PALETTE = [
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
]


def project(points: npt.ArrayLike, intr: Intrinsics) -> npt.NDArray[np.float64]:
    """Camera-frame points (N, 3) → pixel coordinates (N, 2)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    z = np.where(p[:, 2] > 1e-6, p[:, 2], 1e-6)
    return np.stack([p[:, 0] / z * intr.fx + intr.cx, p[:, 1] / z * intr.fy + intr.cy], axis=1)


def depth_colormap(
    depth: npt.NDArray[np.generic], depth_scale: float = 1000.0
) -> npt.NDArray[np.uint8]:
    """A near-red / far-blue colour map of a depth image; no data is black."""
    d = depth.astype(np.float64) / (depth_scale if depth.dtype == np.uint16 else 1.0)
    valid = d > 0
    out = np.zeros((*d.shape, 3), dtype=np.uint8)
    if valid.any():
        lo, hi = np.percentile(d[valid], [2, 98])
        t = np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)
        out[..., 0] = (255 * (1 - t)).astype(np.uint8)
        out[..., 1] = (255 * (1 - np.abs(2 * t - 1))).astype(np.uint8)
        out[..., 2] = (255 * t).astype(np.uint8)
        out[~valid] = 0
    return out


def _hull(pts: npt.NDArray[np.float64]) -> list[tuple[float, float]]:
    from pointgrasp.geometry import convex_hull_2d

    try:
        idx = convex_hull_2d(np.ascontiguousarray(pts))
    except ValueError:
        return []
    return [(float(pts[i, 0]), float(pts[i, 1])) for i in idx]


def draw_overlay(
    result: FrameResult,
    intr: Intrinsics,
    *,
    color: npt.NDArray[np.uint8] | None = None,
    depth: npt.NDArray[np.generic] | None = None,
    depth_scale: float = 1000.0,
    target_id: int | None = None,
) -> Image.Image:
    """Draw ``result`` over the colour image (or a depth colour map)."""
    if color is not None:
        base = Image.fromarray(np.asarray(color, dtype=np.uint8))
    elif depth is not None:
        base = Image.fromarray(depth_colormap(depth, depth_scale))
    else:
        base = Image.new("RGB", (intr.width, intr.height), (40, 40, 40))
    img = base.convert("RGB")
    draw = ImageDraw.Draw(img)
    for obj in result.objects:
        col = _PALETTE[obj.id % len(_PALETTE)]
        if obj.pixels is not None and len(obj.pixels) >= 3:
            uv = np.stack([obj.pixels % intr.width, obj.pixels // intr.width], axis=1).astype(
                np.float64
            )
            outline = _hull(uv)
            if len(outline) >= 3:
                draw.line([*outline, outline[0]], fill=col, width=3 if obj.id == target_id else 2)
        gp = project(obj.grasp_points, intr)
        (u0, v0), (u1, v1) = gp
        draw.line([(u0, v0), (u1, v1)], fill=(255, 255, 255), width=2)
        for u, v in gp:
            draw.ellipse([u - 5, v - 5, u + 5, v + 5], fill=(255, 0, 0), outline=(255, 255, 255))
        label = f"#{obj.id} {obj.shape} {obj.width * 100:.1f} cm" + (
            " (cut)" if obj.truncated else ""
        )
        cu, cv = project(obj.centroid, intr)[0]
        draw.text(
            (cu + 8, cv - 18), label, fill=(255, 255, 255), stroke_width=2, stroke_fill=(0, 0, 0)
        )
    return img


def save_overlay(img: Image.Image, path: str | os.PathLike[str]) -> None:
    img.save(path, format="PNG")
