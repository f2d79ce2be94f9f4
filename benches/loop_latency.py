"""The live loop's speed: frames per second of the whole loop (pipeline + intent +
glove I/O) on a synthetic 848x480 approach sequence, and the latency from the
arrival of the frame that completes the dwell to the GRASP frame being written to
the (simulated, pty) glove port.

Run: ``.venv/bin/python benches/loop_latency.py [--scenes 3] [--frames 120]``.
Targets (issue 5): latency < 10 ms; loop >= 30 fps on this 2-core machine. Also
prints the CPU time of an intent update (a small share of a 33 ms frame).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import pointgrasp
from pointgrasp.intent import IntentConfig, IntentDetector
from pointgrasp.pipeline import Pipeline
from pointgrasp.run import _open_glove, run_loop
from pointgrasp.sources import open_source
from pointgrasp.synth import DatasetSpec, generate_dataset


class TimedIntent(IntentDetector):
    """The intent detector, recording the CPU time of each update."""

    def __init__(self, config: IntentConfig) -> None:
        super().__init__(config)
        self.update_ms: list[float] = []

    def update(self, result, t_s, gravity=None):  # type: ignore[no-untyped-def]
        t0 = time.thread_time()
        events = super().update(result, t_s, gravity)
        self.update_ms.append((time.thread_time() - t0) * 1e3)
        return events


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument(
        "--threads", type=int, default=1, help="core threads (default 1, as `pointgrasp run`)"
    )
    args = ap.parse_args()
    pointgrasp.set_num_threads(args.threads)
    from rich.console import Console

    console = Console(stderr=True)
    latencies, fps, grasps, update_ms = [], [], 0, []
    with tempfile.TemporaryDirectory() as tmp:
        spec = DatasetSpec(
            scenes=args.scenes,
            seed=41,
            objects="procedural",
            sequence="approach",
            frames=args.frames,
            n_objects=3,
        )
        generate_dataset(Path(tmp), spec)
        for scene in sorted(p for p in Path(tmp).iterdir() if (p / "depth").is_dir()):
            intent = TimedIntent(IntentConfig())
            glove_ctx = _open_glove("sim", console, intent.config)
            with open_source(str(scene)) as source, glove_ctx as glove:
                stats = run_loop(source, glove, pipeline=Pipeline(), intent=intent)
            update_ms += intent.update_ms
            latencies += stats.grasp_latency_ms
            fps.append(stats.fps)
            grasps += stats.grasps
    print(f"848x480, {args.threads} threads, {args.scenes} approach sequences, {grasps} grasps")
    print(f"loop fps (processing, median over sequences): {statistics.median(fps):.1f}")
    print(
        f"intent update (CPU time, {len(update_ms)} frames): median "
        f"{statistics.median(update_ms):.3f} ms, max {max(update_ms):.3f} ms"
    )
    if latencies:
        print(
            f"dwell-completing frame -> GRASP written: median {statistics.median(latencies):.2f} ms, max {max(latencies):.2f} ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
