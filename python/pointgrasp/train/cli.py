"""``pointgrasp train``: generate data, train, export, check parity, evaluate.

Stages (each cached in ``--data-dir``, so a rerun resumes):

1. data: ``train.npz``, ``test_ycb.npz``, ``test_heldout.npz`` rendered
   with :func:`pointgrasp.train.data.generate_split` when missing or rendered
   from another number of frames than asked;
2. training (:func:`pointgrasp.train.trainer.train`, PyTorch);
3. ONNX export (:func:`pointgrasp.train.export.export_onnx`) and the parity
   gate: max |logit(PyTorch) − logit(ONNX Runtime)| < 1e-4 on real inputs,
   otherwise the command fails and nothing is written to ``--out``;
4. evaluation on the two test splits (:mod:`pointgrasp.train.evaluate`),
   printed as Table I and written with the training record to the model
   card ``<out>.json``.

``--eval-only`` skips 2-3 and evaluates ``--model`` (default: the shipped
model); it needs no PyTorch.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run_train"]

DEFAULT_DATA_DIR = "out/handle_data"


def add_parser(subparsers: Any) -> None:
    """Register ``train`` on an argparse subparsers object."""
    from pointgrasp.segmentation import MODEL_PATH

    p = subparsers.add_parser(
        "train",
        help="train / evaluate the PointNet++ handle segmenter on synthetic scenes",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--data-dir",
        default=DEFAULT_DATA_DIR,
        help="where the generated splits are cached (default: %(default)s)",
    )
    p.add_argument(
        "--train-frames",
        type=int,
        default=1400,
        help="training frames to render (default: %(default)s)",
    )
    p.add_argument(
        "--test-frames", type=int, default=300, help="held-out YCB frames (default: %(default)s)"
    )
    p.add_argument(
        "--heldout-frames",
        type=int,
        default=120,
        help="held-out procedural-shape frames (default: %(default)s)",
    )
    p.add_argument(
        "--focus-frames",
        type=int,
        default=0,
        help="extra training frames aimed at --focus-objects (split train_focus; "
        "default: %(default)s)",
    )
    p.add_argument(
        "--focus-objects",
        default=None,
        help="comma-separated object names the train_focus cameras aim at "
        "(default: the YCB pitcher base and power drill, procedural pitcher and drill)",
    )
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument(
        "--time-budget-min",
        type=float,
        default=math.inf,
        help="stop training after the epoch that passes this",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--init",
        default=None,
        help="PyTorch state dict to start from (e.g. <data-dir>/checkpoint.pt) instead of a fresh network",
    )
    p.add_argument(
        "--out", default=str(MODEL_PATH), help="ONNX file to write (default: the shipped model)"
    )
    p.add_argument(
        "--eval-only", action="store_true", help="evaluate --model on the test splits; no training"
    )
    p.add_argument(
        "--model",
        default=None,
        help="model to evaluate with --eval-only (default: the shipped model)",
    )
    p.add_argument("--report", default=None, help="also write the metrics JSON here")
    p.set_defaults(func=run_train)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _focus(names: str | None) -> tuple[str, ...]:
    from pointgrasp.train.data import FOCUS_HANDLE

    if not names:
        return FOCUS_HANDLE
    return tuple(n.strip() for n in names.split(",") if n.strip())


class TrainCliError(Exception):
    """A bad argument or unreadable file: reported in one line, exit status 2."""


def _split(data_dir: Path, split: str, frames: int, focus: tuple[str, ...] = ()) -> Any:
    """A split from its cache file when that was rendered from the same number of
    frames, rendered (and cached) otherwise. A ``train_focus`` split aimed at other
    than the default objects is cached under a name listing them."""
    from pointgrasp.train.data import FOCUS_HANDLE, generate_split, load_split, rendered_frames_of

    name = split
    if split == "train_focus" and focus and tuple(focus) != FOCUS_HANDLE:
        name = f"{split}-{'+'.join(focus)}"
    path = data_dir / f"{name}.npz"
    if path.is_file():
        try:
            cached = rendered_frames_of(path)
            data = load_split(path) if cached == frames else None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise TrainCliError(
                f"{path}: cannot read this cached split ({exc}); delete it to render it again"
            ) from exc
        if data is not None:
            _log(f"{name}: {len(data)} clouds from {path}")
            return data
        _log(
            f"{name}: {path} was rendered from {'an unknown number of' if cached is None else cached} frames, not {frames}"
        )
    _log(f"{name}: rendering {frames} frames into {path}")

    def progress(i: int, n: int, t: float) -> None:
        if i % 50 == 0 or i == n:
            _log(f"  {name}: {i}/{n} frames ({t:.0f} s)")

    data = generate_split(
        split,
        frames,
        max_points=4096 if split.startswith("train") else 16384,
        progress=progress,
        focus=focus or FOCUS_HANDLE,
    )
    data.save(path, rendered_frames=frames)
    return data


def run_train(args: argparse.Namespace) -> int:
    from pointgrasp.segmentation import ModelError

    try:
        return _run_train(args)
    except (TrainCliError, ModelError) as exc:
        _log(f"pointgrasp train: error: {exc}")
        return 2


def _run_train(args: argparse.Namespace) -> int:
    from pointgrasp.segmentation import MODEL_PATH, OnnxPartSegmenter
    from pointgrasp.train.evaluate import evaluate, format_table

    data_dir = Path(args.data_dir)
    # Everything that can be checked is, before minutes of rendering.
    if data_dir.exists() and not data_dir.is_dir():
        raise TrainCliError(f"--data-dir {data_dir} is a file, not a folder")
    model_path = Path(args.model) if args.model else MODEL_PATH
    if args.eval_only:
        OnnxPartSegmenter(model_path).load()  # ModelError: missing, corrupt, wrong shape
    elif args.init and not Path(args.init).is_file():
        raise TrainCliError(f"--init {args.init}: no such file")
    tests = {
        "test_ycb": _split(data_dir, "test_ycb", args.test_frames),
        "test_heldout": _split(data_dir, "test_heldout", args.heldout_frames),
    }
    record: dict[str, Any] = {}
    if not args.eval_only:
        try:
            import torch
        except ImportError:
            _log(
                "pointgrasp train needs PyTorch: pip install 'pointgrasp[train]' (or use --eval-only)"
            )
            return 2
        from pointgrasp.segmentation import batch_inputs, prepare_object
        from pointgrasp.train.export import export_onnx, parity
        from pointgrasp.train.trainer import TrainConfig, train

        data = _split(data_dir, "train", args.train_frames)
        if args.focus_frames > 0:
            from pointgrasp.train.data import CropSet

            focus = _focus(args.focus_objects)
            data = CropSet.concat([data, _split(data_dir, "train_focus", args.focus_frames, focus)])
        cfg = TrainConfig(
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
            time_budget_s=args.time_budget_min * 60,
        )
        checkpoint = data_dir / "checkpoint.onnx"

        def save_checkpoint(model: Any, epoch: int) -> None:
            import torch

            torch.save(model.state_dict(), data_dir / "checkpoint.pt")
            export_onnx(model, checkpoint, extra_metadata={"pointgrasp.epoch": str(epoch)})
            model.train()

        init = None
        if args.init:
            import torch

            init = torch.load(args.init, map_location="cpu", weights_only=True)
            _log(f"starting from {args.init}")
        model, history = train(data, cfg, log=_log, on_epoch=save_checkpoint, init_state=init)
        out = Path(args.out)
        tmp = out.with_name(out.name + ".tmp")
        export_onnx(
            model, tmp, extra_metadata={"pointgrasp.trained": time.strftime("%Y-%m-%dT%H:%M:%S")}
        )
        probe = tests["test_ycb"] if len(tests["test_ycb"]) else data
        feed = batch_inputs(
            [prepare_object(*probe.crop(i)[::2]) for i in range(min(8, len(probe)))]
        )
        diff = parity(model, tmp, feed)
        _log(f"ONNX parity: max |logit diff| = {diff:.2e}")
        if not diff < 1e-4:
            tmp.unlink()
            _log("parity check failed (>= 1e-4); model not written")
            return 1
        tmp.replace(out)
        model_path = out
        record = {
            "training": {
                **{k: v for k, v in history.items() if k != "epochs"},
                "epochs_run": len(history["epochs"]),
                "last_epoch": history["epochs"][-1] if history["epochs"] else None,
                "config": vars(cfg)
                | {"time_budget_s": None if math.isinf(cfg.time_budget_s) else cfg.time_budget_s},
                "train_clouds": len(data),
                "train_frames": len(set(data.frame.tolist())),
                "init": args.init,
                "parity_max_abs_logit_diff": diff,
            }
        }
        _log(f"wrote {out}")
    metrics = {}
    for split, d in tests.items():
        t0 = time.perf_counter()
        metrics[split] = evaluate(model_path, d)
        _log(f"evaluated {split} ({len(d)} clouds) in {time.perf_counter() - t0:.0f} s")
    print(
        format_table(
            metrics["test_ycb"],
            title="Held-out synthetic scenes, nine YCB handle objects (D435 noise)",
        )
    )
    print()
    print(
        format_table(
            metrics["test_heldout"], title="Held-out procedural handle shapes (never trained on)"
        )
    )
    report = {"model": str(model_path), **record, "metrics": metrics}
    card = Path(model_path).with_suffix(".json")
    if not args.eval_only:
        card.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
        _log(f"wrote model card {card}")
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    return 0
