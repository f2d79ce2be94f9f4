"""Per-frame detection results and their JSONL form.

One :class:`FrameResult` per processed frame; one JSON line per frame in
``pointgrasp detect`` output. The schema is documented in
``docs/results.md``; :meth:`FrameResult.to_json` is the only place that
writes it, so the two cannot drift. Everything is in the camera frame
(metres; x right, y down, z forward), the plane normal faces the camera.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["FrameResult", "ObjectResult", "OrientedBox", "RejectedCluster"]

Vec3 = npt.NDArray[np.float64]


def _r(x: float, nd: int = 6) -> float:
    """Round for stable, compact JSON (1 µm is far below sensor noise)."""
    v = round(float(x), nd)
    return 0.0 if v == 0 else v  # no "-0.0"


def _vec(v: npt.ArrayLike, nd: int = 6) -> list[float]:
    return [_r(x, nd) for x in np.asarray(v, dtype=np.float64).ravel()]


@dataclass
class OrientedBox:
    """Box with ``rotation`` columns as its axes and full side ``extent``."""

    center: Vec3
    extent: Vec3
    rotation: npt.NDArray[np.float64]

    def to_json(self) -> dict[str, Any]:
        return {
            "center": _vec(self.center),
            "extent": _vec(self.extent),
            "rotation": [_vec(row) for row in np.asarray(self.rotation)],
        }


@dataclass
class ObjectResult:
    """One object on the table and where to grasp it."""

    id: int
    mode: str  # "simple" | "handle"
    shape: str  # "sphere" | "cylinder" | "box" | "irregular"
    centroid: Vec3
    grasp_points: npt.NDArray[np.float64]  # (2, 3)
    width: float
    axis: Vec3  # unit, parallel to the table, from grasp point 0 to 1
    box: OrientedBox
    n_points: int
    confidence: float
    truncated: bool
    handle_centroid: Vec3 | None = None
    handle_points: int | None = None
    #: Flat pixel indices of the object's points (not serialised; overlays, labels).
    pixels: npt.NDArray[np.uint32] | None = field(default=None, repr=False)
    #: Per point of ``pixels``, the segmenter's part label (0 body, 1 handle), when a
    #: segmenter ran (not serialised; ``detect --masks``).
    part_labels: npt.NDArray[np.uint8] | None = field(default=None, repr=False)

    @property
    def grasp_center(self) -> Vec3:
        return np.asarray(self.grasp_points, dtype=np.float64).mean(axis=0)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": int(self.id),
            "mode": self.mode,
            "shape": self.shape,
            "centroid": _vec(self.centroid),
            "grasp_points": [_vec(p) for p in np.asarray(self.grasp_points)],
            "width": _r(self.width),
            "axis": _vec(self.axis),
            "box": self.box.to_json(),
            "n_points": int(self.n_points),
            "confidence": _r(self.confidence, 4),
            "truncated": bool(self.truncated),
        }
        if self.mode == "handle":
            out["handle_centroid"] = (
                _vec(self.handle_centroid) if self.handle_centroid is not None else None
            )
            out["handle_points"] = int(self.handle_points or 0)
        return out


@dataclass
class RejectedCluster:
    """A cluster above the table that reached the shape stage but is not reported as an
    object, and why (fragments below ``cluster.min_object_points`` are dropped before
    that stage and not listed)."""

    #: "degenerate" (no footprint area), "too_small" (footprint thinner than
    #: ``cluster.min_object_extent_m``), "too_large" (longer than
    #: ``cluster.max_object_extent_m``, or ``cluster.max_truncated_extent_m`` when
    #: cut by the image border) or "too_flat" (no taller than the depth noise).
    reason: str
    centroid: Vec3
    n_points: int
    #: Cut by the image border or the minimum depth (a tall object seen from close
    #: by may show only its front face: "too_small" with ``truncated``).
    truncated: bool

    def to_json(self) -> dict[str, Any]:
        return {
            "reason": self.reason,
            "centroid": _vec(self.centroid),
            "n_points": int(self.n_points),
            "truncated": bool(self.truncated),
        }


@dataclass
class FrameResult:
    """Everything PointGrasp found in one frame."""

    frame: str
    plane: npt.NDArray[np.float64] | None
    objects: list[ObjectResult]
    timings_ms: dict[str, float]
    timestamp_s: float | None = None
    rejected: list[RejectedCluster] = field(default_factory=list)

    def to_json(self, *, timings: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {
            "frame": self.frame,
            "plane": _vec(self.plane, 7) if self.plane is not None else None,
            "objects": [o.to_json() for o in self.objects],
            "rejected": [r.to_json() for r in self.rejected],
        }
        # Timings differ run to run; deterministic output (tests) leaves them out.
        out["timings_ms"] = {k: _r(v, 3) for k, v in self.timings_ms.items()} if timings else {}
        return out

    def to_jsonl(self, *, timings: bool = True) -> str:
        return json.dumps(self.to_json(timings=timings), separators=(",", ":"), allow_nan=False)

    @staticmethod
    def from_json(data: dict[str, Any]) -> FrameResult:
        objs = []
        for o in data["objects"]:
            b = o["box"]
            objs.append(
                ObjectResult(
                    id=o["id"],
                    mode=o["mode"],
                    shape=o["shape"],
                    centroid=np.array(o["centroid"]),
                    grasp_points=np.array(o["grasp_points"]),
                    width=o["width"],
                    axis=np.array(o["axis"]),
                    box=OrientedBox(
                        np.array(b["center"]), np.array(b["extent"]), np.array(b["rotation"])
                    ),
                    n_points=o["n_points"],
                    confidence=o["confidence"],
                    truncated=o["truncated"],
                    handle_centroid=np.array(o["handle_centroid"])
                    if o.get("handle_centroid")
                    else None,
                    handle_points=o.get("handle_points"),
                )
            )
        plane = np.array(data["plane"]) if data["plane"] is not None else None
        rejected = [
            RejectedCluster(r["reason"], np.array(r["centroid"]), r["n_points"], r["truncated"])
            for r in data.get("rejected", [])
        ]
        return FrameResult(
            data["frame"], plane, objs, dict(data.get("timings_ms", {})), rejected=rejected
        )
