"""Handle segmentation time per frame: every object of a frame, one call.

Renders ``--frames`` held-out synthetic frames (the ``test_ycb`` split of
:mod:`pointgrasp.train.data`: 1-4 objects, at least one YCB handle object,
D435 noise), runs the real pipeline to get the object clouds it hands to the
segmenter (full resolution, no point cap), then times
``OnnxPartSegmenter.segment`` on each frame's clouds ``--repeat`` times and
reports the median / p90 / max per frame, split into preprocessing (table
frame, resampling, Rust FPS / ball query / 3-NN), ONNX Runtime, and label
mapping. onnxruntime runs with 2 intra-op threads, 1 inter-op.

Run: ``nice -n 10 .venv/bin/python benches/segmentation.py [--model PATH]``.
The machine's load average is printed: on a shared machine the numbers are
upper bounds.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pointgrasp import _core
from pointgrasp.config import PipelineConfig
from pointgrasp.io import Intrinsics
from pointgrasp.pipeline import ObjectCloud
from pointgrasp.segmentation import OnnxPartSegmenter, _levels, _sampled_local


def pointgrasp_threads() -> int:
    import pointgrasp

    return pointgrasp.get_num_threads()


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--model", default=None)
    ap.add_argument(
        "--rust-threads",
        type=int,
        default=None,
        help="pointgrasp.set_num_threads for the Rust index code (default: all cores)",
    )
    args = ap.parse_args()

    from pointgrasp.train.data import render_split_frame

    cfg = PipelineConfig()
    cfg.handle.mode = "auto"
    intr = Intrinsics.d435()
    frames = []
    for i in range(args.frames):
        crops = render_split_frame("test_ycb", 10_000 + i, intr, cfg)
        if crops:
            frames.append([ObjectCloud(c.points, c.plane) for c in crops])
    if args.rust_threads:
        import pointgrasp

        pointgrasp.set_num_threads(args.rust_threads)
    seg = OnnxPartSegmenter(args.model).load()
    assert seg.arch is not None
    for objs in frames[:2]:
        seg.segment(objs)  # warm-up
    total, prep, ort_ms, counts, points, best = [], [], [], [], [], []
    for objs in frames:
        counts.append(len(objs))
        points.append(sum(len(o.points) for o in objs))
        mine = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            seg.segment(objs)
            t1 = time.perf_counter()
            # The same steps as segment(): per-object frame + resampling, one
            # Rust call for every index of the batch, one onnxruntime run.
            ls = [_sampled_local(o.points, o.plane, seg.arch) for o in objs]
            xyz = np.ascontiguousarray(np.stack([x for _, x in ls]))
            feed = {"points": xyz, **_core.pointnet_indices(xyz, _levels(seg.arch))}
            t2 = time.perf_counter()
            seg._session.run(["logits"], feed)
            t3 = time.perf_counter()
            total.append((t1 - t0) * 1e3)
            mine.append((t1 - t0) * 1e3)
            prep.append((t2 - t1) * 1e3)
            ort_ms.append((t3 - t2) * 1e3)
        best.append(min(mine))

    def row(name: str, v: list[float]) -> str:
        a = np.asarray(v)
        return f"| {name} | {np.median(a):.1f} | {np.percentile(a, 90):.1f} | {a.max():.1f} |"

    print(f"{len(frames)} frames, objects per frame {min(counts)}-{max(counts)} (mean {np.mean(counts):.1f}), "
          f"points per frame {min(points)}-{max(points)} (mean {np.mean(points):.0f}); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"Rust threads {pointgrasp_threads()}, onnxruntime intra-op {seg.intra_op_threads}")  # fmt: skip
    print("| per frame (ms) | median | p90 | max |\n|---|---:|---:|---:|")
    print(row("segment() total", total))
    print(row("segment() total, best of the repeats per frame", best))
    print(row("  preprocessing + indices", prep))
    print(row("  onnxruntime run", ort_ms))
    rest = np.asarray(total) - np.asarray(prep) - np.asarray(ort_ms)
    print(row("  label mapping + rest (total - the two)", list(rest)))


if __name__ == "__main__":
    main()
