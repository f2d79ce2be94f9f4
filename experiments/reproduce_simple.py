"""Reproduce the paper's Fig. 6 on synthetic data: the nine simple YCB objects
(banana, strawberry, apple, orange, large marker, mini soccer ball, tennis ball,
Lego Duplo, foam brick), rendered by ``pointgrasp synth`` with the D435 noise model
along approach trajectories (camera 0.6 → 0.15 m), detected with the default
pipeline and scored by ``pointgrasp eval``; frames with the target beyond
0.25–0.55 m still count in the per-distance table.

Run: ``.venv/bin/python experiments/reproduce_simple.py --scenes 18 --frames 12 --out out/repro``
(about 3 minutes here). Writes ``OUT/report/`` (summary.json, matches.csv, plots) and
prints our table beside the paper's RMSE.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from pointgrasp.evaluate import evaluate, merge, print_report, write_report
from pointgrasp.io import open_dataset
from pointgrasp.pipeline import Pipeline
from pointgrasp.synth import DatasetSpec, generate_dataset

SIMPLE = (
    "011_banana",
    "012_strawberry",
    "013_apple",
    "017_orange",
    "040_large_marker",
    "053_mini_soccer_ball",
    "056_tennis_ball",
    "073-a_lego_duplo",
    "061_foam_brick",
)
#: The paper's Fig. 6 (read off the bar chart; the text gives < 1 cm for the regular
#: objects, < 1.4 cm banana, < 0.8 cm strawberry; mean 0.8 ± 0.39 cm).
PAPER_MEAN_RMSE_CM = 0.8
PAPER_STD_CM = 0.39


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/repro_simple"))
    ap.add_argument("--scenes", type=int, default=18)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--skip-render", action="store_true")
    args = ap.parse_args()
    console = Console()
    data = args.out / "data"
    if not args.skip_render:
        # Three objects a scene, the list rotated so each object appears in a third
        # of the scenes, next to different neighbours.
        for k in range(args.scenes):
            names = tuple(SIMPLE[(3 * k + i) % len(SIMPLE)] for i in range(3))
            spec = DatasetSpec(
                scenes=1,
                seed=args.seed + k,
                objects=names,
                n_objects=3,
                sequence="approach",
                frames=args.frames,
            )
            generate_dataset(data / f"{k:03d}", spec, overwrite=True)
    pipe = Pipeline()
    reports = []
    for scene in sorted(p for p in data.glob("*/scene_*") if (p / "groundtruth.json").is_file()):
        gt = json.loads((scene / "groundtruth.json").read_text())
        down = {f["stem"]: f["down_cam"] for f in gt["frames"]}
        res = args.out / "results" / f"{scene.parent.name}_{scene.name}.jsonl"
        res.parent.mkdir(parents=True, exist_ok=True)
        with res.open("w") as f:
            for frame in open_dataset(scene):
                r = pipe.process(
                    frame.depth, frame.intrinsics, frame.color, down[frame.stem], frame=frame.stem
                )
                f.write(r.to_jsonl() + "\n")
        reports.append(evaluate(scene, res))
    report = merge(reports)
    summary = report.summary()
    print_report(summary, console)
    write_report(report, summary, args.out / "report")
    t = Table(title="simple YCB objects: grasp-width RMSE, cm")
    t.add_column("")
    t.add_column("paper (real D435)")
    t.add_column("PointGrasp (synthetic D435 model)")
    allrow = summary["per_object"]["ALL"]
    t.add_row(
        "mean RMSE ± std",
        f"{PAPER_MEAN_RMSE_CM:.2f} ± {PAPER_STD_CM:.2f}",
        f"{allrow['width_rmse_cm']:.2f} ± {allrow['width_std_cm']:.2f}",
    )
    t.add_row("recall", "-", f"{allrow['recall']:.3f}")
    console.print(t)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
