"""Writing synthetic scenes as Open3D-layout datasets with ground truth.

Layout (``docs/dataset.md``)::

    OUT/
      dataset.json                 index, written last: the dataset is complete
      scene_0000/                  a valid Open3D RealSense-recorder dataset
        camera_intrinsic.json      Open3D PinholeCameraIntrinsic (column-major)
        color/000000.jpg           RGB, JPEG quality 95 (Pillow, deterministic)
        depth/000000.png           uint16 millimetres, 0 = no data
        labels/000000.png          uint16 instance_id * 4 + part
        groundtruth.json           scene, camera poses, per-frame ground truth
      scene_0001/ ...

Atomicity: each scene is written into a hidden ``.scene_NNNN.partial-PID``
folder beside its final name and renamed when every file is written, and
``dataset.json`` is replaced atomically after the last scene, so an
interrupted run never leaves a scene folder (or a dataset) that looks
complete. Determinism: every random draw comes from
``SeedSequence([seed, scene_index])`` (scene composition and trajectory)
and ``SeedSequence([seed, scene_index, frame_index])`` (sensor noise), so
the same arguments give the same bytes, and scene ``k`` does not depend on
how many scenes are generated.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pointgrasp import __version__
from pointgrasp.io import Intrinsics, write_depth_png
from pointgrasp.synth.errors import SynthError
from pointgrasp.synth.scene import (
    CameraSequence,
    Scene,
    approach_sequence,
    generate_scene,
    passby_sequence,
    render_frame,
    scene_groundtruth,
)
from pointgrasp.synth.sensor import D435Config

__all__ = ["D435_MODES", "DatasetSpec", "generate_dataset", "parse_resolution", "write_scene"]

#: Depth resolutions the D435 streams (width, height); others are rejected
#: as a real camera would reject them.
D435_MODES = ((1280, 720), (848, 480), (640, 480), (640, 360), (480, 270), (424, 240))
JPEG_QUALITY = 95
GROUNDTRUTH_FORMAT = "pointgrasp-synth"
GROUNDTRUTH_VERSION = 1

#: ``progress(scene_index, frames_done, frames_total)``
ProgressFn = Callable[[int, int, int], None]


def parse_resolution(text: str | Sequence[int]) -> tuple[int, int]:
    """``"848x480"``, ``(848, 480)`` or ``[848, 480]`` (as ``dataset.json``
    records it) -> (848, 480), checked against :data:`D435_MODES`."""
    if isinstance(text, str):
        try:
            w_s, h_s = text.lower().split("x")
            w, h = int(w_s), int(h_s)
        except ValueError as e:
            raise SynthError(f"resolution must look like 848x480, got {text!r}") from e
    elif isinstance(text, (tuple, list)) and len(text) == 2:
        # bool is an int subclass, and a float would slip through the mode
        # check (848.0 == 848) into the intrinsics: accept integers only.
        if not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in text):
            raise SynthError(f"resolution must be two integers (width, height), got {text!r}")
        w, h = int(text[0]), int(text[1])
    else:
        raise SynthError(
            f"resolution must be 'WxH' or a (width, height) pair, got {type(text).__name__} {text!r}"
        )
    if (w, h) not in D435_MODES:
        modes = ", ".join(f"{a}x{b}" for a, b in D435_MODES)
        raise SynthError(f"{w}x{h} is not a D435 depth mode ({modes})")
    return w, h


@dataclass(frozen=True)
class DatasetSpec:
    """What :func:`generate_dataset` makes (all recorded in ``dataset.json``)."""

    scenes: int
    seed: int
    objects: str | tuple[str, ...] = "all"
    sequence: str = "approach"
    frames: int | None = None
    resolution: tuple[int, int] = (848, 480)
    noise: bool = True
    clutter: bool | None = None
    n_objects: int | None = None

    def __post_init__(self) -> None:
        # ``to_json`` writes the tuples as JSON lists, so a spec read back
        # from ``dataset.json`` (``DatasetSpec(**index["spec"])``) has lists:
        # store them as tuples again, so the round trip gives an equal (and
        # hashable) spec. Anything else is left for ``validate`` to reject.
        if isinstance(self.objects, list):
            object.__setattr__(self, "objects", tuple(self.objects))
        if isinstance(self.resolution, list):
            object.__setattr__(self, "resolution", tuple(self.resolution))

    def validate(self) -> None:
        """Raise :class:`SynthError` for any field :func:`generate_dataset` cannot use."""
        if self.scenes < 1:
            raise SynthError(f"scenes must be >= 1, got {self.scenes}")
        if self.seed < 0:
            raise SynthError(f"seed must be >= 0, got {self.seed}")
        if self.sequence not in ("approach", "passby"):
            raise SynthError(f"sequence must be 'approach' or 'passby', got {self.sequence!r}")
        if self.frames is not None and self.frames < 1:
            raise SynthError(f"frames must be >= 1, got {self.frames}")
        if not isinstance(self.objects, str) and not (
            isinstance(self.objects, tuple) and all(isinstance(n, str) for n in self.objects)
        ):
            raise SynthError(
                f"objects must be a set name or a list of object names, got {self.objects!r}"
            )
        parse_resolution(self.resolution)

    def to_json(self) -> dict[str, Any]:
        return {
            "scenes": self.scenes,
            "seed": self.seed,
            "objects": self.objects if isinstance(self.objects, str) else list(self.objects),
            "sequence": self.sequence,
            "frames": self.frames,
            # parsed, so a "848x480" string is recorded as [848, 480] too
            "resolution": list(parse_resolution(self.resolution)),
            "noise": self.noise,
            "clutter": self.clutter,
            "n_objects": self.n_objects,
        }


def dumps(obj: Any, level: int = 0) -> str:
    """JSON with one key per line but numeric vectors and matrices kept on
    one line each (readable, and a third the size of ``indent=1``)."""
    pad, inner = " " * level, " " * (level + 1)

    def flat(x: Any) -> bool:
        return not isinstance(x, (dict, list)) or (
            isinstance(x, list) and all(not isinstance(y, (dict, list)) for y in x)
        )

    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f"{inner}{json.dumps(str(k))}: {dumps(v, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list):
        if all(flat(x) for x in obj):
            return json.dumps(obj)
        return "[\n" + ",\n".join(inner + dumps(x, level + 1) for x in obj) + "\n" + pad + "]"
    return json.dumps(obj)


def _scene_rng(seed: int, scene_index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, scene_index]))


def _frame_rng(seed: int, scene_index: int, frame_index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, scene_index, frame_index]))


def write_scene(
    folder: str | os.PathLike[str],
    scene: Scene,
    sequence: CameraSequence,
    *,
    intrinsics: Intrinsics,
    sensor: D435Config,
    noise: bool = True,
    seed: int = 0,
    scene_index: int = 0,
    generator: dict[str, Any] | None = None,
    progress: ProgressFn | None = None,
) -> Path:
    """Render every frame of ``sequence`` and write one scene folder
    atomically (see the module doc). Raises :class:`SynthError` if
    ``folder`` exists or cannot be written."""
    final = Path(folder)
    if final.exists():
        raise SynthError(f"{final} already exists")
    tmp = final.parent / f".{final.name}.partial-{os.getpid()}"
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        for sub in ("color", "depth", "labels"):
            (tmp / sub).mkdir(parents=True)
    except OSError as e:
        raise SynthError(f"cannot write to {final.parent}: {e}") from e
    try:
        intrinsics.to_open3d_json(tmp / "camera_intrinsic.json")
        frames = []
        n = len(sequence)
        for k in range(n):
            f = render_frame(
                scene,
                sequence.world_from_camera[k],
                intrinsics=intrinsics,
                sensor=sensor,
                noise=noise,
                rng=_frame_rng(seed, scene_index, k),
                index=k,
                timestamp_s=float(sequence.timestamps_s[k]),
                accel_world_mps2=sequence.accel_world_mps2[k],
                target_instance=sequence.target_instance,
            )
            stem = f"{k:06d}"
            Image.fromarray(f.color).save(
                tmp / "color" / f"{stem}.jpg",
                format="JPEG",
                quality=JPEG_QUALITY,
                subsampling=0,
                optimize=False,
            )
            depth_mm = np.round(f.depth_m.astype(np.float64) * 1000.0)
            write_depth_png(
                tmp / "depth" / f"{stem}.png", np.clip(depth_mm, 0, 65535).astype(np.uint16)
            )
            write_depth_png(tmp / "labels" / f"{stem}.png", f.labels)
            frames.append(f.gt)
            if progress is not None:
                progress(scene_index, k + 1, n)
        gt = _groundtruth(
            scene, sequence, intrinsics, sensor, noise, seed, scene_index, generator, frames
        )
        (tmp / "groundtruth.json").write_text(dumps(gt) + "\n")
        os.replace(tmp, final)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(e, OSError):
            raise SynthError(f"writing {final} failed: {e}") from e
        raise
    return final


def _groundtruth(
    scene: Scene,
    seq: CameraSequence,
    intr: Intrinsics,
    sensor: D435Config,
    noise: bool,
    seed: int,
    scene_index: int,
    generator: dict[str, Any] | None,
    frames: list[dict[str, Any]],
) -> dict[str, Any]:
    target = seq.target_instance
    return {
        "format": GROUNDTRUTH_FORMAT,
        "version": GROUNDTRUTH_VERSION,
        "conventions": {
            "units": "metres, seconds, m/s^2",
            "world": "z up, table top is z = 0, user on the -y side",
            "camera": "RealSense/Open3D: x right, y down, z forward; poses are 4x4 row-major a_from_b",
            "depth": "depth/*.png uint16 millimetres (depth_scale 1000), z along the optical axis, 0 = no data",
            "labels": "labels/*.png uint16 = instance_id * 4 + part; instance 0 = table/floor/clutter/nothing; part 0 body, 1 handle",
            "gravity": "gravity_cam_mps2 = what a static accelerometer reports in the depth camera frame: +9.81 m/s^2 pointing up, away from the table; down_cam is the unit vector towards the table",
        },
        "generator": {
            "pointgrasp_version": __version__,
            "seed": seed,
            "scene_index": scene_index,
            **(generator or {}),
        },
        "camera": {
            "width": intr.width,
            "height": intr.height,
            "fx": intr.fx,
            "fy": intr.fy,
            "cx": intr.cx,
            "cy": intr.cy,
            "depth_scale": 1000.0,
        },
        "sensor": {"enabled": noise, **(sensor if noise else D435Config.ideal()).to_json(intr.fx)},
        "sequence": {
            "kind": seq.kind,
            "fps": round(seq.fps, 6),
            "frame_count": len(seq),
            "duration_s": round(float(seq.timestamps_s[-1] - seq.timestamps_s[0]), 6)
            if len(seq)
            else 0.0,
            "target_instance": target,
            "target_name": scene.object(target).name if target is not None else None,
            "phases": seq.phases,
        },
        **scene_groundtruth(scene),
        "frames": frames,
    }


def _scene_name(scene_index: int) -> str:
    """The folder name of scene ``scene_index`` (``scene_0000``, ...)."""
    return f"scene_{scene_index:04d}"


def _is_written_scene(folder: Path) -> bool:
    """Whether ``folder`` is a scene folder this writer made: named as
    :func:`_scene_name` names them and holding a ``groundtruth.json`` of
    :data:`GROUNDTRUTH_FORMAT` (which is written last, just before the
    rename, so only complete scenes have it)."""
    index = folder.name.removeprefix("scene_")
    if not (index.isdigit() and folder.name == _scene_name(int(index))):
        return False
    if folder.is_symlink() or not folder.is_dir():
        return False
    try:
        gt = json.loads((folder / "groundtruth.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(gt, dict) and gt.get("format") == GROUNDTRUTH_FORMAT


def _old_scenes(root: Path) -> list[str]:
    """Names of the scene folders an earlier run left in ``root``: every
    ``scene_*`` folder :func:`_is_written_scene` recognises (not only those
    the old ``dataset.json`` lists: an interrupted run writes scenes before
    its ``dataset.json``), so nothing this writer did not make is deleted."""
    return sorted(p.name for p in root.glob("scene_*") if _is_written_scene(p))


def _swap_in(incoming: Path, final: Path) -> Path:
    """Put the complete scene ``incoming`` at ``final``, replacing the old scene
    there (checked by the caller to be one this writer made): the old one is
    moved aside first, so at every moment one complete scene is at ``final`` or
    beside it; if a move fails, the old scene is put back and ``incoming``
    removed."""
    aside = final.parent / f".{final.name}.replaced-{os.getpid()}"
    moved = False
    try:
        if final.exists():
            os.replace(final, aside)
            moved = True
        os.replace(incoming, final)
    except OSError as e:
        if moved and not final.exists():
            with contextlib.suppress(OSError):
                os.replace(aside, final)
        shutil.rmtree(incoming, ignore_errors=True)
        raise SynthError(f"replacing {final} failed: {e}") from e
    shutil.rmtree(aside, ignore_errors=True)
    return final


def _remove_stale_work(root: Path) -> None:
    """Remove what a crashed or killed run left: its hidden ``.scene_NNNN.*-PID``
    folders and ``.dataset.json.*-PID`` files, when process PID is gone (or is
    this one, which has not started writing). Another live process's are left."""
    pattern = re.compile(r"\.(scene_\d{4}|dataset\.json)\.(partial|incoming|replaced)-(\d+)")
    for p in root.iterdir():
        m = pattern.fullmatch(p.name)
        if m is None:
            continue
        pid = int(m.group(3))
        if pid != os.getpid() and _process_alive(pid):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                p.unlink()


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # someone's, or unknowable: leave it
    return True


