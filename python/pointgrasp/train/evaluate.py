"""Evaluation of a handle segmenter on held-out synthetic scenes.

What, per object name and overall (the paper's Table I layout):

- **handle IoU**: pooled over every cloud of the object,
  Σ|pred ∩ gt| / Σ|pred ∪ gt| on the clouds the pipeline hands to the
  segmenter (noise, plane error and clustering included);
- **detection rate**: of the clouds whose ground truth has a usable handle
  (>= ``min_handle_points`` and >= ``min_handle_fraction`` of the cloud, the
  pipeline's own thresholds), the fraction where the prediction passes the
  same thresholds (so the pipeline would switch to handle mode);
  **false-handle rate**: of clouds with no handle point, the fraction where
  it would switch anyway;
  ``non_handle`` pools every object without a handle (simple objects,
  table/clutter clusters);
- **grasp-width error**: :func:`pointgrasp.pipeline.handle_grasp` run on
  the predicted and on the ground-truth handle points of the same cloud;
  |width(pred) − width(gt)| (median and mean, mm), the distance between the
  two handle centroids, and, for reference, |width − w_synth| where
  ``w_synth`` is the synthetic ground-truth handle width across the handle
  (from the scene's handle geometry).

Complexity: one batched inference per frame plus O(n) numpy per cloud.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np

from pointgrasp.config import PipelineConfig
from pointgrasp.pipeline import ObjectCloud, handle_grasp
from pointgrasp.segmentation import OnnxPartSegmenter
from pointgrasp.synth.meshes import PROCEDURAL_HANDLE
from pointgrasp.train.data import YCB_HANDLE, CropSet

__all__ = ["PAPER_TABLE_I", "evaluate", "format_table"]

#: Table I of the paper (handle IoU), keyed by YCB name.
PAPER_TABLE_I = {
    "overall": 0.576,
    "019_pitcher_base": 0.886,
    "025_mug": 0.727,
    "028_skillet_lid": 0.886,
    "030_fork": 0.307,
    "031_spoon": 0.259,
    "032_knife": 0.255,
    "035_power_drill": 0.861,
    "043_phillips_screwdriver": 0.424,
    "048_hammer": 0.525,
}


#: Every object name that has a handle (YCB and procedural).
HANDLE_NAMES = frozenset(YCB_HANDLE) | frozenset(PROCEDURAL_HANDLE)


class _Acc:
    def __init__(self) -> None:
        self.inter = self.union = self.clouds = 0
        self.handle_clouds = self.detected = self.negative_clouds = self.false_handles = 0
        self.width_err_m: list[float] = []
        self.centroid_err_m: list[float] = []
        self.synth_err_pred_m: list[float] = []
        self.synth_err_gt_m: list[float] = []

    def summary(self) -> dict[str, Any]:
        def stat(v: list[float]) -> dict[str, float | int | None]:
            if not v:
                return {"n": 0, "median_mm": None, "mean_mm": None}
            a = np.asarray(v) * 1e3
            return {"n": len(v), "median_mm": float(np.median(a)), "mean_mm": float(a.mean())}

        return {
            "clouds": self.clouds,
            "handle_iou": self.inter / self.union if self.union else None,
            "handle_clouds": self.handle_clouds,
            "detection_rate": self.detected / self.handle_clouds if self.handle_clouds else None,
            "negative_clouds": self.negative_clouds,
            "false_handle_rate": self.false_handles / self.negative_clouds
            if self.negative_clouds
            else None,
            "grasp_width_error": stat(self.width_err_m),
            "handle_centroid_error": stat(self.centroid_err_m),
            "width_vs_synth_pred": stat(self.synth_err_pred_m),
            "width_vs_synth_gt": stat(self.synth_err_gt_m),
        }


def _usable(mask: np.ndarray, cfg: PipelineConfig) -> bool:
    return bool(
        mask.sum() >= cfg.handle.min_handle_points and mask.mean() >= cfg.handle.min_handle_fraction
    )


def evaluate(
    model_path: str | os.PathLike[str] | None,
    data: CropSet,
    *,
    config: PipelineConfig | None = None,
    segmenter: Any = None,
) -> dict[str, Any]:
    """Metrics of the model at ``model_path`` (None = shipped) on ``data``,
    per object name plus ``overall`` (the nine YCB handle objects pooled, or
    every handle object when none of them is in ``data``) and ``all``."""
    cfg = config or PipelineConfig()
    seg = segmenter if segmenter is not None else OnnxPartSegmenter(model_path)
    accs: dict[str, _Acc] = defaultdict(_Acc)
    frames = data.frame
    order = np.argsort(frames, kind="stable")
    bounds = np.flatnonzero(np.diff(frames[order])) + 1
    for group in np.split(order, bounds):
        if len(group) == 0:
            continue
        crops = [data.crop(int(i)) for i in group]
        preds = seg.segment([ObjectCloud(p, pl) for p, _, pl in crops])
        for i, (pts, gt, plane), pred in zip(group, crops, preds):
            name = str(data.names[i])
            g = gt.astype(bool)
            pr = np.asarray(pred).astype(bool)
            for key in (name, "all"):
                a = accs[key]
                a.clouds += 1
                a.inter += int((g & pr).sum())
                a.union += int((g | pr).sum())
                if _usable(g, cfg):
                    a.handle_clouds += 1
                    a.detected += int(_usable(pr, cfg))
                elif not g.any():
                    a.negative_clouds += 1
                    a.false_handles += int(_usable(pr, cfg))
            if not (_usable(g, cfg) and _usable(pr, cfg)):
                continue
            eps, min_pts = cfg.handle.dbscan_eps_m, cfg.handle.dbscan_min_points
            least = cfg.handle.min_handle_points
            hg_p = handle_grasp(
                pts, pr, plane, eps_m=eps, min_points=min_pts, min_cluster_points=least
            )
            hg_g = handle_grasp(
                pts, g, plane, eps_m=eps, min_points=min_pts, min_cluster_points=least
            )
            if hg_p is None or hg_g is None:
                continue
            w_synth = float(data.handle_width_m[i])
            for key in (name, "all"):
                a = accs[key]
                a.width_err_m.append(abs(hg_p[2] - hg_g[2]))
                a.centroid_err_m.append(float(np.linalg.norm(hg_p[1] - hg_g[1])))
                if math.isfinite(w_synth):
                    a.synth_err_pred_m.append(abs(hg_p[2] - w_synth))
                    a.synth_err_gt_m.append(abs(hg_g[2] - w_synth))
    names = sorted(k for k in accs if k != "all")
    pool = [n for n in names if n in YCB_HANDLE] or [n for n in names if n in HANDLE_NAMES]
    out = {n: accs[n].summary() for n in names}
    out["overall"] = _pooled([accs[n] for n in pool]).summary()
    out["overall"]["objects"] = pool
    others = [n for n in names if n not in HANDLE_NAMES]
    out["non_handle"] = _pooled([accs[n] for n in others]).summary()
    out["non_handle"]["objects"] = others
    out["all"] = accs["all"].summary()
    return out


def _pooled(parts: Sequence[_Acc]) -> _Acc:
    total = _Acc()
    counters = (
        "inter",
        "union",
        "clouds",
        "handle_clouds",
        "detected",
        "negative_clouds",
        "false_handles",
    )
    lists = ("width_err_m", "centroid_err_m", "synth_err_pred_m", "synth_err_gt_m")
    for a in parts:
        for f in counters:
            setattr(total, f, getattr(total, f) + getattr(a, f))
        for f in lists:
            getattr(total, f).extend(getattr(a, f))
    return total


_DISPLAY = {
    "028_skillet_lid": "Skillet lid",
    "019_pitcher_base": "Pitcher base",
    "025_mug": "Mug",
    "035_power_drill": "Power drill",
    "048_hammer": "Hammer",
    "043_phillips_screwdriver": "Phillips screwdriver",
    "030_fork": "Fork",
    "031_spoon": "Spoon",
    "032_knife": "Knife",
}


def _f(v: Any, fmt: str = "{:.3f}") -> str:
    return "—" if v is None else fmt.format(v)


def format_table(
    metrics: dict[str, Any], *, rows: Sequence[str] | None = None, title: str = ""
) -> str:
    """A markdown table: object, clouds, handle IoU (ours / paper), detection
    rate, false-handle rate, median grasp-width error (mm)."""
    if rows is None:
        ycb = [n for n in YCB_HANDLE if n in metrics]
        rows = ["overall", *(ycb or sorted(n for n in metrics if n in HANDLE_NAMES)), "non_handle"]
    lines = [f"**{title}**", ""] if title else []
    lines += [
        "| object | clouds | handle IoU | paper IoU | detection rate | false-handle rate | width err median (mm) | centroid err median (mm) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        m = metrics.get(r)
        if m is None:
            continue
        label = {
            "overall": "handle (overall)",
            "non_handle": "no handle (simple objects, table)",
        }.get(r, _DISPLAY.get(r, r))
        paper = (
            PAPER_TABLE_I.get(r)
            if (r != "overall" or any(n in YCB_HANDLE for n in metrics))
            else None
        )
        lines.append(
            f"| {label} | {m['clouds']} | {_f(None if r == 'non_handle' else m['handle_iou'])} | {_f(paper)} | {_f(m['detection_rate'])} | "
            f"{_f(m['false_handle_rate'])} | {_f(m['grasp_width_error']['median_mm'], '{:.1f}')} | "
            f"{_f(m['handle_centroid_error']['median_mm'], '{:.1f}')} |"
        )
    return "\n".join(lines)
