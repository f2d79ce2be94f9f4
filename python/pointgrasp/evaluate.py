"""``pointgrasp eval``: detections (JSONL) against synthetic ground truth.

Matching: a detection belongs to the ground-truth instance seen at its centroid's
pixel (majority of the label image in a 7x7 window; labels are ``instance * 4 +
part``), falling back to the nearest footprint centre within 4 cm.

Metrics (per object name and per camera-distance band, the layout of the paper's
Fig. 6):

- recall: matched / ground-truth objects with at least ``min_visible_px`` depth pixels
  that are not cut by the image border; precision: matched / detections;
- grasp-width error: predicted width minus the true width *along the predicted axis
  through the predicted grasp centre*: the extent of the object mesh's cross-section
  by the vertical plane along that line (a banana's or a hammer handle's local
  thickness; YCB meshes from ``../shared/ycb``, procedural ones rebuilt from the
  recorded ``params``), or, when the mesh cannot be had, the chord of the footprint
  (convex hull of the vertical projection) — RMSE, mean and std, in cm;
- grasp-point distance to the true surface: horizontal distance of each grasp point to
  the footprint boundary, cm;
- axis angle to the table: asin |axis · n|, degrees.

Handle objects additionally get the width error against the handle's own width
(``handle.width_m``) when the detection is in handle mode.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["Match", "add_parser", "chord_length", "evaluate"]

DISTANCE_BANDS_M = [(0.0, 0.3), (0.3, 0.4), (0.4, 0.5), (0.5, 0.6), (0.6, 10.0)]


def chord_length(
    polygon_xy: npt.ArrayLike, point_xy: npt.ArrayLike, direction_xy: npt.ArrayLike
) -> float:
    """Length of the intersection of the line ``point + t * direction`` with a convex
    polygon (counter-clockwise or not); 0 if the line misses it."""
    poly = np.asarray(polygon_xy, dtype=np.float64)
    p = np.asarray(point_xy, dtype=np.float64)
    d = np.asarray(direction_xy, dtype=np.float64)
    d = d / np.linalg.norm(d)
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    if area < 0:
        poly = poly[::-1]
    t0, t1 = -np.inf, np.inf
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        e = b - a
        inward = np.array([-e[1], e[0]])  # left normal of a CCW edge
        num = inward @ (p - a)  # >= 0 inside
        den = inward @ d
        if abs(den) < 1e-15:
            if num < 0:
                return 0.0
            continue
        t = -num / den
        if den > 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
    return float(max(0.0, t1 - t0))


def _on_clutter(
    obj: dict[str, Any], clutter: list[dict[str, Any]], wfc: npt.NDArray[np.float64]
) -> bool:
    """Whether a detection's centroid lies over a clutter box (``pointgrasp synth``'s
    trays: ``centre_m`` and ``size_m``, axis-aligned in the world frame)."""
    c = wfc[:3, :3] @ np.asarray(obj["centroid"], dtype=np.float64) + wfc[:3, 3]
    for item in clutter:
        if "centre_m" in item and "size_m" in item:
            lo = np.asarray(item["centre_m"][:2]) - np.asarray(item["size_m"][:2]) / 2 - 0.01
            hi = np.asarray(item["centre_m"][:2]) + np.asarray(item["size_m"][:2]) / 2 + 0.01
            if np.all(c[:2] >= lo) and np.all(c[:2] <= hi):
                return True
    return False


def _distance_to_polygon(poly: npt.NDArray[np.float64], p: npt.NDArray[np.float64]) -> float:
    best = math.inf
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        e = b - a
        t = float(np.clip((p - a) @ e / max(e @ e, 1e-18), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(a + t * e - p)))
    return best


@dataclass
class Match:
    frame: str
    name: str
    category: str
    distance_m: float
    width_m: float
    true_width_m: float
    point_to_surface_m: float
    axis_angle_deg: float
    mode: str
    shape: str
    handle_width_error_m: float | None = None


@dataclass
class Report:
    matches: list[Match] = field(default_factory=list)
    gt_counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    found_counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    detections: int = 0
    false_positives: int = 0
    truncated: int = 0
    clutter_detections: int = 0
    false_positive_details: list[tuple[str, str, list[float], int]] = field(default_factory=list)
    #: Per handle-object name: [handle pixels in both, in either] over the detected
    #: object's pixels (``--masks``), pooled over detections like the paper's Table I.
    handle_pixels: dict[str, list[int]] = field(default_factory=lambda: defaultdict(lambda: [0, 0]))

    def summary(self) -> dict[str, Any]:
        rows: dict[str, Any] = {}
        names = sorted(set(self.gt_counts) | {m.name for m in self.matches})
        for key in [*names, "ALL"]:
            ms = [m for m in self.matches if key in ("ALL", m.name)]
            gt = sum(self.gt_counts.values()) if key == "ALL" else self.gt_counts.get(key, 0)
            found = (
                sum(self.found_counts.values()) if key == "ALL" else self.found_counts.get(key, 0)
            )
            rows[key] = _stats(ms) | {"recall": found / gt if gt else None, "n_gt": gt}
            hp = [v for k, v in self.handle_pixels.items() if key in ("ALL", k)]
            if hp and sum(u for _, u in hp):
                rows[key]["handle_iou"] = sum(i for i, _ in hp) / sum(u for _, u in hp)
        bands = {}
        for lo, hi in DISTANCE_BANDS_M:
            ms = [m for m in self.matches if lo <= m.distance_m < hi]
            if ms:
                bands[f"{lo:.1f}-{hi:.1f} m" if hi < 10 else f">{lo:.1f} m"] = _stats(ms)
        precision = (
            (self.detections - self.false_positives) / self.detections if self.detections else None
        )
        return {
            "per_object": rows,
            "per_distance": bands,
            "precision": precision,
            "detections": self.detections,
        }


def _stats(ms: list[Match]) -> dict[str, Any]:
    if not ms:
        return {"n": 0}
    err = np.array([m.width_m - m.true_width_m for m in ms])
    out: dict[str, Any] = {
        "n": len(ms),
        "width_rmse_cm": float(np.sqrt(np.mean(err**2)) * 100),
        "width_mean_cm": float(err.mean() * 100),
        "width_std_cm": float(err.std() * 100),
        "point_to_surface_cm": float(np.mean([m.point_to_surface_m for m in ms]) * 100),
        "axis_angle_deg": float(np.mean([m.axis_angle_deg for m in ms])),
        "true_width_cm": float(np.mean([m.true_width_m for m in ms]) * 100),
    }
    he = [m.handle_width_error_m for m in ms if m.handle_width_error_m is not None]
    if he:
        out["handle_width_rmse_cm"] = float(np.sqrt(np.mean(np.square(he))) * 100)
        out["handle_mode_rate"] = float(np.mean([m.mode == "handle" for m in ms]))
    return out


def _load_gt(root: Path) -> dict[str, Any]:
    path = root / "groundtruth.json"
    if not path.is_file():
        raise FileNotFoundError(f"{root}: no groundtruth.json (made by `pointgrasp synth`)")
    return json.loads(path.read_text())


def evaluate(
    dataset: Path, results: Path, *, min_visible_px: int = 300, masks: Path | None = None
) -> Report:
    """Score ``results`` (detect JSONL) against ``dataset``'s ground truth.
    ``masks``: ``detect --masks`` label images, for the handle IoU of every
    matched handle object (its predicted handle pixels against the true ones,
    both within the pixels the detection covers)."""
    from pointgrasp.io import Intrinsics, read_depth_png

    gt = _load_gt(dataset)
    intr = Intrinsics.from_open3d_json(dataset / "camera_intrinsic.json")
    static = {o["instance_id"]: o for o in gt["objects"]}
    frames = {f["stem"]: f for f in gt["frames"]}
    report = Report()
    border = 10
    for number, line in enumerate(results.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        det = _detection_line(results, number, line)
        fr = frames.get(det["frame"])
        if fr is None:
            continue
        labels = read_depth_png(dataset / "labels" / f"{det['frame']}.png")
        inst_img = labels // 4
        pred_id = pred_handle = None
        if masks is not None and (masks / f"{det['frame']}.png").is_file():
            pred = read_depth_png(masks / f"{det['frame']}.png")
            pred_id, pred_handle = pred // 4, pred % 4 == 1
        wfc = np.asarray(fr["world_from_camera"], dtype=np.float64)
        cam_pos = wfc[:3, 3]
        eligible = set()
        for o in fr["objects"]:
            iid = o["instance_id"]
            ys, xs = np.nonzero(inst_img == iid)
            cut = len(xs) > 0 and (
                xs.min() < border
                or ys.min() < border
                or xs.max() >= intr.width - border
                or ys.max() >= intr.height - border
            )
            if o.get("depth_px", o.get("visible_px", 0)) >= min_visible_px and not cut:
                eligible.add(iid)
                report.gt_counts[static[iid]["name"]] += 1
        matched: set[int] = set()
        for obj in det["objects"]:
            report.detections += 1
            iid = _match(obj, inst_img, intr, fr, wfc)
            if iid is None and _on_clutter(obj, gt.get("clutter", []), wfc):
                report.clutter_detections += 1  # a real box on the table (a tray), not an error
                continue
            if iid is None or iid in matched:
                report.false_positives += 1
                report.false_positive_details.append(
                    (
                        det["frame"],
                        "duplicate" if iid is not None else "no object",
                        obj["centroid"],
                        obj["n_points"],
                    )
                )
                continue
            matched.add(iid)
            if iid not in eligible:
                continue
            if obj.get("truncated"):
                # Flagged as cut: found (counts for recall), but its width is only a
                # lower bound, so it is reported apart instead of scored.
                report.found_counts[static[iid]["name"]] += 1
                report.truncated += 1
                continue
            report.found_counts[static[iid]["name"]] += 1
            report.matches.append(_score(obj, static[iid], wfc, cam_pos, det["frame"]))
            if pred_id is not None and static[iid].get("handle_world") is not None:
                mine = pred_id == int(obj["id"]) + 1
                said = mine & pred_handle
                true = mine & (labels == iid * 4 + 1)
                counts = report.handle_pixels[static[iid]["name"]]
                counts[0] += int((said & true).sum())
                counts[1] += int((said | true).sum())
    return report


def _match(
    obj: dict[str, Any],
    inst_img: npt.NDArray[np.uint16],
    intr: Any,
    fr: dict[str, Any],
    wfc: npt.NDArray[np.float64],
) -> int | None:
    c = np.asarray(obj["centroid"], dtype=np.float64)
    if c[2] > 1e-6:
        u = round(float(c[0] / c[2] * intr.fx + intr.cx))
        v = round(float(c[1] / c[2] * intr.fy + intr.cy))
        win = inst_img[max(v - 3, 0) : v + 4, max(u - 3, 0) : u + 4].ravel()
        win = win[win > 0]
        if len(win):
            vals, counts = np.unique(win, return_counts=True)
            return int(vals[np.argmax(counts)])
    # Fallback: nearest footprint centre (camera frame) within 4 cm of the grasp centre.
    g = np.mean(np.asarray(obj["grasp_points"], dtype=np.float64), axis=0)
    best = None
    for o in fr["objects"]:
        d = float(np.linalg.norm(np.asarray(o["footprint"]["centre_m"]) - g))
        if d < 0.04 + 0.5 * float(np.max(o["footprint"]["extent_m"])) and (
            best is None or d < best[0]
        ):
            best = (d, o["instance_id"])
    return best[1] if best else None


_MESHES: dict[str, Any] = {}


def _object_mesh(static: dict[str, Any]) -> Any:
    """The object's mesh in its own frame, cached: a YCB mesh by name, a procedural
    one rebuilt by its constructor from the recorded ``params`` (every geometric
    dimension is there; rounded to 1 µm in the file); None when neither works."""
    source, name = static.get("source"), str(static["name"])
    if source == "ycb":
        key = name
    elif source == "procedural":
        key = json.dumps([name, static.get("params", {})], sort_keys=True)
    else:
        return None
    if key not in _MESHES:
        try:
            if source == "ycb":
                from pointgrasp.synth import load_ycb

                _MESHES[key] = load_ycb(name).mesh
            else:
                from pointgrasp.synth import meshes

                known = name in (*meshes.PROCEDURAL_SIMPLE, *meshes.PROCEDURAL_HANDLE)
                _MESHES[key] = (
                    getattr(meshes, name)(**static.get("params", {})).mesh if known else None
                )
        except (ValueError, OSError, TypeError):
            _MESHES[key] = None
    return _MESHES[key]


def _world_mesh(
    static: dict[str, Any],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32]] | None:
    """The object's mesh in the world frame; None when it cannot be had (a YCB mesh
    not on this machine, an unknown source) or does not land on the recorded
    footprint (then the footprint hull's chord is the fallback)."""
    m = _object_mesh(static)
    if m is None:
        return None
    wfo = np.asarray(static["world_from_object"], dtype=np.float64)
    v = np.asarray(m.vertices_m, dtype=np.float64) @ wfo[:3, :3].T + wfo[:3, 3]
    hull = np.asarray(static["footprint_hull_world"], dtype=np.float64)
    if np.any(np.abs(v[:, :2].min(axis=0) - hull.min(axis=0)) > 2e-3) or np.any(
        np.abs(v[:, :2].max(axis=0) - hull.max(axis=0)) > 2e-3
    ):
        return None
    return v, np.asarray(m.triangles, dtype=np.uint32)


def _score(
    obj: dict[str, Any],
    static: dict[str, Any],
    wfc: npt.NDArray[np.float64],
    cam_pos: npt.NDArray[np.float64],
    frame: str,
) -> Match:
    r, t = wfc[:3, :3], wfc[:3, 3]
    gp_w = np.asarray(obj["grasp_points"], dtype=np.float64) @ r.T + t
    axis_w = r @ np.asarray(obj["axis"], dtype=np.float64)
    centre_w = gp_w.mean(axis=0)
    poly = np.asarray(static["footprint_hull_world"], dtype=np.float64)
    axis_xy = axis_w[:2] / max(float(np.linalg.norm(axis_w[:2])), 1e-12)
    mesh = _world_mesh(static)
    if mesh is not None:
        # The mesh's own cross-section along the grasp line: right for a banana
        # or a hammer, whose footprint hulls are much wider than they are.
        from pointgrasp.synth.geometry import _slice_extent

        true_w = _slice_extent(mesh[0], mesh[1], centre_w[:2], axis_xy)
    else:
        true_w = chord_length(poly, centre_w[:2], axis_xy)
    surf = float(np.mean([_distance_to_polygon(poly, p[:2]) for p in gp_w]))
    angle = math.degrees(
        math.asin(min(1.0, abs(float(axis_w[2])) / max(float(np.linalg.norm(axis_w)), 1e-12)))
    )
    handle_err = None
    if static.get("handle_world") is not None and obj["mode"] == "handle":
        handle_err = float(obj["width"]) - float(static["handle_world"]["width_m"])
    fp_centre = np.asarray(static["footprint_world"]["centre_m"], dtype=np.float64)
    return Match(
        frame=frame,
        name=str(static["name"]),
        category=str(static["category"]),
        distance_m=float(np.linalg.norm(fp_centre - cam_pos)),
        width_m=float(obj["width"]),
        true_width_m=true_w,
        point_to_surface_m=surf,
        axis_angle_deg=angle,
        mode=str(obj["mode"]),
        shape=str(obj["shape"]),
        handle_width_error_m=handle_err,
    )


def merge(reports: list[Report]) -> Report:
    out = Report()
    for r in reports:
        out.matches += r.matches
        for k, v in r.gt_counts.items():
            out.gt_counts[k] += v
        for k, v in r.found_counts.items():
            out.found_counts[k] += v
        out.detections += r.detections
        out.false_positives += r.false_positives
        out.truncated += r.truncated
        out.clutter_detections += r.clutter_detections
        out.false_positive_details += r.false_positive_details
        for k, (i, u) in r.handle_pixels.items():
            out.handle_pixels[k][0] += i
            out.handle_pixels[k][1] += u
    return out


def print_report(summary: dict[str, Any], console: Any) -> None:
    from rich.table import Table

    def fmt(v: Any, nd: int = 2) -> str:
        return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))

    t = Table(title="per object")
    for col in (
        "object",
        "n",
        "recall",
        "RMSE cm",
        "mean cm",
        "std cm",
        "pt→surf cm",
        "axis°",
        "true cm",
    ):
        t.add_column(col, justify="right" if col != "object" else "left")
    for name, s in summary["per_object"].items():
        t.add_row(
            name,
            fmt(s.get("n")),
            fmt(s.get("recall"), 3),
            fmt(s.get("width_rmse_cm")),
            fmt(s.get("width_mean_cm")),
            fmt(s.get("width_std_cm")),
            fmt(s.get("point_to_surface_cm")),
            fmt(s.get("axis_angle_deg"), 1),
            fmt(s.get("true_width_cm")),
        )
    console.print(t)
    handles = {k: v for k, v in summary["per_object"].items() if "handle_iou" in v}
    if handles:
        t = Table(title="handle objects (paper Table I)")
        for col in ("object", "handle IoU", "handle mode rate", "handle width RMSE cm"):
            t.add_column(col, justify="right" if col != "object" else "left")
        for name, s in handles.items():
            t.add_row(
                name,
                fmt(s["handle_iou"], 3),
                fmt(s.get("handle_mode_rate"), 3),
                fmt(s.get("handle_width_rmse_cm")),
            )
        console.print(t)
    t = Table(title="per distance")
    for col in ("distance", "n", "RMSE cm", "mean cm", "std cm"):
        t.add_column(col)
    for band, s in summary["per_distance"].items():
        t.add_row(
            band,
            fmt(s["n"]),
            fmt(s["width_rmse_cm"]),
            fmt(s["width_mean_cm"]),
            fmt(s["width_std_cm"]),
        )
    console.print(t)
    console.print(
        f"precision {fmt(summary['precision'], 3)} over {summary['detections']} detections"
    )


