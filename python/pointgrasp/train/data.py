"""Training and evaluation data for the handle segmenter, from synthetic scenes.

What: per-object point clouds exactly as the segmenter sees them at run
time, with ground-truth part labels. Each frame is a random table scene from
:func:`pointgrasp.synth.scene.generate_scene` (1-4 objects), seen from a
random wrist-camera pose (0.22-0.6 m from a target object, 20-70 deg above
the table, azimuth within 80 deg of the user's side, roll within 12 deg),
rendered at 848x480 with the D435 depth model of
:mod:`pointgrasp.synth.sensor` (stereo shadow, grazing dropout, correlated
axial noise, dropout, 1 mm quantisation). The frame then goes through the
real :class:`pointgrasp.pipeline.Pipeline` (RANSAC plane with the IMU's
gravity, prism crop, DBSCAN, full-resolution recovery); a recording
segmenter captures every object cloud and its estimated plane. Each point is
projected back to its pixel (the points were back-projected from pixels, so
this is exact) to read the label image (``instance * 4 + part``): a cloud
belongs to its majority instance, and a point is *handle* when it is on that
instance's handle. Clusters of the table/clutter (instance 0) are kept as
all-body negatives.

Splits (by object and by seed, so no view is shared):

- ``train``: the nine YCB handle objects, the 21 YCB simple objects, and
  the procedural objects except :data:`HELDOUT_PROCEDURAL`;
- ``test_ycb``: scenes with at least one of the nine YCB handle objects
  (other seeds);
- ``test_heldout``: scenes of the held-out procedural handle kinds, never
  seen in training.

Storage: one ``.npz`` per split with all points concatenated
(``points`` (P, 3) float32, ``labels`` (P,) uint8, ``offsets`` (C+1,),
``planes`` (C, 4), ``names``, ``sources``, ``handle_width_m`` (nan when not
a handle object), ``frame`` index).

Cost: ~0.6 s per frame on one core, ~1.1 s with two generators sharing
the machine (ray cast + shadow cast + noise + pipeline), O(W H).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pointgrasp.config import PipelineConfig
from pointgrasp.io import Intrinsics
from pointgrasp.pipeline import ObjectCloud, Pipeline

__all__ = [
    "HELDOUT_PROCEDURAL",
    "YCB_HANDLE",
    "YCB_SIMPLE",
    "CropSet",
    "RecordingSegmenter",
    "crops_from_frame",
    "generate_split",
    "load_split",
    "random_view",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

#: The nine YCB handle objects, in the paper's Table I order.
YCB_HANDLE = (
    "028_skillet_lid",
    "019_pitcher_base",
    "025_mug",
    "035_power_drill",
    "048_hammer",
    "043_phillips_screwdriver",
    "030_fork",
    "031_spoon",
    "032_knife",
)
YCB_SIMPLE = (
    "004_sugar_box", "011_banana", "012_strawberry", "013_apple", "017_orange", "040_large_marker",
    "053_mini_soccer_ball", "056_tennis_ball", "061_foam_brick",
    "072-a_toy_airplane", "072-b_toy_airplane", "072-c_toy_airplane", "072-d_toy_airplane", "072-e_toy_airplane",
    "073-a_lego_duplo", "073-b_lego_duplo", "073-c_lego_duplo", "073-d_lego_duplo", "073-e_lego_duplo",
    "073-f_lego_duplo", "073-g_lego_duplo",
)  # fmt: skip
#: Procedural handle kinds never used in training (reported separately).
HELDOUT_PROCEDURAL = ("pan", "screwdriver")
PROCEDURAL_HANDLE_TRAIN = ("mug", "pitcher", "hammer", "spoon", "fork", "knife", "drill")
PROCEDURAL_SIMPLE = ("sphere", "box", "cylinder", "lying_cylinder", "ellipsoid")
#: Extra training views aimed at the objects the first model segmented worst
#: (``train_focus``: one of these is the camera's target, the rest as in train).
FOCUS_HANDLE = ("019_pitcher_base", "035_power_drill", "pitcher", "drill")
SPLITS = ("train", "test_ycb", "test_heldout", "train_focus")
#: Seed bases: each split's frames use seeds base + i, disjoint across splits.
_SEED_BASE = {
    "train": 1_000_000,
    "test_ycb": 2_000_000,
    "test_heldout": 3_000_000,
    "train_focus": 4_000_000,
}


class RecordingSegmenter:
    """A :class:`~pointgrasp.pipeline.PartSegmenter` that records what it is
    given (copies of every object cloud and plane) and labels nothing."""

    def __init__(self) -> None:
        self.clouds: list[ObjectCloud] = []

    def segment(self, objects: Sequence[ObjectCloud]) -> list[npt.NDArray[np.integer]]:
        self.clouds.extend(
            ObjectCloud(np.array(o.points, copy=True), np.array(o.plane, copy=True))
            for o in objects
        )
        return [np.zeros(len(o.points), dtype=np.uint8) for o in objects]


def random_view(aim_m: F64, rng: np.random.Generator) -> F64:
    """A wrist-camera ``world_from_camera`` looking at ``aim_m`` from the
    user's side (world -y) of the table."""
    from pointgrasp.synth.geometry import look_at

    dist = float(rng.uniform(0.22, 0.6))
    el = math.radians(float(rng.uniform(20.0, 70.0)))
    az = math.radians(float(rng.uniform(-80.0, 80.0)))
    roll = math.radians(float(rng.uniform(-12.0, 12.0)))
    horiz = np.array([math.sin(az), -math.cos(az), 0.0])
    eye = aim_m + dist * (math.cos(el) * horiz + math.sin(el) * np.array([0.0, 0.0, 1.0]))
    target = aim_m + rng.normal(0.0, 0.015, 3) * [1, 1, 0.3]
    return look_at(eye, target, roll_rad=roll)


