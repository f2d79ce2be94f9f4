"""Every PointGrasp threshold, in one typed configuration.

Load from TOML with :meth:`PipelineConfig.from_toml` (``--config FILE`` on
the CLI); unknown keys are errors, so a typo never silently falls back to a
default. Sections mirror the pipeline stages; every field carries its unit.
Defaults and the measurements behind them are documented in
``docs/config.md``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pointgrasp import _core

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["ConfigError", "PipelineConfig"]


class ConfigError(ValueError):
    """A configuration file or value is invalid."""


@dataclass
class DepthConfig:
    #: D435 minimum range is ~0.17 m at 848x480; nearer depths are no data. Objects
    #: near the larger of this and the sensor's range at the frame's focal length
    #: (fx * baseline / 126 px: 0.27 m at 1280x720) are flagged truncated.
    min_depth_m: float = 0.17
    #: Objects with points this close to min_depth_m may be cut by the minimum
    #: range (their near side is missing): they are flagged truncated.
    truncation_margin_m: float = 0.03
    max_depth_m: float = 1.2
    #: The paper masks the image edges, where D435 depth is least reliable.
    border_px: int = 8
    stride: int = 1


@dataclass
class CoarseConfig:
    #: Plane, hull, crop and clustering run on every stride_px-th pixel
    #: (1/9 of the pixels at 3); each object's points are then recovered at
    #: full resolution from its bounding box, so silhouettes stay exact. Set for
    #: 848x480: a camera with a shorter focal length gets a proportionally
    #: smaller stride (424x240: 1), so the samples are no farther apart.
    stride_px: int = 3
    #: Optional voxel down-sampling of the coarse cloud (0 = off). The coarse
    #: points are then off the pixel grid, so the recovery does not join clusters
    #: along full-resolution surfaces (a box top seen at a grazing angle may then
    #: be measured from its front strip).
    voxel_m: float = 0.0


@dataclass
class PlaneConfig:
    distance_threshold_m: float = 0.01
    max_iterations: int = 1000
    confidence: float = 0.999
    seed: int = 0
    #: With a gravity vector, planes tilted more than this are not the table.
    max_angle_deg: float = 20.0
    #: Fewer inlier samples than this (or fraction below min_inlier_fraction): no
    #: table. Counted on the coarse cloud.
    min_inliers: int = 400
    min_inlier_fraction: float = 0.1
    #: RANSAC, the refit and the table hull use every sample_stride-th coarse point
    #: (the table's shape needs no more; the crop still tests every point).
    sample_stride: int = 4


@dataclass
class PrismConfig:
    #: Points lower than max(min_height_m, noise_sigmas * sigma_D435(z)) above the
    #: table are table: 2.5 mm near the camera (a fork lying flat is ~3-4 mm), more
    #: far away where the noise grows with z^2.
    min_height_m: float = 0.0025
    noise_sigmas: float = 4.0
    max_height_m: float = 0.35
    margin_m: float = 0.0


@dataclass
class ClusterConfig:
    eps_m: float = 0.012
    #: The radius grows past eps_m to this many times the coarse samples'
    #: spacing (stride * z / fx) at the far objects' depth, so that objects seen
    #: far away, at low resolution or at an angle do not fall apart (0 = fixed eps_m).
    eps_spacing_factor: float = 2.5
    min_points: int = 6
    #: Clusters with fewer full-resolution points are ignored (a 2 cm marker
    #: at 0.6 m still has ~1000; fragments cut off by the image border have fewer).
    #: Set for 848x480: scaled by (fx / fx_848x480)^2 at lower resolutions (min 30).
    min_object_points: int = 200
    #: Footprints thinner than this are slivers (edge pixels, shadows), not objects.
    min_object_extent_m: float = 0.007
    #: Longer footprints are furniture or clutter, not graspable objects (a 40 cm
    #: pan or broom handle is within; whether the hand can close around the width is
    #: the intent's `max_aperture_m`). Rejected clusters are listed in the
    #: frame's `rejected`.
    max_object_extent_m: float = 0.6
    #: A footprint cut by the image border may go on out of view (a shelf, the
    #: far side of a tray standing on edge): longer than this, it is rejected
    #: as `too_large` unless it is seen whole.
    max_truncated_extent_m: float = 0.35


@dataclass
class OutlierConfig:
    #: Statistical outlier removal on each object's fitting points (flying
    #: pixels at silhouettes); 0 neighbours disables it.
    nb_neighbors: int = 0
    std_ratio: float = 2.5


@dataclass
class ShapeConfig:
    fit_threshold_m: float = 0.002
    fit_iterations: int = 200
    seed: int = 0
    #: A simpler shape wins when its residual is within this factor of the best.
    simpler_shape_tolerance: float = 1.05
    #: Best residual above this (plus the sensor's sigma) → "irregular".
    irregular_rms_m: float = 0.004
    #: Fraction of points within fit_threshold_m needed to accept a curved fit.
    min_inlier_fraction: float = 0.5
    #: Box footprints less elongated than this are gripped across the line of sight.
    elongation_ratio: float = 1.2
    #: The same for irregular shapes: their depth-wise extent comes from the visible
    #: front only, so only a clearly elongated footprint overrides the lateral axis.
    irregular_elongation_ratio: float = 1.6


@dataclass
class HandleConfig:
    #: "simple": shape-based grasps only; "auto": every object also goes through
    #: the handle segmenter (the shipped ONNX model, or model_path) and objects
    #: with a compact handle are gripped on it (mode "handle").
    mode: str = "simple"
    model_path: str | None = None
    #: Predicted handle points needed, in all and in the largest DBSCAN cluster
    #: of them (the one the grasp is made on).
    min_handle_points: int = 30
    #: ... and as a fraction of the object's points.
    min_handle_fraction: float = 0.05
    dbscan_eps_m: float = 0.01
    dbscan_min_points: int = 5
    #: A handle-mode grasp wider than this falls back to the object's simple-mode
    #: grasp. Handles made for a hand are at most about 5 cm across (a power
    #: drill's grip: 4.4 cm); a wider chord is the segmenter taking body points for
    #: the handle (a pan's rim: 5-7 cm, 10 cm from the real handle; an upright
    #: drill's body: 10-12 cm).
    max_handle_width_m: float = 0.06


@dataclass
class PipelineConfig:
    depth: DepthConfig = field(default_factory=DepthConfig)
    coarse: CoarseConfig = field(default_factory=CoarseConfig)
    plane: PlaneConfig = field(default_factory=PlaneConfig)
    prism: PrismConfig = field(default_factory=PrismConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    outlier: OutlierConfig = field(default_factory=OutlierConfig)
    shape: ShapeConfig = field(default_factory=ShapeConfig)
    handle: HandleConfig = field(default_factory=HandleConfig)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad value."""
        for section in dataclasses.fields(self):
            obj = getattr(self, section.name)
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                name = f"{section.name}.{f.name}"
                if isinstance(v, bool) or v is None or isinstance(v, str):
                    continue
                if isinstance(v, (int, float)) and not math.isfinite(v) and f.name != "max_depth_m":
                    raise ConfigError(f"{name} must be finite, got {v}")
                if isinstance(v, (int, float)) and v < 0:
                    raise ConfigError(f"{name} must be >= 0, got {v}")
        positive = {
            "coarse.stride_px": self.coarse.stride_px,
            "plane.distance_threshold_m": self.plane.distance_threshold_m,
            "cluster.eps_m": self.cluster.eps_m,
            "shape.fit_threshold_m": self.shape.fit_threshold_m,
            "depth.stride": self.depth.stride,
            "plane.sample_stride": self.plane.sample_stride,
            "plane.confidence": self.plane.confidence,
            "cluster.min_points": self.cluster.min_points,
            "handle.dbscan_eps_m": self.handle.dbscan_eps_m,
            "handle.dbscan_min_points": self.handle.dbscan_min_points,
            "handle.max_handle_width_m": self.handle.max_handle_width_m,
        }
        for name, v in positive.items():
            if v <= 0:
                raise ConfigError(f"{name} must be > 0, got {v}")
        # The core's limits, checked here so a config file fails when it is
        # loaded, not on the first frame.
        bounded = {
            "plane.max_iterations": (self.plane.max_iterations, 1, _core.MAX_RANSAC_ITERATIONS),
            "shape.fit_iterations": (self.shape.fit_iterations, 1, _core.MAX_RANSAC_ITERATIONS),
            "outlier.nb_neighbors": (self.outlier.nb_neighbors, 0, _core.MAX_OUTLIER_NEIGHBOURS),
        }
        for name, (v, lo, hi) in bounded.items():
            if not lo <= v <= hi:
                raise ConfigError(f"{name} must be in {lo}..{hi}, got {v}")
        # Probabilities and fractions: above 1 a rule can never pass (no table is ever
        # found; every primitive is "irregular"), silently.
        fractions = {
            "plane.confidence": self.plane.confidence,
            "plane.min_inlier_fraction": self.plane.min_inlier_fraction,
            "shape.min_inlier_fraction": self.shape.min_inlier_fraction,
            "handle.min_handle_fraction": self.handle.min_handle_fraction,
        }
        for name, v in fractions.items():
            if v > 1:
                raise ConfigError(f"{name} must be at most 1, got {v}")
        if self.handle.model_path is not None and not isinstance(self.handle.model_path, str):
            raise ConfigError(
                f"handle.model_path must be a path string, got {type(self.handle.model_path).__name__}"
            )
        if self.depth.max_depth_m <= self.depth.min_depth_m:
            raise ConfigError("depth.max_depth_m must be > depth.min_depth_m")
        if self.prism.max_height_m <= self.prism.min_height_m:
            raise ConfigError("prism.max_height_m must be > prism.min_height_m")
        if self.handle.mode not in ("simple", "auto"):
            raise ConfigError(f"handle.mode must be 'simple' or 'auto', got {self.handle.mode!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PipelineConfig:
        kwargs: dict[str, Any] = {}
        sections = {f.name: f for f in dataclasses.fields(cls)}
        for key, values in data.items():
            if key not in sections:
                raise ConfigError(f"unknown config section [{key}] (known: {', '.join(sections)})")
            if not isinstance(values, dict):
                raise ConfigError(f"[{key}] must be a table")
            section_cls = type(getattr(cls(), key))
            known = {f.name: f for f in dataclasses.fields(section_cls)}
            for k in values:
                if k not in known:
                    raise ConfigError(f"unknown key {key}.{k} (known: {', '.join(known)})")
            defaults = section_cls()
            for k, v in values.items():
                want = type(getattr(defaults, k))
                if want is float and isinstance(v, int) and not isinstance(v, bool):
                    values[k] = float(v)
                elif getattr(defaults, k) is not None and not isinstance(values[k], want):
                    raise ConfigError(f"{key}.{k} must be {want.__name__}, got {type(v).__name__}")
            kwargs[key] = section_cls(**values)
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path: str | Path) -> PipelineConfig:
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ConfigError(f"{path}: cannot read config ({e})") from e
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