def write_report(report: Report, summary: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    with (out / "matches.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "frame",
                "name",
                "category",
                "distance_m",
                "width_m",
                "true_width_m",
                "error_m",
                "point_to_surface_m",
                "axis_angle_deg",
                "mode",
                "shape",
            ]
        )
        for m in report.matches:
            w.writerow(
                [
                    m.frame,
                    m.name,
                    m.category,
                    f"{m.distance_m:.4f}",
                    f"{m.width_m:.5f}",
                    f"{m.true_width_m:.5f}",
                    f"{m.width_m - m.true_width_m:.5f}",
                    f"{m.point_to_surface_m:.5f}",
                    f"{m.axis_angle_deg:.2f}",
                    m.mode,
                    m.shape,
                ]
            )
    with (out / "false_positives.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "reason", "centroid", "n_points"])
        w.writerows(report.false_positive_details)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    names = [k for k in summary["per_object"] if k != "ALL" and summary["per_object"][k].get("n")]
    fig, ax = plt.subplots(figsize=(max(6, len(names) * 0.8), 4))
    rmse = [summary["per_object"][n]["width_rmse_cm"] for n in names]
    std = [summary["per_object"][n]["width_std_cm"] for n in names]
    ax.bar(names, rmse, yerr=std, capsize=4, color="#4c72b0")
    ax.set_ylabel("grasp-width RMSE (cm)")
    ax.set_title("Grasp-width error per object (Fig. 6 layout)")
    ax.tick_params(axis="x", rotation=45)
    fig.tight_layout()
    fig.savefig(out / "rmse_per_object.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(
        [m.distance_m for m in report.matches],
        [(m.width_m - m.true_width_m) * 100 for m in report.matches],
        s=8,
    )
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("camera distance (m)")
    ax.set_ylabel("width error (cm)")
    fig.tight_layout()
    fig.savefig(out / "error_vs_distance.png", dpi=120)
    plt.close(fig)


class ResultsError(ValueError):
    """A results file that is not ``pointgrasp detect`` output (names file and line)."""


def _detection_line(path: Path, number: int, line: str) -> dict[str, Any]:
    """One JSONL line of ``pointgrasp detect`` output, checked for what scoring reads."""
    try:
        det = json.loads(line)
    except json.JSONDecodeError as e:
        raise ResultsError(f"{path}:{number}: not JSON ({e.msg})") from e
    if not isinstance(det, dict) or not isinstance(det.get("frame"), str):
        raise ResultsError(f"{path}:{number}: no 'frame' (not `pointgrasp detect` output)")
    if not isinstance(det.get("objects"), list):
        raise ResultsError(f"{path}:{number}: no 'objects' list (not `pointgrasp detect` output)")
    return det


class DatasetError(ValueError):
    """A dataset folder whose ``dataset.json`` does not describe its scenes."""


def _datasets(root: Path) -> list[Path]:
    """The scene folders to score: ``root`` itself if it is a scene, else
    the scenes its ``dataset.json`` lists (``pointgrasp synth``'s index, so
    a stray folder left beside the dataset is not scored as part of it),
    else every sub-folder with a ``groundtruth.json`` (hidden ones, a writer's
    work in progress, excepted). Raises
    :class:`DatasetError` for an unreadable index or a listed scene that is
    missing."""
    if (root / "groundtruth.json").is_file():
        return [root]
    if not root.is_dir():
        return []
    index_path = root / "dataset.json"
    if not index_path.is_file():
        # Hidden folders are a writer's work in progress or leftovers, not scenes.
        return sorted(
            p
            for p in root.iterdir()
            if not p.name.startswith(".") and (p / "groundtruth.json").is_file()
        )
    try:
        index = json.loads(index_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{index_path}: cannot read ({e})") from e
    names = index.get("scenes") if isinstance(index, dict) else None
    # Only plain child names: the index must not point outside the dataset.
    if not isinstance(names, list) or not all(
        isinstance(n, str) and n and Path(n).name == n and n not in (".", "..") for n in names
    ):
        raise DatasetError(f"{index_path}: no 'scenes' list of scene folder names")
    missing = [n for n in names if not (root / n / "groundtruth.json").is_file()]
    if missing:
        raise DatasetError(
            f"{index_path} lists {', '.join(missing[:3])}{'...' if len(missing) > 3 else ''}"
            f" but {'it has' if len(missing) == 1 else 'they have'} no groundtruth.json"
        )
    return [root / n for n in names]


def _run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape

    console = Console()
    try:
        roots = _datasets(args.dataset)
    except DatasetError as e:
        console.print(f"[red]error:[/] {escape(str(e))}")
        return 2
    if not roots:
        console.print(
            f"[red]error:[/] {args.dataset}: no groundtruth.json (made by `pointgrasp synth`)"
        )
        return 2
    results = args.results
    if results.is_file() and len(roots) > 1:
        # Frame stems repeat in every scene: one file would be scored against all.
        console.print(
            f"[red]error:[/] {args.dataset} holds {len(roots)} scenes: --results must be a "
            f"folder of <scene>.jsonl, not one file"
        )
        return 2
    if args.masks and not args.masks.is_dir():
        console.print(f"[red]error:[/] --masks {args.masks}: no such folder")
        return 2
    reports = []
    for root in roots:
        res = results if results.is_file() else results / f"{root.name}.jsonl"
        if not res.is_file():
            console.print(f"[red]error:[/] no results file {res}")
            return 2
        masks = None
        if args.masks:
            masks = args.masks / root.name if (args.masks / root.name).is_dir() else args.masks
        try:
            reports.append(evaluate(root, res, min_visible_px=args.min_visible_px, masks=masks))
        except ResultsError as e:
            console.print(f"[red]error:[/] {escape(str(e))}")
            return 2
    report = merge(reports)
    summary = report.summary()
    print_report(summary, console)
    if args.report:
        write_report(report, summary, args.report)
        console.print(f"report written to {args.report}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="score detect results against synthetic ground truth")
    p.add_argument(
        "dataset", type=Path, help="a `pointgrasp synth` scene folder (or a folder of them)"
    )
    p.add_argument(
        "--results", type=Path, required=True, help="detect JSONL (or a folder of <scene>.jsonl)"
    )
    p.add_argument("--report", type=Path, help="write summary.json, matches.csv and plots here")
    p.add_argument("--min-visible-px", type=int, default=300)
    p.add_argument(
        "--masks",
        type=Path,
        help="`detect --masks` folder (or a folder of <scene>/ folders): adds the handle IoU",
    )
    p.set_defaults(func=_run)
