"""``pointgrasp synth``: generate synthetic RGB-D scenes with ground truth.

``add_parser(subparsers)`` registers the sub-command on the ``pointgrasp``
argument parser; the handler returns a process exit code (0 done, 2 bad
arguments or input, 130 interrupted).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from pointgrasp.synth.errors import SynthError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register ``synth`` on an ``argparse`` sub-parser collection."""
    p = subparsers.add_parser(
        "synth",
        help="generate synthetic RGB-D scenes (Open3D layout) with ground truth",
        description=(
            "Render tables with YCB and/or procedural objects through a simulated "
            "wrist-mounted RealSense D435. Writes OUT/scene_NNNN/ (each a valid Open3D "
            "RealSense-recorder dataset with labels/ and groundtruth.json) and "
            "OUT/dataset.json. See docs/dataset.md."
        ),
    )
    p.add_argument(
        "out",
        type=Path,
        metavar="OUT",
        help="output folder (created; must not hold scenes already)",
    )
    p.add_argument("--scenes", type=int, required=True, metavar="N", help="number of scenes (>= 1)")
    p.add_argument(
        "--seed", type=int, required=True, metavar="S", help="random seed; same seed, same bytes"
    )
    p.add_argument(
        "--objects",
        choices=("ycb", "procedural", "all"),
        default="all",
        help="object set (default: all)",
    )
    p.add_argument(
        "--sequence",
        choices=("approach", "passby"),
        default="approach",
        help="camera trajectory (default: approach)",
    )
    p.add_argument(
        "--frames",
        type=int,
        default=None,
        metavar="F",
        help="frames per scene, evenly spaced over the trajectory (default: 30 fps)",
    )
    p.add_argument(
        "--resolution", default="848x480", metavar="WxH", help="D435 depth mode (default: 848x480)"
    )
    p.add_argument(
        "--noise",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="D435 sensor model (shadow, noise, range, dropout, 1 mm quantisation)",
    )
    p.add_argument(
        "--clutter",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="wall and tray clutter (default: random, 30%% of scenes)",
    )
    p.add_argument(
        "--num-objects",
        type=int,
        default=None,
        metavar="K",
        help="objects per scene (default: random 1-5)",
    )
    p.add_argument(
        "--ycb-dir",
        type=Path,
        default=None,
        help="YCB mesh folder (default: $POINTGRASP_YCB_DIR or <repo>/../shared/ycb)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the dataset already in OUT (its dataset.json and all its scene folders)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handle ``pointgrasp synth``; returns the exit code."""
    from rich.console import Console
    from rich.markup import escape
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    from pointgrasp.synth.writer import DatasetSpec, generate_dataset, parse_resolution

    console = Console(stderr=True)
    try:
        spec = DatasetSpec(
            scenes=args.scenes,
            seed=args.seed,
            objects=args.objects,
            sequence=args.sequence,
            frames=args.frames,
            resolution=parse_resolution(args.resolution),
            noise=args.noise,
            clutter=args.clutter,
            n_objects=args.num_objects,
        )
        spec.validate()
        with Progress(
            TextColumn("[bold]synth[/] {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        ) as bar:
            tasks: dict[int, Any] = {}

            def progress(scene: int, done: int, total: int) -> None:
                if scene not in tasks:
                    tasks[scene] = bar.add_task(f"scene {scene + 1}/{spec.scenes}", total=total)
                bar.update(tasks[scene], completed=done)

            def warn(message: str) -> None:
                # One line per short scene, above the progress bars: the
                # run still succeeds, but the user asked for more objects.
                console.print(
                    f"[yellow]pointgrasp synth: warning:[/] {escape(message)}", soft_wrap=True
                )

            written = generate_dataset(
                args.out,
                spec,
                ycb_folder=args.ycb_dir,
                overwrite=args.overwrite,
                progress=progress,
                warn=warn,
            )
    except SynthError as e:
        console.print(f"[red]pointgrasp synth: error:[/] {e}")
        return 2
    except KeyboardInterrupt:
        console.print("[yellow]pointgrasp synth: interrupted; no partial scene was kept[/]")
        return 130
    console.print(f"wrote {len(written)} scene(s) to {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m pointgrasp.synth.cli``)."""
    parser = argparse.ArgumentParser(prog="pointgrasp")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
