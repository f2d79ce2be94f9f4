"""Does a second thread help ``Pipeline.process``? Times the pipeline on the
848x480 bench scenes (3-6 objects, D435 noise) with 1 and with 2 core threads,
in turns in one process (so both see the same state of the machine), and
splits each frame's time by core call (cProfile's totals for the extension's
functions).

A core call that is slower on 2 threads than on 1 pays the thread pool's
hand-off without a parallel loop to earn it back; pg-py runs such calls on the
calling thread (``run_serial``). Results do not depend on the thread count.

Run: ``.venv/bin/python benches/pipeline_threads.py [--frames 8] [--repeat 6] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import pointgrasp
import synthetic_frame as sf
from pointgrasp.io import Intrinsics
from pointgrasp.pipeline import Pipeline

THREADS = (1, 2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    if min(args.frames, args.repeat, args.rounds) < 1:
        ap.error("--frames, --repeat and --rounds must be >= 1")
    frames = [
        sf.render(
            848,
            480,
            seed=s,
            objects=sf.random_objects(s, n_boxes=2 + s % 2, n_spheres=1 + s % 3),
        )
        for s in range(args.frames)
    ]
    cam = frames[0].camera
    intr = Intrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    pipe = Pipeline()
    per_frame: dict[int, list[float]] = {n: [] for n in THREADS}
    # calls[name][threads]: ms per frame in each round
    calls: dict[str, dict[int, list[float]]] = {}
    n_frames = args.frames * args.repeat
    for _ in range(args.rounds):
        for n in THREADS:
            pointgrasp.set_num_threads(n)
            for f in frames:  # warm-up: the new pool, the allocator
                pipe.process(f.depth, intr)
            profile = cProfile.Profile()
            times = []
            for _ in range(args.repeat):
                for f in frames:
                    t = time.perf_counter()
                    profile.enable()
                    pipe.process(f.depth, intr)
                    profile.disable()
                    times.append((time.perf_counter() - t) * 1e3)
            per_frame[n].append(statistics.median(times))
            for (file, _, name), (_, _, tottime, _, _) in pstats.Stats(profile).stats.items():
                if file == "~" and "pointgrasp._core." in name:
                    short = name.split("pointgrasp._core.")[1].rstrip(">")
                    calls.setdefault(short, {}).setdefault(n, []).append(tottime / n_frames * 1e3)
    print(f"848x480, {args.frames} frames x {args.repeat}, {args.rounds} rounds of 1 and 2 threads")
    print("(cProfile adds a little to every call; compare the columns, not with other benches)")
    head = "".join(f"{f'{n} thr':>16}" for n in THREADS)
    print(f"{'ms per frame':28}{head}")
    by_cost = sorted(calls.items(), key=lambda kv: -statistics.median(kv[1].get(1, [0.0])))
    rows = [("Pipeline.process (median)", per_frame), *by_cost]
    for name, by_n in rows:
        cells = "".join(f"{' / '.join(f'{v:.2f}' for v in by_n.get(n, [])):>16}" for n in THREADS)
        print(f"{name[:28]:28}{cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
