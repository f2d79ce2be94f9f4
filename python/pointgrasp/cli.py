"""The ``pointgrasp`` command line.

Subcommands: ``detect`` (frames → grasp JSONL), ``eval`` (JSONL vs synthetic
ground truth), ``synth`` (synthetic datasets), ``glove-sim`` (a simulated
glove on a pty), ``run`` (camera → intent → glove), ``demo`` (what
``make demo`` runs). Each subcommand's module registers its own parser via
``add_parser(subparsers)``; this file only assembles them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.markup import escape

__all__ = ["main"]


def _console():
    from rich.console import Console

    return Console(stderr=True)


def _progress(console):
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
        disable=not console.is_terminal,
    )


# ---- detect -----------------------------------------------------------------


def _add_detect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="detect objects and grasp points in RGB-D frames")
    p.add_argument("dataset", type=Path, help="Open3D-layout folder, TUM folder, or one depth PNG")
    p.add_argument("--out", type=Path, required=True, help="JSONL output, one line per frame")
    p.add_argument("--config", type=Path, help="TOML pipeline config (see docs/config.md)")
    p.add_argument(
        "--intrinsics", type=Path, help="Open3D camera_intrinsic.json (overrides the dataset's)"
    )
    p.add_argument("--overlays", type=Path, help="write one overlay PNG per frame here")
    p.add_argument(
        "--masks",
        type=Path,
        help="write one uint16 label PNG per frame here: (object id + 1) * 4 + part "
        "(0 body, 1 handle) on each object's pixels, 0 elsewhere (for `eval --masks`)",
    )
    p.add_argument(
        "--gravity",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="use per-frame gravity from the dataset (groundtruth.json or gravity.jsonl) when present",
    )
    p.add_argument(
        "--no-timings", action="store_true", help="omit timings (byte-identical output across runs)"
    )
    p.set_defaults(func=_run_detect)


def _label_image(result: Any, shape: tuple[int, ...]) -> Any:
    """``detect --masks``: (object id + 1) * 4 + part on each object's pixels, the
    layout of ``pointgrasp synth``'s ``labels/`` (docs/dataset.md)."""
    import numpy as np

    img = np.zeros(int(np.prod(shape[:2])), dtype=np.uint16)
    for obj in result.objects:
        if obj.pixels is None:
            continue
        part = obj.part_labels if obj.part_labels is not None else 0
        img[obj.pixels] = (obj.id + 1) * 4 + np.asarray(part, dtype=np.uint16)
    return img.reshape(shape[:2])


def _dataset_gravity(root: Path, console: Any = None) -> dict[str, Any]:
    """Per-frame camera-frame gravity (unit, down) of a dataset: what ``pointgrasp run``
    reads for it too (:class:`~pointgrasp.sources.DatasetSource`), ``groundtruth.json``
    first, then ``gravity.jsonl``; a malformed file is ignored with a note."""
    from pointgrasp.sources import dataset_gravity

    gravity, notes = dataset_gravity(root)
    for note in notes:
        if console is not None:
            console.print(f"[yellow]note:[/] {escape(note)}")
    return dict(gravity)


def _run_detect(args: argparse.Namespace) -> int:
    from pointgrasp.config import ConfigError, PipelineConfig
    from pointgrasp.io import DatasetError, Intrinsics, open_dataset
    from pointgrasp.pipeline import Pipeline

    console = _console()
    try:
        config = PipelineConfig.from_toml(args.config) if args.config else PipelineConfig()
        intr = Intrinsics.from_open3d_json(args.intrinsics) if args.intrinsics else None
        ds = open_dataset(args.dataset, intr)
    except (ConfigError, DatasetError) as e:
        console.print(f"[red]error:[/] {escape(str(e))}")
        return 2
    gravity = _dataset_gravity(ds.root, console) if args.gravity else {}
    pipeline = Pipeline(config)
    tmp = args.out.with_name(args.out.name + ".part")
    # Every output place is made and checked before the first frame: a bad --out
    # found after the whole dataset was processed threw the results away.
    try:
        if args.out.is_dir():
            raise IsADirectoryError(f"--out {args.out} is a directory")
        for flag, d in (("--overlays", args.overlays), ("--masks", args.masks)):
            if d:
                if d.exists() and not d.is_dir():
                    raise NotADirectoryError(f"{flag} {d} is not a directory")
                d.mkdir(parents=True, exist_ok=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        out = tmp.open("w")
    except OSError as e:
        console.print(f"[red]error:[/] {escape(str(e))}")
        return 2
    failed: list[str] = []
    try:
        n_ok = _detect_frames(args, ds, pipeline, gravity, out, console, failed)
    except BaseException:
        out.close()
        tmp.unlink(missing_ok=True)  # no half-written results left behind
        raise
    out.close()
    tmp.replace(args.out)
    console.print(
        f"{n_ok} frames written to {args.out}"
        + (f", {len(failed)} skipped: {', '.join(failed[:10])}" if failed else "")
    )
    return 0 if n_ok > 0 or len(ds) == 0 else 1


def _detect_frames(
    args: argparse.Namespace,
    ds: Any,
    pipeline: Any,
    gravity: dict[str, Any],
    out: Any,
    console: Any,
    failed: list[str],
) -> int:
    """Run the pipeline on every frame of ``ds`` into ``out``; returns how many."""
    from pointgrasp.io import DatasetError, write_depth_png
    from pointgrasp.overlay import draw_overlay

    n_ok = 0
    with _progress(console) as progress:
        task = progress.add_task("detect", total=len(ds))
        for i, stem in enumerate(ds.stems):
            progress.advance(task)
            try:
                frame = ds.read(i)
                result = pipeline.process(
                    frame.depth,
                    frame.intrinsics,
                    frame.color,
                    gravity.get(stem),
                    frame=stem,
                    depth_scale=frame.depth_scale,
                    timestamp_s=frame.timestamp_s,
                )
            except (DatasetError, ValueError) as e:
                failed.append(stem)
                console.print(f"[yellow]skipped frame {stem}:[/] {escape(str(e))}")
                continue
            out.write(result.to_jsonl(timings=not args.no_timings) + "\n")
            n_ok += 1
            if args.overlays:
                img = draw_overlay(
                    result,
                    frame.intrinsics,
                    color=frame.color,
                    depth=frame.depth,
                    depth_scale=frame.depth_scale,
                )
                img.save(args.overlays / f"{stem}.png")
            if args.masks:
                write_depth_png(args.masks / f"{stem}.png", _label_image(result, frame.depth.shape))
    return n_ok


# ---- assembly -----------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from pointgrasp import __version__

    parser = argparse.ArgumentParser(
        prog="pointgrasp", description="Point-cloud grasping for soft robotic gloves"
    )
    parser.add_argument("--version", action="version", version=f"pointgrasp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_detect(sub)
    from pointgrasp import evaluate

    evaluate.add_parser(sub)
    for module in (
        "pointgrasp.synth.cli",
        "pointgrasp.glove.cli",
        "pointgrasp.run",
        "pointgrasp.train.cli",
    ):
        import importlib

        importlib.import_module(module).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
