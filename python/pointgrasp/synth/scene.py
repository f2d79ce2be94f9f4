"""Scene composition, wrist-camera trajectories, rendering and ground truth.

World frame: metres, z up, the table top is the plane z = 0 with the table
centred on the origin; the user sits on the -y side and reaches towards +y.

- :func:`load_ycb` / :func:`object_catalogue`: YCB meshes from
  ``$POINTGRASP_YCB_DIR`` (default ``<repo>/../shared/ycb``) with handle part
  labels from ``handle_rules.json`` and their stable resting poses
  (:func:`~pointgrasp.synth.geometry.settle`), plus the procedural objects.
- :func:`generate_scene`: a table (with a floor below it) and 1-5 objects in
  stable, non-overlapping poses (separating-axis test on the footprint hulls
  with a margin), random yaw, optional clutter (a wall along the far edge, a
  raised tray: a second support surface).
- :func:`approach_sequence` / :func:`passby_sequence`: wrist-camera
  trajectories. An approach starts about 0.6 m from a target, closes to a
  hover at about 0.25 m that lasts at least 4.5 s (hand tremor, no net
  motion), then closes to 0.15 m; the pass-by sweeps sideways across the
  table at constant speed without stopping. Camera poses follow the paper's
  wrist camera: 0.2-0.6 m from the target, 20-70 deg above the table, small
  roll. Timestamps are 30 fps unless a frame count is given.
- :func:`render_truth` / :func:`render_frame`: ray-cast the scene
  (``pointgrasp._core.RenderScene``, BVHs built once per scene), shade colour
  (per-vertex albedo, Lambert), apply the D435 model
  (:mod:`pointgrasp.synth.sensor`) and compute the frame's ground truth.

Cost per 848x480 frame: one ray cast (~0.1 s on one core), one stereo-shadow
cast, and O(W H) numpy for noise, shading and labels.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from pointgrasp._core import RenderScene
from pointgrasp.geometry import convex_hull_2d
from pointgrasp.io import Intrinsics
from pointgrasp.synth import meshes as pm
from pointgrasp.synth.errors import SynthError
from pointgrasp.synth.geometry import (
    Footprint,
    HandleGeometry,
    footprint,
    handle_geometry,
    look_at,
    rotation_about,
    settle,
    support_margin,
    tilt_stiffness,
    transform,
)
from pointgrasp.synth.handles import label_handles
from pointgrasp.synth.sensor import D435Config, apply_depth_model, color_noise

__all__ = [
    "BACKGROUND_INSTANCE",
    "CameraSequence",
    "PlacedObject",
    "RenderedFrame",
    "Scene",
    "Truth",
    "approach_sequence",
    "frame_groundtruth",
    "generate_scene",
    "label_value",
    "load_ycb",
    "object_catalogue",
    "passby_sequence",
    "render_frame",
    "render_truth",
    "scene_from_objects",
    "ycb_dir",
]

F64 = npt.NDArray[np.float64]
#: Instance id of the table, floor and clutter (and of pixels that see nothing).
BACKGROUND_INSTANCE = 0
#: Gravity, m/s^2.
G_MPS2 = 9.81
TABLE_SIZE_M = (1.2, 0.8, 0.04)
FLOOR_Z_M = -0.72
_OBJECT_REGION_M = (0.28, 0.22)  # half-sizes (x, y) of where objects may stand
_PLACEMENT_MARGIN_M = 0.015
_LYING_PROBABILITY = 0.4
_PLACEMENT_TRIES = 200  # random positions tried per object before it is skipped
#: A side pose must raise the centre of mass by this much under a 5 deg tilt
#: (round YCB objects measure < 0.3 mm, a Duplo brick on its side ~1.1 mm).
_MIN_TILT_RISE_M = 0.0008
#: ... and must not hold the centre of mass much higher than the scan pose
#: ("lying on a side", not balancing a toy airplane on its tail).
_MAX_SIDE_HEIGHT_RATIO = 1.1


def label_value(instance_id: int, part: int) -> int:
    """The ``labels/*.png`` value of a pixel: ``instance_id * 4 + part``."""
    return instance_id * 4 + part


# --------------------------------------------------------------------------- catalogue


def ycb_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """The YCB mesh folder: ``path``, else ``$POINTGRASP_YCB_DIR``, else
    ``<repo>/../shared/ycb`` (the repository holding this package)."""
    if path is not None:
        return Path(path)
    env = os.environ.get("POINTGRASP_YCB_DIR")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[3]
    return repo.parent / "shared" / "ycb"


@lru_cache(maxsize=8)
def _ycb_index(folder: str) -> dict[str, dict[str, Any]]:
    path = Path(folder) / "objects.json"
    if not path.is_file():
        raise SynthError(
            f"YCB folder {folder} has no objects.json (set POINTGRASP_YCB_DIR to the folder with the YCB meshes)"
        )
    try:
        entries = json.loads(path.read_text())
        return {e["name"]: e for e in entries}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SynthError(f"{path}: not a valid YCB objects.json ({e})") from e


def _rest_poses(mesh: pm.Mesh, *, lying: bool) -> tuple[F64, tuple[F64, ...]]:
    """The settled model pose and, with ``lying``, distinct stable poses on
    the body's sides."""
    v = mesh.vertices_m.astype(np.float64)
    com = mesh.volume_centroid()
    base = settle(v, com, [0.0, 0.0, -1.0], max_tilt_deg=10.0)
    base_rot = base[0] if base is not None else np.eye(3)
    if not lying:
        return base_rot, ()
    base_down = base_rot.T @ [0.0, 0.0, -1.0]
    base_height = float((v @ base_down).max() - com @ base_down)
    found: list[F64] = []
    # Eight horizontal starting directions 45 deg apart: with a 25 deg search
    # cone they reach every side of an upright prism whatever its yaw.
    for k in range(8):
        down = [math.cos(k * math.pi / 4), math.sin(k * math.pi / 4), 0.0]
        s = settle(v, com, down, max_tilt_deg=25.0)
        if s is None:
            continue
        rot = s[0]
        down_model = rot.T @ [0.0, 0.0, -1.0]
        rested = v @ rot.T
        # Reject neutral or marginal rests (a ball, a can rolling on its side).
        if (
            support_margin(rested, rot @ com) < 0.004
            or tilt_stiffness(v, com, down_model) < _MIN_TILT_RISE_M
        ):
            continue
        if float((v @ down_model).max() - com @ down_model) > _MAX_SIDE_HEIGHT_RATIO * base_height:
            continue
        known = [base_rot, *found]
        if all(
            np.degrees(np.arccos(np.clip((r.T @ [0.0, 0.0, -1.0]) @ down_model, -1, 1))) > 20.0
            for r in known
        ):
            found.append(rot)
    return base_rot, tuple(found)


@lru_cache(maxsize=64)
def _load_ycb_cached(folder: str, name: str) -> pm.ObjectModel:
    index = _ycb_index(folder)
    if name not in index:
        raise SynthError(f"unknown YCB object {name!r}; known: {', '.join(sorted(index))}")
    entry = index[name]
    path = Path(folder) / entry.get("file", f"{name}.ply")
    mesh = pm.read_ply(path, name=name)
    category = entry.get("category", "simple")
    if category == "handle":
        mesh = label_handles(name, mesh)
    base, lying = _rest_poses(mesh, lying=category == "simple")
    return pm.ObjectModel(name, "ycb", category, mesh, {"file": path.name}, None, (base, *lying))


def load_ycb(name: str, folder: str | os.PathLike[str] | None = None) -> pm.ObjectModel:
    """A YCB object (mesh in its file's frame, handle labels applied). Its
    ``lying_poses`` hold the settled scan pose first, then stable side poses.

    Raises :class:`SynthError` for a missing folder, file or name, or an
    implausibly sized mesh."""
    root = ycb_dir(folder)
    if not root.is_dir():
        raise SynthError(f"YCB folder not found: {root} (set POINTGRASP_YCB_DIR)")
    return _load_ycb_cached(str(root.resolve()), name)


def object_catalogue(
    kind: str | Sequence[str], folder: str | os.PathLike[str] | None = None
) -> list[str]:
    """Object names for ``kind``: ``"ycb"``, ``"procedural"``, ``"all"``, or
    an explicit list of names (YCB or procedural), validated."""
    procedural = list(pm.PROCEDURAL_SIMPLE + pm.PROCEDURAL_HANDLE)
    if isinstance(kind, str):
        if kind == "procedural":
            return procedural
        if kind in ("ycb", "all"):
            root = ycb_dir(folder)
            if not root.is_dir():
                raise SynthError(
                    f"YCB folder not found: {root} (set POINTGRASP_YCB_DIR, or use --objects procedural)"
                )
            ycb = sorted(_ycb_index(str(root.resolve())))
            return ycb if kind == "ycb" else ycb + procedural
        raise SynthError(
            f"unknown object set {kind!r}: expected 'ycb', 'procedural', 'all' or a list of names"
        )
    names = list(kind)
    if not names:
        raise SynthError("no object names given")
    unknown = [n for n in names if n not in procedural]
    if unknown:
        root = ycb_dir(folder)
        known_ycb = set(_ycb_index(str(root.resolve()))) if root.is_dir() else set()
        bad = [n for n in unknown if n not in known_ycb]
        if bad:
            hint = "" if root.is_dir() else f" (YCB folder {root} not found)"
            raise SynthError(
                f"unknown object name(s) {bad}{hint}; procedural: {', '.join(procedural)}"
            )
    return names


def _make_object(
    name: str, rng: np.random.Generator, folder: str | os.PathLike[str] | None
) -> pm.ObjectModel:
    if name in pm.PROCEDURAL_SIMPLE or name in pm.PROCEDURAL_HANDLE:
        return pm.make_procedural(name, rng)
    return load_ycb(name, folder)


# --------------------------------------------------------------------------- scene


@dataclass(frozen=True, eq=False)
class PlacedObject:
    """An object in the scene. ``world_from_object`` maps the model's own
    frame (the PLY file's frame for YCB, the procedural model frame) to the
    world; ``footprint`` and ``handle`` are in the world frame."""

    instance_id: int
    model: pm.ObjectModel
    world_from_object: F64
    rest_pose: str
    footprint: Footprint
    handle: HandleGeometry | None

    @property
    def name(self) -> str:
        return self.model.name

    def aim_point_m(self) -> F64:
        """Where a camera looks when reaching for this object: the footprint
        centre at half the object's height."""
        return np.asarray(
            self.footprint.centre_m + np.array([0.0, 0.0, self.footprint.height_m / 2.0])
        )


@dataclass(frozen=True, eq=False)
class BackgroundPart:
    """Table, floor or clutter: instance 0 in the labels."""

    name: str
    mesh: pm.Mesh
    world_from_mesh: F64
    size_m: tuple[float, float, float]


class _SceneTables(NamedTuple):
    tri_offset: npt.NDArray[np.int64]  # (M,) first global triangle of each mesh
    triangle_colors: npt.NDArray[np.float32]  # (T, 3, 3) colours of each triangle's vertices
    part_labels: npt.NDArray[np.uint8]  # (T,)
    instance: npt.NDArray[np.int32]  # (M,) instance id of each mesh


@dataclass(eq=False)
class Scene:
    """Objects on a table; the ray-casting BVHs are built on first render."""

    objects: list[PlacedObject]
    background: list[BackgroundPart]
    info: dict[str, Any] = field(default_factory=dict)
    _render_scene: RenderScene | None = field(default=None, repr=False)
    _tables: _SceneTables | None = field(default=None, repr=False)

    @property
    def meshes(self) -> list[pm.Mesh]:
        """Scene order of the renderer: objects first, then background."""
        return [o.model.mesh for o in self.objects] + [b.mesh for b in self.background]

    @property
    def world_from_mesh(self) -> F64:
        return np.stack(
            [o.world_from_object for o in self.objects]
            + [b.world_from_mesh for b in self.background]
        )

    @property
    def render_scene(self) -> RenderScene:
        if self._render_scene is None:
            self._render_scene = RenderScene([(m.vertices_m, m.triangles) for m in self.meshes])
        return self._render_scene

    @property
    def tables(self) -> _SceneTables:
        """Concatenated per-triangle data of every mesh, for vectorised
        look-ups from the renderer's (mesh_id, triangle_id)."""
        if self._tables is None:
            ms = self.meshes
            tri_offset = np.cumsum([0] + [m.triangle_count for m in ms])
            colors = np.concatenate([m.vertex_colors[m.triangles] for m in ms])
            parts = np.concatenate([m.part_labels for m in ms])
            instance = np.array(
                [o.instance_id for o in self.objects]
                + [BACKGROUND_INSTANCE] * len(self.background),
                dtype=np.int32,
            )
            self._tables = _SceneTables(tri_offset[:-1].astype(np.int64), colors, parts, instance)
        return self._tables

    def object(self, instance_id: int) -> PlacedObject:
        for o in self.objects:
            if o.instance_id == instance_id:
                return o
        raise SynthError(f"no object with instance id {instance_id}")


def _table_parts(
    rng: np.random.Generator, clutter: bool, taken: list[npt.NDArray[np.float64]]
) -> tuple[list[BackgroundPart], list[dict[str, Any]]]:
    sx, sy, sz = TABLE_SIZE_M
    wood = (0.62, 0.47, 0.32) if rng.random() < 0.6 else (0.55, 0.55, 0.56)
    parts = [
        BackgroundPart(
            "table",
            pm.box_mesh("table", (sx, sy, sz), center_m=(0, 0, -sz / 2), color=wood),
            np.eye(4),
            (sx, sy, sz),
        ),
        BackgroundPart(
            "floor",
            pm.box_mesh(
                "floor",
                (6.0, 6.0, 0.02),
                center_m=(0, 0, FLOOR_Z_M - 0.01),
                color=(0.35, 0.33, 0.3),
            ),
            np.eye(4),
            (6.0, 6.0, 0.02),
        ),
    ]
    info: list[dict[str, Any]] = []
    if clutter:
        wall_size = (sx + 0.4, 0.03, 1.2)
        wall = pm.box_mesh(
            "wall",
            wall_size,
            center_m=(0, sy / 2 + 0.02, FLOOR_Z_M + wall_size[2] / 2),
            color=(0.85, 0.84, 0.8),
        )
        parts.append(BackgroundPart("wall", wall, np.eye(4), wall_size))
        info.append({"name": "wall", "plane_world": [0.0, -1.0, 0.0, round(sy / 2 + 0.005, 6)]})
        # A tray or a stack of books: a second horizontal surface on the table.
        tray_size = (
            float(rng.uniform(0.18, 0.3)),
            float(rng.uniform(0.12, 0.2)),
            float(rng.uniform(0.03, 0.08)),
        )
        for _ in range(50):
            x = float(rng.uniform(-sx / 2 + 0.2, sx / 2 - 0.2))
            y = float(rng.uniform(-0.05, sy / 2 - tray_size[1] / 2 - 0.03))
            poly = _rect((x, y), tray_size[:2], 0.0)
            if not any(_overlap(poly, t, _PLACEMENT_MARGIN_M) for t in taken):
                tray = pm.box_mesh(
                    "tray", tray_size, center_m=(x, y, tray_size[2] / 2), color=(0.25, 0.35, 0.5)
                )
                parts.append(BackgroundPart("tray", tray, np.eye(4), tray_size))
                info.append(
                    {
                        "name": "tray",
                        "plane_world": [0.0, 0.0, 1.0, -round(tray_size[2], 6)],
                        "centre_m": [round(c, 6) for c in (x, y, tray_size[2])],
                        "size_m": [round(c, 6) for c in tray_size],
                    }
                )
                taken.append(poly)
                break
    return parts, info


def _rect(centre: Sequence[float], size: Sequence[float], yaw: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = size[0] / 2, size[1] / 2
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return np.asarray(corners @ np.array([[c, s], [-s, c]]) + np.asarray(centre))


def _overlap(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], margin: float) -> bool:
    """Separating-axis test of two convex polygons grown by ``margin``."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for e in edges:
            n = np.array([-e[1], e[0]])
            norm = np.linalg.norm(n)
            if norm < 1e-12:
                continue
            n /= norm
            pa, pb = a @ n, b @ n
            if pa.max() + margin < pb.min() or pb.max() + margin < pa.min():
                return False
    return True


def _place(
    model: pm.ObjectModel, rest: F64, yaw: float, xy: Sequence[float]
) -> tuple[F64, npt.NDArray[np.float64]]:
    """``world_from_object`` resting ``model`` with rotation ``rest``, yawed,
    its footprint hull's bounding-box centre at ``xy``; and the hull polygon."""
    v = model.mesh.vertices_m.astype(np.float64) @ rest.T
    r = rotation_about([0, 0, 1], yaw) @ rest
    vw = model.mesh.vertices_m.astype(np.float64) @ r.T
    lo, hi = vw.min(axis=0), vw.max(axis=0)
    t = np.array([xy[0] - (lo[0] + hi[0]) / 2, xy[1] - (lo[1] + hi[1]) / 2, -v[:, 2].min()])
    pts = np.ascontiguousarray(vw[:, :2] + t[:2])
    return transform(r, t), pts[convex_hull_2d(pts)]


def _ground_truth(
    model: pm.ObjectModel, world_from_object: F64
) -> tuple[Footprint, HandleGeometry | None]:
    v = (
        model.mesh.vertices_m.astype(np.float64) @ world_from_object[:3, :3].T
        + world_from_object[:3, 3]
    )
    x_axis = world_from_object[:3, 0]
    if model.analytic is not None:
        a = model.analytic
        r = world_from_object[:3, :3]
        axes = np.array(
            [
                r @ [a.axes_xy[0][0], a.axes_xy[0][1], 0.0],
                r @ [a.axes_xy[1][0], a.axes_xy[1][1], 0.0],
            ]
        )
        centre = world_from_object[:3, 3].copy()
        centre[2] = 0.0
        w = np.array(a.widths_m)
        fp = Footprint(centre, axes, w, w.copy(), a.height_m, exact=True, symmetric=a.symmetric)
    else:
        fp = footprint(v, model.mesh.triangles, reference_axis=x_axis)
    handle = None
    part = model.mesh.part(pm.HANDLE)
    if part is not None:
        handle = handle_geometry(v, part.triangles, reference_axis=fp.axes[0])
    return fp, handle


def scene_from_objects(
    placements: Sequence[tuple[pm.ObjectModel, F64]],
    *,
    clutter: bool = False,
    rng: np.random.Generator | None = None,
) -> Scene:
    """A scene from explicit ``(model, world_from_object)`` placements on the
    table (for tests and analytic checks: nothing is checked for overlap)."""
    rng = rng if rng is not None else np.random.default_rng(0)
    objects = []
    for k, (model, pose) in enumerate(placements, start=1):
        pose = np.asarray(pose, dtype=np.float64)
        fp, handle = _ground_truth(model, pose)
        objects.append(PlacedObject(k, model, pose, "given", fp, handle))
    background, info = _table_parts(rng, clutter, [])
    return Scene(
        objects,
        background,
        {
            "clutter": info,
            "requested_objects": [m.name for m, _ in placements],
            "skipped_objects": [],
        },
    )


def generate_scene(
    rng: np.random.Generator,
    *,
    objects: str | Sequence[str] = "all",
    n_objects: int | None = None,
    clutter: bool | None = None,
    ycb_folder: str | os.PathLike[str] | None = None,
) -> Scene:
    """A random table scene: ``n_objects`` (default 1-5, uniform) drawn from
    ``objects`` (a set name or explicit names; an explicit list is used in
    order, one object each, when ``n_objects`` is None, and repeated from
    its start when ``n_objects`` is larger than the list), in stable,
    non-overlapping resting poses with random yaw; clutter with probability
    0.3 unless ``clutter`` is given.

    An object that finds no free spot on the table in
    ``_PLACEMENT_TRIES`` random positions is left out: the scene then has
    fewer objects than asked, and ``scene.info["skipped_objects"]`` (written
    to ``groundtruth.json``) lists each one as ``{"name", "reason"}``;
    ``scene.info["requested_objects"]`` lists all that were asked for.

    Raises :class:`SynthError` for unknown names, impossible counts, or when
    not even one object fits on the table."""
    explicit = not isinstance(objects, str)
    names = object_catalogue(objects, ycb_folder)
    if n_objects is None:
        n_objects = len(names) if explicit else int(rng.integers(1, 6))
    if not 1 <= n_objects <= 8:
        raise SynthError(f"n_objects must be 1..8, got {n_objects}")
    chosen = (
        # Repeated in order, as a set smaller than n_objects is drawn with
        # replacement: n_objects is how many objects the caller asked for.
        [names[i % len(names)] for i in range(n_objects)]
        if explicit
        else [
            names[int(i)]
            for i in rng.choice(len(names), size=n_objects, replace=len(names) < n_objects)
        ]
    )
    if clutter is None:
        clutter = bool(rng.random() < 0.3)
    taken: list[npt.NDArray[np.float64]] = []
    background, clutter_info = _table_parts(rng, clutter, taken)
    placed: list[PlacedObject] = []
    # Objects that do not fit are skipped and recorded rather than raised:
    # a dense scene (--num-objects 8) is often one object short, and failing
    # the whole dataset run for it would make dense datasets impossible to
    # generate, while retrying with other draws would break "scene k depends
    # only on (seed, k)". The record (groundtruth.json, the CLI's warning)
    # keeps the shortfall from being silent.
    skipped: list[dict[str, str]] = []
    for name in chosen:
        model = _make_object(name, rng, ycb_folder)
        poses = model.lying_poses or (np.eye(3),)
        k = 0
        if len(poses) > 1 and rng.random() < _LYING_PROBABILITY:
            k = int(rng.integers(1, len(poses)))
        rest = poses[k]
        ever_inside = False
        for _ in range(_PLACEMENT_TRIES):
            yaw = float(rng.uniform(-math.pi, math.pi))
            xy = (
                float(rng.uniform(-_OBJECT_REGION_M[0], _OBJECT_REGION_M[0])),
                float(rng.uniform(-_OBJECT_REGION_M[1], _OBJECT_REGION_M[1])),
            )
            pose, hull = _place(model, rest, yaw, xy)
            inside = (np.abs(hull[:, 0]) < TABLE_SIZE_M[0] / 2 - 0.03).all() and (
                np.abs(hull[:, 1]) < TABLE_SIZE_M[1] / 2 - 0.03
            ).all()
            ever_inside = ever_inside or bool(inside)
            if inside and not any(_overlap(hull, t, _PLACEMENT_MARGIN_M) for t in taken):
                taken.append(hull)
                fp, handle = _ground_truth(model, pose)
                placed.append(
                    PlacedObject(
                        len(placed) + 1, model, pose, "lying" if k > 0 else "model", fp, handle
                    )
                )
                break
        else:
            reason = (
                f"no free spot: overlapped the objects already placed at all "
                f"{_PLACEMENT_TRIES} random positions tried"
                if ever_inside
                else f"too large: over the table edge at all {_PLACEMENT_TRIES} random positions tried"
            )
            skipped.append({"name": name, "reason": reason})
    if not placed:
        raise SynthError(f"could not place any of {chosen} on the table")
    return Scene(
        placed,
        background,
        {"clutter": clutter_info, "requested_objects": chosen, "skipped_objects": skipped},
    )


# --------------------------------------------------------------------------- trajectories


@dataclass(frozen=True)
class CameraSequence:
    """Camera poses over time. ``world_from_camera`` (F, 4, 4);
    ``timestamps_s`` (F,); ``accel_world_mps2`` (F, 3) the camera's linear
    acceleration; ``kind`` ``"approach"`` / ``"passby"`` / ``"static"``;
    ``target_instance`` the object reached for (None for a pass-by);
    ``phases`` named time intervals."""

    kind: str
    world_from_camera: F64
    timestamps_s: F64
    accel_world_mps2: F64
    target_instance: int | None
    phases: list[dict[str, Any]]
    fps: float

    def __len__(self) -> int:
        return len(self.timestamps_s)


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _sample_times(duration_s: float, fps: float, frames: int | None) -> F64:
    if frames is None:
        return np.arange(math.floor(duration_s * fps) + 1) / fps
    if frames < 1:
        raise SynthError(f"frames must be >= 1, got {frames}")
    if frames == 1:
        return np.array([duration_s / 2.0])
    return np.linspace(0.0, duration_s, frames)


def _accel(pose_at: Callable[[float], F64], times: F64, h: float = 1e-3) -> F64:
    """Camera linear acceleration by central second differences (m/s^2)."""

    def p(t: float) -> F64:
        return pose_at(t)[:3, 3]

    return np.array([(p(t + h) - 2 * p(t) + p(t - h)) / (h * h) for t in times])


def approach_sequence(
    scene: Scene,
    rng: np.random.Generator,
    *,
    target_instance: int | None = None,
    frames: int | None = None,
    fps: float = 30.0,
    start_distance_m: float = 0.6,
    hover_distance_m: float = 0.25,
    end_distance_m: float = 0.15,
    hover_s: float = 4.5,
) -> CameraSequence:
    """The user's reach for one object: approach (min-jerk, ~1.6 s) from
    ``start_distance_m`` to ``hover_distance_m``, hover for ``hover_s`` with
    hand tremor (a few mm, under a degree), then close to
    ``end_distance_m`` (~1.2 s), looking at the target throughout. Elevation
    starts in 35-65 deg and drifts by up to 10 deg; the camera comes from
    the user's side (azimuth within 50 deg of -y); roll within 8 deg.

    ``frames`` None samples at ``fps``; otherwise ``frames`` poses evenly
    spaced over the same duration (timestamps say when)."""
    if target_instance is None:
        target_instance = scene.objects[int(rng.integers(len(scene.objects)))].instance_id
    target = scene.object(target_instance)
    aim = target.aim_point_m() + np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), 0.0])
    az0 = float(rng.uniform(-math.radians(50), math.radians(50)))
    az1 = az0 + float(rng.uniform(-math.radians(10), math.radians(10)))
    el0 = float(rng.uniform(math.radians(35), math.radians(65)))
    el1 = float(
        np.clip(
            el0 + rng.uniform(-math.radians(10), math.radians(10)),
            math.radians(20),
            math.radians(70),
        )
    )
    roll0, roll1 = (float(rng.uniform(-math.radians(8), math.radians(8))) for _ in range(2))
    t_approach = float(rng.uniform(1.3, 1.9))
    t_close = float(rng.uniform(1.0, 1.4))
    t1, t2 = t_approach, t_approach + hover_s
    duration = t2 + t_close
    # Tremor: a few incommensurate sinusoids (physiological tremor plus drift).
    freqs = rng.uniform(0.3, 2.0, size=(3, 3))
    phases = rng.uniform(0, 2 * math.pi, size=(3, 3))
    amp_m = 0.003

    def pose_at(t: float) -> F64:
        if t < t1:
            s = _min_jerk(t / t1)
            dist = start_distance_m + (hover_distance_m - start_distance_m) * s
            frac = 0.7 * s
        elif t < t2:
            dist, frac = hover_distance_m, 0.7 + 0.1 * (t - t1) / hover_s
        else:
            s = _min_jerk((t - t2) / t_close)
            dist = hover_distance_m + (end_distance_m - hover_distance_m) * s
            frac = 0.8 + 0.2 * s
        az, el, roll = (
            az0 + (az1 - az0) * frac,
            el0 + (el1 - el0) * frac,
            roll0 + (roll1 - roll0) * frac,
        )
        horiz = np.array([math.sin(az), -math.cos(az), 0.0])
        eye = aim + dist * (math.cos(el) * horiz + math.sin(el) * np.array([0.0, 0.0, 1.0]))
        # Tremor fades in and out with the hover so the phases join smoothly.
        w = _min_jerk((t - t1) / 0.3) * (1.0 - _min_jerk((t - t2 + 0.3) / 0.3))
        eye = eye + w * amp_m * np.sin(2 * math.pi * freqs[0] * t + phases[0])
        roll += w * math.radians(0.6) * math.sin(2 * math.pi * freqs[1, 0] * t + phases[1, 0])
        return look_at(
            eye, aim + w * amp_m * np.sin(2 * math.pi * freqs[2] * t + phases[2]), roll_rad=roll
        )

    times = _sample_times(duration, fps, frames)
    poses = np.stack([pose_at(float(t)) for t in times])
    phase_list = [
        {
            "name": "approach",
            "start_s": 0.0,
            "end_s": round(t1, 6),
            "distance_m": [start_distance_m, hover_distance_m],
        },
        {
            "name": "hover",
            "start_s": round(t1, 6),
            "end_s": round(t2, 6),
            "distance_m": [hover_distance_m, hover_distance_m],
        },
        {
            "name": "close",
            "start_s": round(t2, 6),
            "end_s": round(duration, 6),
            "distance_m": [hover_distance_m, end_distance_m],
        },
    ]
    fps_eff = fps if frames is None else (len(times) - 1) / duration if len(times) > 1 else 0.0
    return CameraSequence(
        "approach",
        poses,
        times,
        _accel(pose_at, times),
        target_instance,
        phase_list,
        float(fps_eff),
    )


def passby_sequence(
    scene: Scene, rng: np.random.Generator, *, frames: int | None = None, fps: float = 30.0
) -> CameraSequence:
    """A sweep across the table that never stops: the camera travels along
    world x at 0.25-0.4 m/s, 0.3-0.45 m from the objects' row, 30-55 deg
    above the table, panning slightly with the motion; no target. An empty
    table is swept along its middle."""
    speed = float(rng.uniform(0.25, 0.4))
    span = 0.8
    duration = span / speed
    direction = 1.0 if rng.random() < 0.5 else -1.0
    # An empty table (a scene of no objects: a negative example) is swept
    # along its middle.
    y_row = (
        float(np.mean([o.footprint.centre_m[1] for o in scene.objects])) if scene.objects else 0.0
    )
    dist = float(rng.uniform(0.3, 0.45))
    el = float(rng.uniform(math.radians(30), math.radians(55)))
    roll = float(rng.uniform(-math.radians(6), math.radians(6)))
    pan = math.radians(12.0) * direction
    z_aim = 0.03

    def pose_at(t: float) -> F64:
        x = direction * (-span / 2 + speed * t)
        aim = np.array([x, y_row, z_aim])
        horiz = np.array([math.sin(-pan), -math.cos(-pan), 0.0])
        eye = aim + dist * (math.cos(el) * horiz + math.sin(el) * np.array([0.0, 0.0, 1.0]))
        return look_at(eye, aim, roll_rad=roll)

    times = _sample_times(duration, fps, frames)
    poses = np.stack([pose_at(float(t)) for t in times])
    fps_eff = fps if frames is None else (len(times) - 1) / duration if len(times) > 1 else 0.0
    phases = [
        {"name": "sweep", "start_s": 0.0, "end_s": round(duration, 6), "speed_mps": round(speed, 6)}
    ]
    return CameraSequence(
        "passby", poses, times, _accel(pose_at, times), None, phases, float(fps_eff)
    )


def static_camera(
    world_from_camera: npt.ArrayLike, *, target_instance: int | None = None
) -> CameraSequence:
    """A one-frame 'sequence' at a given pose (tests, analytic scenes)."""
    pose = np.asarray(world_from_camera, dtype=np.float64)[None]
    return CameraSequence("static", pose, np.zeros(1), np.zeros((1, 3)), target_instance, [], 0.0)


# --------------------------------------------------------------------------- rendering


class Truth(NamedTuple):
    """Noise-free per-pixel rendering. ``depth_m`` z-depth (0 = nothing);
    ``instance`` object instance (0 background); ``part`` 0 body / 1 handle;
    ``mesh_id`` / ``triangle_id`` as the renderer reports them (scene mesh
    order: objects, then background); ``normal_cam`` unit normals facing the
    camera; ``albedo`` linear RGB in [0, 1]."""

    depth_m: npt.NDArray[np.float32]
    instance: npt.NDArray[np.int32]
    part: npt.NDArray[np.uint8]
    mesh_id: npt.NDArray[np.int32]
    triangle_id: npt.NDArray[np.int32]
    normal_cam: npt.NDArray[np.float32]
    albedo: npt.NDArray[np.float32]


class RenderedFrame(NamedTuple):
    """One synthetic RGB-D frame: ``depth_m`` (H, W) float32 metres after the
    sensor model (0 = no data); ``color`` (H, W, 3) uint8 RGB; ``labels``
    (H, W) uint16 ``instance * 4 + part``; ``gt`` the frame's ground truth
    (the ``frames[i]`` entry of ``groundtruth.json``)."""

    depth_m: npt.NDArray[np.float32]
    color: npt.NDArray[np.uint8]
    labels: npt.NDArray[np.uint16]
    gt: dict[str, Any]


def _camera_from_world(world_from_camera: F64) -> F64:
    r, t = world_from_camera[:3, :3], world_from_camera[:3, 3]
    return transform(r.T, -r.T @ t)


def _background_albedo(
    name: str, base: npt.NDArray[np.float32], points_world: F64
) -> npt.NDArray[np.float32]:
    """Procedural texture for background parts (a wood grain on the table)."""
    if name == "table":
        x, y = points_world[:, 0], points_world[:, 1]
        grain = 0.5 + 0.5 * np.sin(
            2 * math.pi * (x * 14.0 + 0.12 * np.sin(y * 6.0) + 0.04 * np.sin(x * 41.0 + y * 3.0))
        )
        return np.asarray(base * (0.88 + 0.14 * grain[:, None]), dtype=np.float32)
    if name == "floor":
        tile = ((np.floor(points_world[:, 0] / 0.3) + np.floor(points_world[:, 1] / 0.3)) % 2)[
            :, None
        ]
        return np.asarray(base * (0.9 + 0.15 * tile), dtype=np.float32)
    return np.broadcast_to(base, (len(points_world), 3)).astype(np.float32)


def render_truth(scene: Scene, world_from_camera: npt.ArrayLike, intrinsics: Intrinsics) -> Truth:
    """Ray-cast the scene from ``world_from_camera`` (4x4)."""
    wfc = np.asarray(world_from_camera, dtype=np.float64)
    cfw = _camera_from_world(wfc)
    i = intrinsics
    depth, mesh_id, tri_id, normal, bary = scene.render_scene.render(
        np.ascontiguousarray(scene.world_from_mesh),
        np.ascontiguousarray(cfw),
        i.width,
        i.height,
        i.fx,
        i.fy,
        i.cx,
        i.cy,
    )
    tables = scene.tables
    n_obj = len(scene.objects)
    instance = np.zeros(depth.shape, dtype=np.int32)
    part = np.zeros(depth.shape, dtype=np.uint8)
    albedo = np.zeros((*depth.shape, 3), dtype=np.float32)
    hit = np.flatnonzero(mesh_id.ravel() >= 0)
    if len(hit):
        m = mesh_id.ravel()[hit]
        g = tables.tri_offset[m] + tri_id.ravel()[hit]
        instance.ravel()[hit] = tables.instance[m]
        part.ravel()[hit] = tables.part_labels[g]
        flat_albedo = albedo.reshape(-1, 3)
        # Objects: vertex colours interpolated with the hit's barycentrics.
        on_obj = m < n_obj
        pix = hit[on_obj]
        flat_albedo[pix] = np.einsum(
            "nkc,nk->nc", tables.triangle_colors[g[on_obj]], bary.reshape(-1, 3)[pix]
        )
        # Background: a procedural texture on the box's uniform colour.
        for k in range(n_obj, n_obj + len(scene.background)):
            pix = hit[m == k]
            if not len(pix):
                continue
            uu, vv = pix % i.width, pix // i.width
            z = depth.ravel()[pix].astype(np.float64)
            pts_world = (
                np.stack([(uu - i.cx) / i.fx * z, (vv - i.cy) / i.fy * z, z], axis=1)
                @ wfc[:3, :3].T
                + wfc[:3, 3]
            )
            # Background boxes have one colour; take it from any vertex.
            base = scene.background[k - n_obj].mesh.vertex_colors[0]
            flat_albedo[pix] = _background_albedo(scene.background[k - n_obj].name, base, pts_world)
    return Truth(depth, instance, part, mesh_id, tri_id, normal, albedo)


def shade(truth: Truth, world_from_camera: F64) -> npt.NDArray[np.float32]:
    """Lambert shading: a key light from above and behind the user, a weak
    headlight at the camera, and ambient. Returns (H, W, 3) in [0, 1]."""
    key_world = np.array([0.3, -0.5, 1.0])
    key_world /= np.linalg.norm(key_world)
    key_cam = world_from_camera[:3, :3].T @ key_world
    n = truth.normal_cam.astype(np.float64)
    lambert = np.clip(n @ key_cam, 0.0, None)
    head = np.clip(-n[..., 2], 0.0, None)
    light = 0.3 + 0.55 * lambert + 0.2 * head
    out = truth.albedo * light[..., None]
    out[truth.mesh_id < 0] = 0.08
    return np.asarray(np.clip(out, 0.0, 1.0), dtype=np.float32)


def _footprint_in(fp: Footprint, a_from_b: F64) -> dict[str, Any]:
    return fp.transformed(a_from_b).to_json()


def frame_groundtruth(
    scene: Scene,
    world_from_camera: npt.ArrayLike,
    *,
    index: int = 0,
    timestamp_s: float = 0.0,
    accel_world_mps2: npt.ArrayLike = (0.0, 0.0, 0.0),
    target_instance: int | None = None,
    truth: Truth | None = None,
    depth_m: npt.NDArray[np.float32] | None = None,
) -> dict[str, Any]:
    """Ground truth of one frame in the camera frame (see docs/dataset.md)."""
    wfc = np.asarray(world_from_camera, dtype=np.float64)
    cfw = _camera_from_world(wfc)
    r_cw = cfw[:3, :3]
    n_cam = r_cw @ [0.0, 0.0, 1.0]
    d = -float(n_cam @ cfw[:3, 3])
    up_cam = r_cw @ [0.0, 0.0, 1.0]
    specific_force = r_cw @ (
        np.asarray(accel_world_mps2, dtype=np.float64) + np.array([0.0, 0.0, G_MPS2])
    )
    objects = []
    for o in scene.objects:
        cfo = cfw @ o.world_from_object
        entry: dict[str, Any] = {
            "instance_id": o.instance_id,
            "name": o.name,
            "category": o.model.category,
            "camera_from_object": np.round(cfo, 7).tolist(),
            "footprint": _footprint_in(o.footprint, cfw),
            "handle": o.handle.transformed(cfw).to_json() if o.handle is not None else None,
        }
        if truth is not None:
            mine = truth.instance == o.instance_id
            entry["visible_px"] = int(mine.sum())
            entry["handle_visible_px"] = int((mine & (truth.part == pm.HANDLE)).sum())
            if depth_m is not None:
                entry["depth_px"] = int((mine & (depth_m > 0)).sum())
        objects.append(entry)
    gt: dict[str, Any] = {
        "index": index,
        "stem": f"{index:06d}",
        "timestamp_s": round(float(timestamp_s), 6),
        "world_from_camera": np.round(wfc, 7).tolist(),
        "table_plane_cam": np.round([*n_cam, d], 7).tolist(),
        "gravity_cam_mps2": np.round(G_MPS2 * up_cam, 6).tolist(),
        "down_cam": np.round(-up_cam, 7).tolist(),
        "accel_cam_mps2": np.round(specific_force, 6).tolist(),
        "objects": objects,
    }
    if target_instance is not None:
        target = scene.object(target_instance)
        gt["target_distance_m"] = round(float(np.linalg.norm(target.aim_point_m() - wfc[:3, 3])), 6)
    return gt


def render_frame(
    scene: Scene,
    world_from_camera: npt.ArrayLike,
    *,
    intrinsics: Intrinsics | None = None,
    sensor: D435Config | None = None,
    noise: bool = True,
    rng: np.random.Generator | None = None,
    index: int = 0,
    timestamp_s: float = 0.0,
    accel_world_mps2: npt.ArrayLike = (0.0, 0.0, 0.0),
    target_instance: int | None = None,
) -> RenderedFrame:
    """Render one frame: noise-free ray cast, D435 depth model (``sensor``,
    default :class:`D435Config` with everything on; ``noise=False`` turns
    every effect off, giving exact z-depth), shaded colour, labels and the
    frame's ground truth. ``rng`` seeds every random effect (default seed 0).
    """
    intr = intrinsics if intrinsics is not None else Intrinsics.d435()
    cfg = (sensor if sensor is not None else D435Config()) if noise else D435Config.ideal()
    rng = rng if rng is not None else np.random.default_rng(0)
    wfc = np.asarray(world_from_camera, dtype=np.float64)
    truth = render_truth(scene, wfc, intr)
    shadow = None
    if cfg.shadow:
        shadow = scene.render_scene.shadow_mask(
            np.ascontiguousarray(scene.world_from_mesh),
            np.ascontiguousarray(_camera_from_world(wfc)),
            truth.depth_m,
            intr.fx,
            intr.fy,
            intr.cx,
            intr.cy,
            centre_cam=[cfg.baseline_m, 0.0, 0.0],
        )
    depth = apply_depth_model(
        truth.depth_m,
        intrinsics=intr,
        config=cfg,
        rng=rng,
        shadow=shadow,
        normal_cam=truth.normal_cam,
    )
    color_f = shade(truth, wfc)
    if cfg.color_noise_sigma > 0:
        color_f = color_noise(color_f, cfg.color_noise_sigma, rng)
    color = np.round(color_f * 255.0).astype(np.uint8)
    labels = (truth.instance.astype(np.uint16) * 4 + truth.part.astype(np.uint16)).astype(np.uint16)
    gt = frame_groundtruth(
        scene,
        wfc,
        index=index,
        timestamp_s=timestamp_s,
        accel_world_mps2=accel_world_mps2,
        target_instance=target_instance,
        truth=truth,
        depth_m=depth,
    )
    return RenderedFrame(depth, color, labels, gt)


def _footprint_hull_world(o: Any) -> list[list[float]]:
    """Convex hull (counter-clockwise, world xy) of the object's vertical
    projection: ``pointgrasp eval`` checks the rebuilt mesh against it, and takes
    its chord as the true width when the mesh cannot be had."""
    from pointgrasp.geometry import convex_hull_2d

    v = np.asarray(o.model.mesh.vertices_m, dtype=np.float64)
    w = v @ np.asarray(o.world_from_object)[:3, :3].T + np.asarray(o.world_from_object)[:3, 3]
    xy = np.ascontiguousarray(w[:, :2])
    return np.round(xy[convex_hull_2d(xy)], 6).tolist()


def scene_groundtruth(scene: Scene) -> dict[str, Any]:
    """The static part of ``groundtruth.json``: objects and background in the world frame."""
    objects = []
    for o in scene.objects:
        m = o.model
        objects.append(
            {
                "instance_id": o.instance_id,
                "label_body": label_value(o.instance_id, pm.BODY),
                "label_handle": label_value(o.instance_id, pm.HANDLE)
                if o.handle is not None
                else None,
                "name": m.name,
                "source": m.source,
                "category": m.category,
                "params": {
                    k: (
                        np.round(v, 6).tolist()
                        if isinstance(v, (list, tuple, np.ndarray))
                        else (round(v, 6) if isinstance(v, float) else v)
                    )
                    for k, v in m.params.items()
                },
                "rest_pose": o.rest_pose,
                "world_from_object": np.round(o.world_from_object, 7).tolist(),
                "footprint_world": o.footprint.to_json(),
                "footprint_hull_world": _footprint_hull_world(o),
                "handle_world": o.handle.to_json() if o.handle is not None else None,
                "triangle_count": m.mesh.triangle_count,
                "handle_triangle_count": int((m.mesh.part_labels == pm.HANDLE).sum()),
            }
        )
    background = [
        {
            "name": b.name,
            "size_m": [round(s, 6) for s in b.size_m],
            "world_from_mesh": np.round(b.world_from_mesh, 7).tolist(),
        }
        for b in scene.background
    ]
    return {
        "table": {
            "plane_world": [0.0, 0.0, 1.0, 0.0],
            "size_m": list(TABLE_SIZE_M),
            "top_z_m": 0.0,
        },
        "floor_z_m": FLOOR_Z_M,
        "background": background,
        "clutter": scene.info.get("clutter", []),
        # What was asked for and what did not fit, so a scene with fewer
        # objects than requested says so (``objects`` has only those placed).
        "requested_objects": list(scene.info.get("requested_objects", [])),
        "skipped_objects": [dict(s) for s in scene.info.get("skipped_objects", [])],
        "objects": objects,
    }