def pixels_of(points: F32, intr: Intrinsics) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(v, u) of camera-frame points back-projected from a depth image."""
    z = points[:, 2].astype(np.float64)
    u = np.rint(points[:, 0] / z * intr.fx + intr.cx).astype(np.int64)
    v = np.rint(points[:, 1] / z * intr.fy + intr.cy).astype(np.int64)
    return np.clip(v, 0, intr.height - 1), np.clip(u, 0, intr.width - 1)


@dataclass
class Crop:
    points: F32
    labels: npt.NDArray[np.uint8]
    plane: F64
    name: str
    source: str
    handle_width_m: float


def crops_from_frame(
    depth_m: F32,
    label_image: npt.NDArray[np.uint16],
    gt: dict[str, Any],
    scene_objects: dict[int, tuple[str, str]],
    intr: Intrinsics,
    pipeline_config: PipelineConfig,
) -> list[Crop]:
    """Run the pipeline on one rendered frame and label every object cloud it
    hands to the segmenter. ``scene_objects``: instance id → (name, source)."""
    rec = RecordingSegmenter()
    pipe = Pipeline(pipeline_config, segmenter=rec)
    pipe.process(depth_m, intr, gravity=np.asarray(gt["gravity_cam_mps2"]), depth_scale=1.0)
    widths = {
        o["instance_id"]: (o["handle"]["width_m"] if o.get("handle") else math.nan)
        for o in gt["objects"]
    }
    crops = []
    for c in rec.clouds:
        v, u = pixels_of(c.points, intr)
        lab = label_image[v, u].astype(np.int64)
        inst, part = lab // 4, lab % 4
        counts = np.bincount(inst)
        owner = int(counts.argmax())
        handle = ((inst == owner) & (part == 1)).astype(np.uint8)
        name, source = scene_objects.get(owner, ("background", "background"))
        crops.append(
            Crop(c.points, handle, c.plane, name, source, float(widths.get(owner, math.nan)))
        )
    return crops


def _scene_names(
    split: str, rng: np.random.Generator, focus: Sequence[str] = FOCUS_HANDLE
) -> list[str]:
    """Object names of one scene of ``split``."""
    n = int(rng.integers(1, 5))
    if split == "test_heldout":
        pool_main: Sequence[str] = HELDOUT_PROCEDURAL
    elif split == "test_ycb":
        pool_main = YCB_HANDLE
    elif split == "train_focus":
        pool_main = tuple(focus)
    else:
        pool_main = ()
    names: list[str] = []
    if pool_main:
        names.append(pool_main[int(rng.integers(len(pool_main)))])
    while len(names) < n:
        r = rng.random()
        if split in ("train", "train_focus"):
            if r < 0.42:
                pool: Sequence[str] = YCB_HANDLE
            elif r < 0.72:
                pool = PROCEDURAL_HANDLE_TRAIN
            elif r < 0.9:
                pool = YCB_SIMPLE
            else:
                pool = PROCEDURAL_SIMPLE
        elif split == "test_ycb":
            pool = YCB_HANDLE if r < 0.5 else YCB_SIMPLE
        else:
            pool = HELDOUT_PROCEDURAL if r < 0.5 else YCB_SIMPLE
        names.append(pool[int(rng.integers(len(pool)))])
    return names


def render_split_frame(
    split: str,
    index: int,
    intr: Intrinsics,
    config: PipelineConfig,
    focus: Sequence[str] = FOCUS_HANDLE,
) -> list[Crop]:
    """The crops of frame ``index`` of ``split`` (deterministic); ``focus``:
    the target objects of ``train_focus`` frames."""
    from pointgrasp.synth.errors import SynthError
    from pointgrasp.synth.scene import generate_scene, render_frame

    rng = np.random.default_rng(_SEED_BASE[split] + index)
    names = _scene_names(split, rng, focus)
    try:
        scene = generate_scene(rng, objects=names, n_objects=None)
    except SynthError:
        return []
    objs = {o.instance_id: (o.name, o.model.source) for o in scene.objects}
    main = [o for o in scene.objects if o.model.category == "handle"] or list(scene.objects)
    if split != "train":
        main = [o for o in scene.objects if o.name == names[0]] or main
    target = main[int(rng.integers(len(main)))]
    wfc = random_view(target.aim_point_m(), rng)
    frame = render_frame(scene, wfc, intrinsics=intr, rng=rng)
    return crops_from_frame(frame.depth_m, frame.labels, frame.gt, objs, intr, config)


@dataclass
class CropSet:
    """Per-object clouds of a split (see the module doc for the layout)."""

    points: F32
    labels: npt.NDArray[np.uint8]
    offsets: npt.NDArray[np.int64]
    planes: F64
    names: npt.NDArray[np.str_]
    sources: npt.NDArray[np.str_]
    handle_width_m: F64
    frame: npt.NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def crop(self, i: int) -> tuple[F32, npt.NDArray[np.uint8], F64]:
        s, e = int(self.offsets[i]), int(self.offsets[i + 1])
        return self.points[s:e], self.labels[s:e], self.planes[i]

    def subset(self, keep: npt.ArrayLike) -> CropSet:
        idx = np.asarray(keep, dtype=np.int64)
        parts = [self.crop(int(i)) for i in idx]
        return CropSet.from_crops(
            [
                Crop(
                    p,
                    lab,
                    pl,
                    str(self.names[i]),
                    str(self.sources[i]),
                    float(self.handle_width_m[i]),
                )
                for (p, lab, pl), i in zip(parts, idx)
            ],
            self.frame[idx],
        )

    @classmethod
    def from_crops(cls, crops: Sequence[Crop], frames: npt.ArrayLike) -> CropSet:
        lens = np.array([len(c.points) for c in crops], dtype=np.int64)
        return cls(
            np.concatenate([c.points for c in crops]).astype(np.float32)
            if crops
            else np.zeros((0, 3), np.float32),
            np.concatenate([c.labels for c in crops]).astype(np.uint8)
            if crops
            else np.zeros(0, np.uint8),
            np.concatenate([[0], np.cumsum(lens)]).astype(np.int64),
            np.array([c.plane for c in crops], dtype=np.float64).reshape(-1, 4),
            np.array([c.name for c in crops], dtype=np.str_),
            np.array([c.source for c in crops], dtype=np.str_),
            np.array([c.handle_width_m for c in crops], dtype=np.float64),
            np.asarray(frames, dtype=np.int64),
        )

    @classmethod
    def concat(cls, sets: Sequence[CropSet]) -> CropSet:
        """The clouds of ``sets`` in order (frame numbers kept per set)."""
        shift = np.cumsum([0] + [len(s.points) for s in sets[:-1]])
        return cls(
            np.concatenate([s.points for s in sets]),
            np.concatenate([s.labels for s in sets]),
            np.concatenate(
                [sets[0].offsets[:1]] + [s.offsets[1:] + k for s, k in zip(sets, shift)]
            ),
            np.concatenate([s.planes for s in sets]),
            np.concatenate([s.names for s in sets]),
            np.concatenate([s.sources for s in sets]),
            np.concatenate([s.handle_width_m for s in sets]),
            np.concatenate([s.frame for s in sets]),
        )

    def save(self, path: str | os.PathLike[str], *, rendered_frames: int | None = None) -> None:
        """Write the set; ``rendered_frames``, the number of frames it was rendered
        from, is kept with it (:func:`rendered_frames_of`) so that a cache is only
        reused for the same number (frames without a cloud leave no trace in it)."""
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        extra = {} if rendered_frames is None else {"rendered_frames": np.int64(rendered_frames)}
        np.savez_compressed(
            path, points=self.points, labels=self.labels, offsets=self.offsets, planes=self.planes,
            names=self.names, sources=self.sources, handle_width_m=self.handle_width_m, frame=self.frame,
            **extra,
        )  # fmt: skip


def rendered_frames_of(path: str | os.PathLike[str]) -> int | None:
    """The frame count a split file was saved with, or None (saved without one)."""
    with np.load(path) as z:
        return int(z["rendered_frames"]) if "rendered_frames" in z.files else None


def load_split(path: str | os.PathLike[str]) -> CropSet:
    with np.load(path) as z:
        return CropSet(
            *(
                z[k]
                for k in (
                    "points",
                    "labels",
                    "offsets",
                    "planes",
                    "names",
                    "sources",
                    "handle_width_m",
                    "frame",
                )
            )
        )


def generate_split(
    split: str,
    n_frames: int,
    *,
    start: int = 0,
    intrinsics: Intrinsics | None = None,
    config: PipelineConfig | None = None,
    max_points: int = 4096,
    max_background: int = 2,
    progress: Callable[[int, int, float], None] | None = None,
    focus: Sequence[str] = FOCUS_HANDLE,
) -> CropSet:
    """Render frames ``start .. start + n_frames`` of ``split`` and collect
    their crops. Clouds with fewer than 30 points are dropped; at most
    ``max_background`` table/clutter clusters are kept per frame; a cloud is
    stored with at most ``max_points`` points (a seeded random subset: the
    network sees 1024 and the metrics are per-point rates). ``focus``: the
    target objects of ``train_focus`` frames."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    intr = intrinsics or Intrinsics.d435()
    cfg = config or PipelineConfig()
    cfg.handle.mode = "auto"
    crops: list[Crop] = []
    frames: list[int] = []
    t0 = time.perf_counter()
    for i in range(start, start + n_frames):
        rng = np.random.default_rng(_SEED_BASE[split] + i + 17)
        background = 0
        for c in render_split_frame(split, i, intr, cfg, focus):
            if len(c.points) < 30:
                continue
            if c.source == "background":
                background += 1
                if background > max_background:
                    continue
            if len(c.points) > max_points:
                keep = np.sort(rng.choice(len(c.points), max_points, replace=False))
                c = Crop(
                    c.points[keep], c.labels[keep], c.plane, c.name, c.source, c.handle_width_m
                )
            crops.append(c)
            frames.append(i)
        if progress is not None:
            progress(i - start + 1, n_frames, time.perf_counter() - t0)
    return CropSet.from_crops(crops, frames)
