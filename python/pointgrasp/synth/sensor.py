"""An Intel RealSense D435 depth model, applied to a noise-free z-depth image.

Effects, in order (each switchable in :class:`D435Config`, all seeded from
one ``numpy.random.Generator``):

1. **Stereo occlusion shadow** (computed by the renderer,
   ``RenderScene.shadow_mask``): pixels whose surface point the right
   imager, ``baseline_m`` along camera +x, cannot see get no depth — the
   band beside the left edge of foreground objects.
2. **Grazing-angle dropout**: surfaces seen at more than
   ``max_incidence_deg`` from their normal return no depth.
3. **Axial noise**: ``sigma(z) = z^2 s / (fx B)`` (Intel's depth-tuning
   white paper; s = 0.08 px subpixel RMS, B = 50 mm: about 0.32 mm at
   0.3 m, 3.6 mm at 1 m at 848x480, where fx = 446.8 px). The noise is
   spatially correlated: white noise filtered by a Gaussian of
   ``correlation_px`` and rescaled so the per-pixel standard deviation is
   exactly 1 (the field is generated on a padded canvas so the border
   pixels are exact too), then multiplied by ``sigma(z)``.
4. **Range limits**: no depth below the minimum range — by default the
   depth of the largest disparity the D435 searches,
   ``fx B / max_disparity_px`` (126 px: 0.177 m at 848x480, 0.268 m at
   1280x720, 0.089 m at 424x240) — or beyond ``max_depth_m``.
5. **Random dropout** of a fraction ``dropout_rate`` of pixels.
6. **Quantisation** to ``depth_unit_m`` (1 mm, the D435 default).

Complexity O(W H (1 + correlation radius)), numpy only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pointgrasp.io import D435_BASELINE_M, D435_SUBPIXEL_RMS_PX, Intrinsics
from pointgrasp.synth.errors import SynthError

__all__ = [
    "D435Config",
    "apply_depth_model",
    "axial_sigma_m",
    "color_noise",
    "correlated_unit_noise",
]

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class D435Config:
    """Switches and parameters of the D435 model (lengths in metres)."""

    noise: bool = True
    subpixel_rms_px: float = D435_SUBPIXEL_RMS_PX
    baseline_m: float = D435_BASELINE_M
    correlation_px: float = 1.5
    shadow: bool = True
    grazing_dropout: bool = True
    max_incidence_deg: float = 84.0
    range_limits: bool = True
    min_depth_m: float | None = None
    max_depth_m: float = 3.0
    max_disparity_px: float = 126.0
    dropout_rate: float = 0.003
    quantize: bool = True
    depth_unit_m: float = 0.001
    color_noise_sigma: float = 2.0 / 255.0

    def __post_init__(self) -> None:
        for name in (
            "subpixel_rms_px",
            "baseline_m",
            "max_depth_m",
            "max_disparity_px",
            "depth_unit_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise SynthError(f"D435Config.{name} must be finite and > 0, got {v}")
        if not (0.0 <= self.dropout_rate < 1.0):
            raise SynthError(f"D435Config.dropout_rate must be in [0, 1), got {self.dropout_rate}")
        if self.correlation_px < 0 or self.color_noise_sigma < 0:
            raise SynthError("D435Config.correlation_px and color_noise_sigma must be >= 0")
        if self.min_depth_m is not None and not (0 <= self.min_depth_m < self.max_depth_m):
            raise SynthError(
                f"D435Config.min_depth_m must be in [0, max_depth_m), got {self.min_depth_m}"
            )

    @classmethod
    def ideal(cls) -> D435Config:
        """Every effect off: exact z-depth in float metres."""
        return cls(
            noise=False,
            shadow=False,
            grazing_dropout=False,
            range_limits=False,
            dropout_rate=0.0,
            quantize=False,
            color_noise_sigma=0.0,
        )

    def min_range_m(self, fx_px: float) -> float:
        """Minimum depth: ``min_depth_m`` or ``fx B / max_disparity_px``."""
        return (
            self.min_depth_m
            if self.min_depth_m is not None
            else fx_px * self.baseline_m / self.max_disparity_px
        )

    def to_json(self, fx_px: float) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["effective_min_depth_m"] = round(self.min_range_m(fx_px), 6)
        return d


def axial_sigma_m(
    z_m: npt.ArrayLike, *, fx_px: float, config: D435Config | None = None
) -> npt.NDArray[np.float64]:
    """The model's axial RMS noise at depth ``z_m``: ``z^2 s / (fx B)``."""
    c = config if config is not None else D435Config()
    z = np.asarray(z_m, dtype=np.float64)
    return np.asarray(z * z * c.subpixel_rms_px / (fx_px * c.baseline_m))