def _sequence_for(
    kind: str, scene: Scene, rng: np.random.Generator, frames: int | None
) -> CameraSequence:
    if kind == "approach":
        return approach_sequence(scene, rng, frames=frames)
    return passby_sequence(scene, rng, frames=frames)


def generate_dataset(
    out: str | os.PathLike[str],
    spec: DatasetSpec,
    *,
    ycb_folder: str | os.PathLike[str] | None = None,
    sensor: D435Config | None = None,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
    warn: Callable[[str], None] | None = None,
) -> list[Path]:
    """Generate ``spec.scenes`` scenes into ``out/scene_NNNN`` and write
    ``out/dataset.json``. Raises :class:`SynthError` for bad arguments, an
    unwritable ``out``, or existing scene folders (unless ``overwrite``).

    ``overwrite`` replaces the dataset already in ``out``: its
    ``dataset.json`` and every scene folder of it (also those beyond
    ``spec.scenes``, which would otherwise be read as part of the new
    dataset); other files and folders in ``out`` are left alone. ``warn``
    is called with a message for each scene that got fewer objects than it
    asked for (``groundtruth.json``'s ``skipped_objects`` says which and why)."""
    spec.validate()
    width, height = parse_resolution(spec.resolution)
    intr = Intrinsics.d435(width, height)
    cfg = sensor if sensor is not None else D435Config()
    root = Path(out)
    created = not root.exists()
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise SynthError(f"output folder {root} is not writable: {e}") from e
    try:
        return _generate_into(root, spec, intr, cfg, ycb_folder, overwrite, progress, warn)
    except BaseException:
        # A run that failed before writing anything (a mistyped --ycb-dir) leaves
        # no empty folder it made behind.
        if created:
            with contextlib.suppress(OSError):
                root.rmdir()  # only when empty
        raise


