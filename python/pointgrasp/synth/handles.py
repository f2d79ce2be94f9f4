"""Handle part labels for YCB meshes, from per-object geometric rules.

The rules live in ``handle_rules.json`` beside this module (project data,
reviewed by rendering each object with its labels; see ``docs/dataset.md``).
They are written in the YCB model frame exactly as the PLY file stores it
(metres, z up, scan origin), so they apply before any re-centring.

Each object has a list of *regions*; a triangle is a handle triangle when its
centroid lies in any region. A region is a conjunction of conditions:

- ``"box": {"min": [x|null, y|null, z|null], "max": [...]}`` — axis-aligned
  bounds (null = unbounded);
- ``"radial": {"centre_xy": [x, y], "min_m": r0, "max_m": r1}`` — distance
  from the vertical axis through ``centre_xy`` (either bound optional); with
  ``"dr_dz"`` and ``"z0_m"`` the lower bound is a cone,
  ``r0 + dr_dz (z - z0)``, for tapered walls;
- ``"halfspaces": [{"normal": [nx, ny, nz], "offset_m": d}, ...]`` — every
  ``normal . p >= d``.

Complexity O(T) per object (numpy over triangle centroids).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pointgrasp.synth.errors import SynthError
from pointgrasp.synth.meshes import BODY, HANDLE, Mesh

__all__ = ["RULES_PATH", "handle_mask", "handle_rules", "label_handles"]

RULES_PATH = Path(__file__).with_name("handle_rules.json")


@lru_cache(maxsize=1)
def _load_rules() -> dict[str, Any]:
    try:
        data = json.loads(RULES_PATH.read_text())
    except (OSError, ValueError) as e:
        raise SynthError(f"{RULES_PATH}: cannot read handle rules ({e})") from e
    return {k: v for k, v in data.items() if not k.startswith("_")}


def handle_rules() -> dict[str, Any]:
    """The rules by YCB object name (a copy)."""
    rules: dict[str, Any] = json.loads(json.dumps(_load_rules()))
    return rules


def _region_mask(
    points: npt.NDArray[np.float64], region: dict[str, Any], where: str
) -> npt.NDArray[np.bool_]:
    keep = np.ones(len(points), dtype=bool)
    for key, cond in region.items():
        if key == "box":
            for bound, op in (("min", np.greater_equal), ("max", np.less_equal)):
                for axis, value in enumerate(cond.get(bound, [None, None, None])):
                    if value is not None:
                        keep &= op(points[:, axis], float(value))
        elif key == "radial":
            c = np.asarray(cond["centre_xy"], dtype=np.float64)
            r = np.hypot(points[:, 0] - c[0], points[:, 1] - c[1])
            if "min_m" in cond:
                slope = float(cond.get("dr_dz", 0.0))
                keep &= r >= float(cond["min_m"]) + slope * (
                    points[:, 2] - float(cond.get("z0_m", 0.0))
                )
            if "max_m" in cond:
                keep &= r <= float(cond["max_m"])
        elif key == "halfspaces":
            for h in cond:
                n = np.asarray(h["normal"], dtype=np.float64)
                n = n / np.linalg.norm(n)
                keep &= points @ n >= float(h["offset_m"])
        elif key != "note":
            raise SynthError(f"handle rules for {where}: unknown condition {key!r}")
    return keep


def handle_mask(name: str, mesh: Mesh) -> npt.NDArray[np.bool_]:
    """Per-triangle handle mask of YCB object ``name`` in its file's frame.

    Raises :class:`SynthError` if there are no rules for ``name`` or they
    select no triangle (rules that silently stopped matching a mesh)."""
    rules = _load_rules().get(name)
    if rules is None:
        raise SynthError(f"no handle rules for {name!r} in {RULES_PATH}")
    centroids = mesh.triangle_centroids()
    mask = np.zeros(len(centroids), dtype=bool)
    for region in rules["regions"]:
        mask |= _region_mask(centroids, region, name)
    if not mask.any():
        raise SynthError(f"handle rules for {name!r} select no triangle of {mesh.name!r}")
    return mask


def label_handles(name: str, mesh: Mesh) -> Mesh:
    """``mesh`` with part labels set from the rules of ``name``."""
    return mesh.with_part_labels(np.where(handle_mask(name, mesh), HANDLE, BODY))
