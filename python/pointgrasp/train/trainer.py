"""Training loop of the handle segmenter (PyTorch, CPU).

What: Adam (lr 1e-3, the paper's setting, cosine-decayed; batch 32) on a
class-weighted cross-entropy over the network's 1024 sampled points per
object, with augmentation applied to each object's cloud *before* the
shared preprocessing of :func:`pointgrasp.segmentation.prepare_object` (so
training sees exactly the inference-time input pipeline):

- a partial view: with probability 0.35 every point on one side of a random
  vertical plane near the centroid is dropped (occlusion by a neighbour or
  the frame edge), keeping at least 35 % of the points;
- a mirror image (camera x → -x, plane too) with probability 0.5;
- isotropic scale 0.92-1.08 about the centroid;
- Gaussian jitter with sigma 0-1.5 mm;
- the table plane tilted by ~1.5 deg and shifted by ~2 mm (RANSAC error);
- a fresh random resampling (the point order is shuffled, so the
  deterministic subset differs every epoch).

Class weights: w_c ∝ (frequency of c)^-1/2, normalised to mean 1.

Complexity per epoch: O(crops · (N log N + network MACs)).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pointgrasp.segmentation import DEFAULT_ARCH, Arch, batch_inputs, prepare_object
from pointgrasp.train.data import CropSet

__all__ = ["TrainConfig", "augment", "class_weights", "make_batch", "train"]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


@dataclass
class TrainConfig:
    epochs: int = 30
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 2
    #: Wall-clock budget: after the first epoch the epoch count is cut to
    #: what fits (and the cosine schedule shortened to match).
    time_budget_s: float = math.inf


def _rotate_towards(n: F64, rng: np.random.Generator, sigma_rad: float) -> F64:
    axis = np.cross(n, rng.normal(size=3))
    axis /= max(float(np.linalg.norm(axis)), 1e-12)
    ang = rng.normal(0.0, sigma_rad)
    # Rodrigues on n about axis.
    return (
        n * math.cos(ang)
        + np.cross(axis, n) * math.sin(ang)
        + axis * float(axis @ n) * (1 - math.cos(ang))
    )


def augment(
    points: F32, labels: npt.NDArray[np.uint8], plane: F64, rng: np.random.Generator
) -> tuple[F32, npt.NDArray[np.uint8], F64]:
    """One random augmentation of an object cloud (see the module doc)."""
    p = points.astype(np.float64)
    lab = labels
    pl = np.asarray(plane, dtype=np.float64).copy()
    n = pl[:3] / np.linalg.norm(pl[:3])
    d = pl[3] / np.linalg.norm(pl[:3])
    c = p.mean(axis=0)
    if len(p) > 60 and rng.random() < 0.35:
        direction = rng.normal(size=3)
        direction -= n * float(direction @ n)
        direction /= max(float(np.linalg.norm(direction)), 1e-12)
        s = (p - c) @ direction
        cut = float(rng.uniform(np.quantile(s, 0.1), np.quantile(s, 0.65)))
        keep = s > cut
        if keep.mean() >= 0.35:
            p, lab = p[keep], lab[keep]
    if rng.random() < 0.5:
        p = p * [-1.0, 1.0, 1.0]
        n = n * [-1.0, 1.0, 1.0]
        c = c * [-1.0, 1.0, 1.0]
    scale = float(rng.uniform(0.92, 1.08))
    foot = c - n * (float(n @ c) + d)
    p = foot + (p - foot) * scale
    p = p + rng.normal(0.0, float(rng.uniform(0.0, 0.0015)), p.shape)
    n2 = _rotate_towards(n, rng, math.radians(1.5))
    d2 = -float(n2 @ foot) + float(rng.normal(0.0, 0.002))
    order = rng.permutation(len(p))
    return p[order].astype(np.float32), lab[order], np.array([*n2, d2])


def class_weights(data: CropSet) -> F32:
    """Inverse-square-root class frequencies (body, handle), mean 1."""
    freq_handle = float(data.labels.mean()) if len(data.labels) else 0.5
    f = np.clip(np.array([1.0 - freq_handle, freq_handle]), 1e-3, None)
    w = f**-0.5
    return (w / w.mean()).astype(np.float32)


def make_batch(
    data: CropSet, idx: npt.ArrayLike, arch: Arch, rng: np.random.Generator | None
) -> tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.int64]]:
    """Network inputs and per-sampled-point targets (B, N) for crops ``idx``;
    augmented when ``rng`` is given."""
    prepared, targets = [], []
    for i in np.asarray(idx, dtype=np.int64):
        pts, lab, plane = data.crop(int(i))
        if rng is not None:
            pts, lab, plane = augment(pts, lab, plane, rng)
        po = prepare_object(np.ascontiguousarray(pts), plane, arch)
        prepared.append(po)
        targets.append(lab[po.sample].astype(np.int64))
    return batch_inputs(prepared), np.stack(targets)


def train(
    data: CropSet,
    cfg: TrainConfig,
    *,
    arch: Arch = DEFAULT_ARCH,
    log: Callable[[str], None] = print,
    on_epoch: Callable[[Any, int], None] | None = None,
    init_state: dict[str, Any] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Train a fresh :class:`~pointgrasp.train.model.PointNet2Seg`; returns
    (model in eval mode, history dict). ``on_epoch(model, epoch)`` is called
    after every epoch (e.g. to checkpoint); ``init_state`` a state dict to
    start from (fine-tuning / resuming with a fresh schedule)."""
    import torch

    from pointgrasp.train.model import PointNet2Seg

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    model = PointNet2Seg(arch)
    if init_state is not None:
        model.load_state_dict(init_state)
    weights = torch.from_numpy(class_weights(data))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, math.ceil(len(data) / cfg.batch_size))
    # The cosine horizon; with a time budget it is re-estimated after the
    # first epoch so the learning rate still anneals before the budget ends.
    horizon = [cfg.epochs * steps_per_epoch]
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, horizon[0]) / horizon[0])) * 0.98 + 0.02
    )
    history: dict[str, Any] = {"epochs": [], "class_weights": weights.tolist(), "crops": len(data)}
    epochs = cfg.epochs
    t0 = time.perf_counter()
    epoch = 0
    while epoch < epochs:
        model.train()
        order = rng.permutation(len(data))
        batches = [
            order[b * cfg.batch_size : (b + 1) * cfg.batch_size] for b in range(steps_per_epoch)
        ]
        batches = [b for b in batches if len(b) >= 2]  # batch-norm needs more than one sample
        seeds = rng.integers(0, 2**63, size=len(batches))
        loss_sum, correct, seen, inter, union = 0.0, 0, 0, 0, 0
        # Prepare the next batch on a worker thread while this one trains
        # (the Rust index code and most numpy release the GIL).
        with ThreadPoolExecutor(max_workers=1) as pool:
            fut = pool.submit(make_batch, data, batches[0], arch, np.random.default_rng(seeds[0]))
            for k, idx in enumerate(batches):
                feed, target = fut.result()
                if k + 1 < len(batches):
                    nxt = np.random.default_rng(seeds[k + 1])
                    fut = pool.submit(make_batch, data, batches[k + 1], arch, nxt)
                logits = model({key: torch.from_numpy(v) for key, v in feed.items()})
                tgt = torch.from_numpy(target)
                loss = torch.nn.functional.cross_entropy(
                    logits.reshape(-1, arch.classes), tgt.reshape(-1), weight=weights
                )
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                pred = logits.detach().argmax(-1)
                loss_sum += float(loss.detach()) * len(idx)
                correct += int((pred == tgt).sum())
                seen += tgt.numel()
                inter += int(((pred == 1) & (tgt == 1)).sum())
                union += int(((pred == 1) | (tgt == 1)).sum())
        epoch += 1
        elapsed = time.perf_counter() - t0
        if epoch == 1 and math.isfinite(cfg.time_budget_s):
            epochs = max(1, min(cfg.epochs, int(cfg.time_budget_s // elapsed)))
            horizon[0] = epochs * steps_per_epoch
            log(
                f"first epoch took {elapsed:.0f} s: {epochs} epochs fit the {cfg.time_budget_s:.0f} s budget"
            )
        rec = {
            "epoch": epoch,
            "loss": loss_sum / max(len(data), 1),
            "accuracy": correct / max(seen, 1),
            "handle_iou_train": inter / max(union, 1),
            "lr": float(sched.get_last_lr()[0]),
            "elapsed_s": elapsed,
        }
        history["epochs"].append(rec)
        log(
            f"epoch {epoch}/{epochs}: loss {rec['loss']:.4f} acc {rec['accuracy']:.4f} "
            f"handle IoU {rec['handle_iou_train']:.3f} lr {rec['lr']:.2e} ({elapsed:.0f} s)"
        )
        if on_epoch is not None:
            on_epoch(model, epoch)
    history["train_time_s"] = time.perf_counter() - t0
    model.eval()
    return model, history