def _generate_into(
    root: Path,
    spec: DatasetSpec,
    intr: Intrinsics,
    cfg: D435Config,
    ycb_folder: str | os.PathLike[str] | None,
    overwrite: bool,
    progress: ProgressFn | None,
    warn: Callable[[str], None] | None,
) -> list[Path]:
    """:func:`generate_dataset` into the writable folder ``root``."""
    _remove_stale_work(root)
    names = [_scene_name(k) for k in range(spec.scenes)]
    old_scenes = _old_scenes(root)
    existing = sorted({n for n in names if (root / n).exists()} | set(old_scenes)) + (
        ["dataset.json"] if (root / "dataset.json").exists() else []
    )
    if existing and not overwrite:
        raise SynthError(
            f"{root} already holds {', '.join(existing[:3])}{'...' if len(existing) > 3 else ''}; choose an empty folder or pass overwrite"
        )
    foreign = [n for n in names if (root / n).exists() or (root / n).is_symlink()]
    foreign = [n for n in foreign if n not in old_scenes]
    if foreign:
        raise SynthError(
            f"{root / foreign[0]} is not a scene written by pointgrasp synth; "
            "not replacing it (move it away or choose another folder)"
        )
    # The old dataset stays whole until the first new scene is written (a run
    # that fails or is stopped before then changes nothing); then dataset.json
    # goes first, so the folder no longer claims to hold a complete dataset, and
    # each old scene stays until its replacement is in place (those past the
    # new count until the end).
    objects: str | Sequence[str] = (
        spec.objects if isinstance(spec.objects, str) else list(spec.objects)
    )
    written = []
    for k, name in enumerate(names):
        rng = _scene_rng(spec.seed, k)
        scene = generate_scene(
            rng,
            objects=objects,
            n_objects=spec.n_objects,
            clutter=spec.clutter,
            ycb_folder=ycb_folder,
        )
        seq = _sequence_for(spec.sequence, scene, rng, spec.frames)
        skipped = scene.info.get("skipped_objects", [])
        if skipped and warn is not None:
            asked = len(scene.info.get("requested_objects", []))
            why = "; ".join(f"{s['name']}: {s['reason']}" for s in skipped)
            warn(f"{name}: placed {len(scene.objects)} of {asked} objects ({why})")
        incoming = root / f".{name}.incoming-{os.getpid()}"
        write_scene(
            incoming,
            scene,
            seq,
            intrinsics=intr,
            sensor=cfg,
            noise=spec.noise,
            seed=spec.seed,
            scene_index=k,
            generator={"spec": spec.to_json()},
            progress=progress,
        )
        old_index = root / f".dataset.json.replaced-{os.getpid()}"
        if (root / "dataset.json").exists():
            os.replace(root / "dataset.json", old_index)
        try:
            written.append(_swap_in(incoming, root / name))
        except SynthError:
            if old_index.exists() and not written:
                os.replace(old_index, root / "dataset.json")  # nothing replaced yet
            raise
        with contextlib.suppress(OSError):
            old_index.unlink()
    for name in old_scenes:
        if name not in names:
            shutil.rmtree(root / name)
    index = {
        "format": "pointgrasp-synth-dataset",
        "version": GROUNDTRUTH_VERSION,
        "pointgrasp_version": __version__,
        "spec": spec.to_json(),
        "scenes": names,
        "complete": True,
    }
    tmp = root / f".dataset.json.partial-{os.getpid()}"
    tmp.write_text(dumps(index) + "\n")
    os.replace(tmp, root / "dataset.json")
    return written