def _gaussian_kernel(sigma_px: float) -> npt.NDArray[np.float64]:
    r = max(1, math.ceil(3.0 * sigma_px))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma_px) ** 2)
    return np.asarray(k / k.sum())


def correlated_unit_noise(
    shape: tuple[int, int], correlation_px: float, rng: np.random.Generator
) -> npt.NDArray[np.float64]:
    """Zero-mean Gaussian noise of unit variance at every pixel, correlated
    over ``correlation_px`` (Gaussian filter sigma; 0 = white)."""
    h, w = shape
    if correlation_px <= 0:
        return rng.standard_normal((h, w))
    k = _gaussian_kernel(correlation_px)
    r = len(k) // 2
    white = rng.standard_normal((h + 2 * r, w + 2 * r))
    # Separable filter as a sum of shifted slices ("valid" region only, so
    # every output pixel sees a full kernel and has exactly the same variance).
    rows = sum(k[i] * white[:, i : i + w] for i in range(len(k)))
    field = sum(k[i] * rows[i : i + h, :] for i in range(len(k)))
    # Variance of the filtered field is (sum k^2)^2 for the separable kernel.
    return np.asarray(field / float((k * k).sum()))


def apply_depth_model(
    depth_true_m: npt.NDArray[np.float32],
    *,
    intrinsics: Intrinsics,
    config: D435Config,
    rng: np.random.Generator,
    shadow: npt.NDArray[np.bool_] | None = None,
    normal_cam: npt.NDArray[np.float32] | None = None,
) -> F32:
    """The depth image the D435 would report, (H, W) float32 metres, 0 = no
    data. ``shadow`` (H, W) bool from the renderer (ignored when
    ``config.shadow`` is off); ``normal_cam`` (H, W, 3) for grazing dropout.

    Random draws happen in a fixed order (noise field, then dropout), each
    drawn whether or not it is used, so switching one effect off does not
    change the others' randomness."""
    z = depth_true_m.astype(np.float64)
    h, w = z.shape
    intrinsics.check_image(z.shape)
    valid = z > 0
    noise_field = correlated_unit_noise((h, w), config.correlation_px, rng)
    dropout_draw = rng.random((h, w))
    if config.shadow and shadow is not None:
        if shadow.shape != z.shape:
            raise SynthError(f"shadow mask shape {shadow.shape} != depth shape {z.shape}")
        valid &= ~shadow
    if config.grazing_dropout and normal_cam is not None:
        u = (np.arange(w) - intrinsics.cx) / intrinsics.fx
        v = (np.arange(h) - intrinsics.cy) / intrinsics.fy
        rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((h, w))), axis=-1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        cos_inc = np.abs((rays * normal_cam).sum(axis=-1))
        valid &= cos_inc >= math.cos(math.radians(config.max_incidence_deg))
    if config.noise:
        z = z + axial_sigma_m(z, fx_px=intrinsics.fx, config=config) * noise_field
    if config.range_limits:
        valid &= (z >= config.min_range_m(intrinsics.fx)) & (z <= config.max_depth_m)
    if config.dropout_rate > 0:
        valid &= dropout_draw >= config.dropout_rate
    if config.quantize:
        z = np.round(z / config.depth_unit_m) * config.depth_unit_m
        valid &= z > 0
    return np.where(valid, z, 0.0).astype(np.float32)


def color_noise(color: F32, sigma: float, rng: np.random.Generator) -> F32:
    """Additive Gaussian pixel noise on a [0, 1] colour image."""
    return np.clip(color + sigma * rng.standard_normal(color.shape), 0.0, 1.0).astype(np.float32)
