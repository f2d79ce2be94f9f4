"""Hand-made detections for the intent and live-loop tests: what the pipeline would
report for an upright cylinder, exactly, without a scene or a camera."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pointgrasp.results import ObjectResult, OrientedBox


def cylinder_detection(centre: Sequence[float], width_m: float) -> ObjectResult:
    """A cylinder of diameter ``width_m`` whose grasp centre is ``centre`` (camera
    frame), gripped along camera x."""
    c = np.asarray(centre, dtype=np.float64)
    half = np.array([width_m / 2, 0.0, 0.0])
    return ObjectResult(
        id=0,
        mode="simple",
        shape="cylinder",
        centroid=c.copy(),
        grasp_points=np.stack([c - half, c + half]),
        width=width_m,
        axis=np.array([1.0, 0.0, 0.0]),
        box=OrientedBox(c.copy(), np.array([width_m, width_m, 0.08]), np.eye(3)),
        n_points=500,
        confidence=0.9,
        truncated=False,
    )
