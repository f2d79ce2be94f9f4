"""Synthetic RGB-D scenes with ground truth: ``pointgrasp synth``.

A table with YCB and procedural objects, seen by a simulated wrist-mounted
Intel RealSense D435 along the user's reach (approach) or a pass-by, written
as Open3D-layout datasets with per-pixel instance/part labels and per-frame
ground truth (``docs/dataset.md``).

Modules: :mod:`~pointgrasp.synth.meshes` (PLY reader, procedural objects),
:mod:`~pointgrasp.synth.handles` (YCB handle labels), :mod:`~pointgrasp.synth.scene`
(composition, trajectories, rendering), :mod:`~pointgrasp.synth.sensor`
(D435 model), :mod:`~pointgrasp.synth.writer` (dataset output),
:mod:`~pointgrasp.synth.cli` (the command).

Example, in memory::

    import numpy as np
    from pointgrasp import synth

    rng = np.random.default_rng(0)
    scene = synth.generate_scene(rng, objects="procedural", n_objects=3)
    seq = synth.approach_sequence(scene, rng)
    depth_m, color, labels, gt = synth.render_frame(scene, seq.world_from_camera[0])
"""

from pointgrasp.synth.errors import SynthError
from pointgrasp.synth.geometry import Footprint, HandleGeometry, look_at
from pointgrasp.synth.meshes import BODY, HANDLE, Mesh, ObjectModel, read_ply
from pointgrasp.synth.scene import (
    CameraSequence,
    PlacedObject,
    RenderedFrame,
    Scene,
    Truth,
    approach_sequence,
    frame_groundtruth,
    generate_scene,
    label_value,
    load_ycb,
    object_catalogue,
    passby_sequence,
    render_frame,
    render_truth,
    scene_from_objects,
    static_camera,
    ycb_dir,
)
from pointgrasp.synth.sensor import D435Config, apply_depth_model, axial_sigma_m
from pointgrasp.synth.writer import (
    D435_MODES,
    DatasetSpec,
    generate_dataset,
    parse_resolution,
    write_scene,
)

__all__ = [
    "BODY",
    "D435_MODES",
    "HANDLE",
    "CameraSequence",
    "D435Config",
    "DatasetSpec",
    "Footprint",
    "HandleGeometry",
    "Mesh",
    "ObjectModel",
    "PlacedObject",
    "RenderedFrame",
    "Scene",
    "SynthError",
    "Truth",
    "apply_depth_model",
    "approach_sequence",
    "axial_sigma_m",
    "frame_groundtruth",
    "generate_dataset",
    "generate_scene",
    "label_value",
    "load_ycb",
    "look_at",
    "object_catalogue",
    "parse_resolution",
    "passby_sequence",
    "read_ply",
    "render_frame",
    "render_truth",
    "scene_from_objects",
    "static_camera",
    "write_scene",
    "ycb_dir",
]
