"""The ONNX handle segmenter: the shipped model on a synthetic mug, bad model
files, tiny and degenerate objects, batching and the pipeline hook."""

from __future__ import annotations

import math

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from pointgrasp.config import PipelineConfig
from pointgrasp.io import Intrinsics
from pointgrasp.pipeline import ObjectCloud, Pipeline
from pointgrasp.segmentation import (
    DEFAULT_ARCH,
    MODEL_PATH,
    ModelError,
    OnnxPartSegmenter,
    prepare_object,
    resample_indices,
    table_frame,
)

pytestmark = pytest.mark.skipif(
    not MODEL_PATH.is_file(), reason=f"shipped model {MODEL_PATH} missing"
)

INTR = Intrinsics.d435()


@pytest.fixture(scope="module")
def segmenter():
    return OnnxPartSegmenter().load()


@pytest.fixture(scope="module")
def mug_frame():
    """A procedural mug alone on the table, its handle side-on to a wrist
    camera 0.35 m away, rendered with the D435 noise model."""
    from pointgrasp.synth.geometry import look_at
    from pointgrasp.synth.meshes import mug
    from pointgrasp.synth.scene import render_frame, scene_from_objects

    model = mug()
    yaw = math.radians(-20)  # handle on +x, turned a little toward the camera (-y)
    pose = np.eye(4)
    pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    scene = scene_from_objects([(model, pose)])
    aim = np.array([0.0, 0.0, 0.05])
    el, az = math.radians(45), math.radians(0)
    eye = aim + 0.35 * np.array(
        [math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el)]
    )
    frame = render_frame(scene, look_at(eye, aim), intrinsics=INTR, rng=np.random.default_rng(1))
    return frame


def _mug_cloud(frame):
    from pointgrasp.train.data import crops_from_frame

    cfg = PipelineConfig()
    cfg.handle.mode = "auto"
    crops = crops_from_frame(
        frame.depth_m, frame.labels, frame.gt, {1: ("mug", "procedural")}, INTR, cfg
    )
    crops = [c for c in crops if c.name == "mug"]
    assert crops, "the pipeline found no mug"
    return max(crops, key=lambda c: int(c.labels.sum()))


def test_shipped_model_labels_the_mug_handle(segmenter, mug_frame):
    crop = _mug_cloud(mug_frame)
    assert crop.labels.sum() > 100, "the test view must show the handle"
    (pred,) = segmenter.segment([ObjectCloud(crop.points, crop.plane)])
    assert pred.shape == crop.labels.shape and pred.dtype == np.uint8
    gt, pr = crop.labels.astype(bool), pred.astype(bool)
    iou = (gt & pr).sum() / (gt | pr).sum()
    assert iou >= 0.8, f"handle IoU {iou:.3f}"


def test_pipeline_switches_the_mug_to_handle_mode(segmenter, mug_frame):
    cfg = PipelineConfig()
    cfg.handle.mode = "auto"
    res = Pipeline(cfg, segmenter=segmenter).process(
        mug_frame.depth_m, INTR, gravity=mug_frame.gt["gravity_cam_mps2"], depth_scale=1.0
    )
    assert any(o.mode == "handle" for o in res.objects), [o.mode for o in res.objects]
    n = res.plane[:3] / np.linalg.norm(res.plane[:3])
    for o in res.objects:
        # docs/results.md: the grasp axis is parallel to the table, in handle mode too.
        assert abs(float(o.axis @ n)) < 1e-6, (o.mode, o.axis)


def test_handle_grasp_points_are_level_on_a_handle_that_rises_across():
    """Handle points whose height rises steeply across the handle (a mug's loop seen
    from one side): the paper's point and its mirror, snapped to the nearest handle
    point, are centimetres apart in height. The grasp stays parallel to the table, at
    the handle's centroid height."""
    from pointgrasp.pipeline import handle_grasp

    rng = np.random.default_rng(0)
    table = np.array([0.0, 0.0, -1.0, 0.5])  # camera 0.5 m above, looking down +z
    k = 2000
    x = rng.uniform(-0.007, 0.007, k)  # across the handle
    y = rng.uniform(-0.02, 0.02, k)  # along it
    height = 0.05 + 1.5 * x + rng.normal(0, 0.0003, k)
    pts = np.stack([x, y, 0.5 - height], axis=1).astype(np.float32)
    out = handle_grasp(pts, np.ones(k, dtype=bool), table, eps_m=0.01, min_points=5)
    assert out is not None
    gp, centroid, width, _ = out
    n = table[:3]
    assert 0.0 < width <= 0.0145
    assert np.allclose((gp - centroid) @ n, 0.0, atol=1e-9)  # both at the centroid's height


def test_batched_equals_one_by_one(segmenter, mug_frame):
    crop = _mug_cloud(mug_frame)
    rng = np.random.default_rng(0)
    other = (rng.normal(size=(500, 3)) * 0.02 + crop.points.mean(axis=0) + [0.1, 0, 0]).astype(
        np.float32
    )
    objs = [ObjectCloud(crop.points, crop.plane), ObjectCloud(other, crop.plane)]
    batched = segmenter.segment(objs)
    single = [segmenter.segment([o])[0] for o in objs]
    for a, b in zip(batched, single):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(segmenter.segment(objs)[0], batched[0])  # deterministic


def test_labels_are_the_thresholded_probabilities(segmenter, mug_frame):
    """segment() skips the point mapping when every sampled point is body (or
    handle); the labels must still equal thresholding every point's mapped
    probability."""
    crop = _mug_cloud(mug_frame)
    rng = np.random.default_rng(1)
    # The camera-facing half of a 3 cm ball resting on the table beside the mug.
    n = crop.plane[:3] / np.linalg.norm(crop.plane[:3])
    dirs = rng.normal(size=(6000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centre = crop.points.mean(axis=0) + np.array([0.12, 0.0, 0.0])
    centre = centre - n * (centre @ n + crop.plane[3] / np.linalg.norm(crop.plane[:3]) - 0.03)
    ball = centre + 0.03 * dirs[dirs @ centre > 0][:3000] * -1
    blob = ball.astype(np.float32)
    blob[5] = np.nan
    objs = [ObjectCloud(crop.points, crop.plane), ObjectCloud(blob, crop.plane)]
    labels = segmenter.segment(objs)
    probs = segmenter.handle_probability(objs)
    for lab, p in zip(labels, probs):
        np.testing.assert_array_equal(lab, (p > segmenter.threshold).astype(np.uint8))
    assert labels[0].any() and not labels[1].any()


@pytest.mark.parametrize("n", [0, 1, 2, 7, 300])
def test_objects_smaller_than_the_network_input_are_padded(segmenter, n):
    rng = np.random.default_rng(n)
    pts = (rng.normal(size=(n, 3)) * 0.01 + [0, 0, 0.4]).astype(np.float32)
    (labels,) = segmenter.segment([ObjectCloud(pts, np.array([0.0, -0.7071, -0.7071, 0.3]))])
    assert labels.shape == (n,)


def test_non_finite_points_are_labelled_body(segmenter):
    pts = (np.random.default_rng(0).normal(size=(50, 3)) * 0.01 + [0, 0, 0.4]).astype(np.float32)
    pts[3] = np.nan
    (labels,) = segmenter.segment([ObjectCloud(pts, np.array([0.0, -0.7071, -0.7071, 0.3]))])
    assert labels.shape == (50,) and labels[3] == 0


def test_empty_frame(segmenter):
    assert segmenter.segment([]) == []


def test_resampling_is_deterministic_and_covers_small_clouds():
    a = resample_indices(10, 1024)
    np.testing.assert_array_equal(a, resample_indices(10, 1024))
    assert set(a.tolist()) == set(range(10))
    b = resample_indices(5000, 1024)
    assert len(set(b.tolist())) == 1024


def test_table_frame_puts_z_on_the_plane_normal():
    plane = np.array([0.0, -0.6, -0.8, 0.3])
    pts = np.array([[0.0, 0.1, 0.5], [0.05, 0.1, 0.45]], np.float32)
    rot, origin = table_frame(pts, plane)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rot[2], plane[:3], atol=1e-12)
    np.testing.assert_allclose(origin @ plane[:3] + plane[3], 0.0, atol=1e-12)
    local = (pts - origin) @ rot.T
    np.testing.assert_allclose(
        local[:, 2], pts @ plane[:3] + plane[3], atol=1e-6
    )  # height above the table
    po = prepare_object(pts, plane)
    assert po.inputs["points"].shape == (DEFAULT_ARCH.num_points, 3)


def test_corrupt_model_raises_at_load(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"this is not a protobuf" * 10)
    seg = OnnxPartSegmenter(bad)  # lazy: nothing happens yet
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        seg.load()
    with pytest.raises(ModelError):
        seg.segment([ObjectCloud(np.zeros((3, 3), np.float32), np.array([0, 0, 1.0, 0]))])


def test_missing_model_raises(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        OnnxPartSegmenter(tmp_path / "nope.onnx").load()


def test_model_without_metadata_raises(tmp_path):
    x = helper.make_tensor_value_info("points", TensorProto.FLOAT, ["batch", 1024, 3])
    y = helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["batch", 1024, 3])
    g = helper.make_graph([helper.make_node("Identity", ["points"], ["logits"])], "g", [x], [y])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    path = tmp_path / "other.onnx"
    onnx.save(m, str(path))
    with pytest.raises(ModelError, match="metadata"):
        OnnxPartSegmenter(path).load()


def test_wrong_shaped_model_raises(tmp_path):
    m = onnx.load(str(MODEL_PATH))
    m.graph.input[0].type.tensor_type.shape.dim[1].dim_value = 512  # points: (batch, 512, 3)
    path = tmp_path / "wrong.onnx"
    onnx.save(m, str(path))
    with pytest.raises(ModelError):
        OnnxPartSegmenter(path).load()


def test_wrong_input_names_raise(tmp_path):
    m = onnx.load(str(MODEL_PATH))
    old = m.graph.input[1].name
    m.graph.input[1].name = "renamed"
    for node in m.graph.node:
        node.input[:] = ["renamed" if i == old else i for i in node.input]
    path = tmp_path / "renamed.onnx"
    onnx.save(m, str(path))
    with pytest.raises(ModelError, match="inputs"):
        OnnxPartSegmenter(path).load()


def test_segmenter_from_config():
    from pointgrasp.config import HandleConfig
    from pointgrasp.segmentation import segmenter_from_config

    assert segmenter_from_config(HandleConfig()) is None
    seg = segmenter_from_config(HandleConfig(mode="auto"))
    assert isinstance(seg, OnnxPartSegmenter) and seg.model_path == MODEL_PATH


def test_crop_sets_concatenate_cloud_by_cloud(tmp_path):
    from pointgrasp.train.data import Crop, CropSet, load_split

    rng = np.random.default_rng(3)

    def crops(n: int, name: str) -> list[Crop]:
        return [
            Crop(
                rng.normal(size=(5 + i, 3)).astype(np.float32),
                rng.integers(0, 2, 5 + i).astype(np.uint8),
                rng.normal(size=4),
                f"{name}{i}",
                "ycb",
                0.01 * i,
            )
            for i in range(n)
        ]

    a, b = crops(3, "a"), crops(2, "b")
    joined = CropSet.concat([CropSet.from_crops(a, [0, 0, 1]), CropSet.from_crops(b, [7, 8])])
    want = CropSet.from_crops(a + b, [0, 0, 1, 7, 8])
    assert len(joined) == 5
    for i in range(5):
        for got, exp in zip(joined.crop(i), want.crop(i)):
            np.testing.assert_array_equal(got, exp)
    assert joined.names.tolist() == want.names.tolist()
    assert joined.frame.tolist() == [0, 0, 1, 7, 8]
    joined.save(tmp_path / "j.npz")
    back = load_split(tmp_path / "j.npz")
    np.testing.assert_array_equal(back.offsets, want.offsets)


class _BadSegmenter:
    """Returns what a broken or mis-wired model might: ``make(clouds)``."""

    def __init__(self, make):
        self.make = make

    def segment(self, objects):
        return self.make(objects)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda objs: [np.zeros(len(o.points), np.uint8) for o in objs[:-1]], "masks for"),
        (lambda objs: [np.full(len(o.points), 0.1) for o in objs], "expected 0/1"),
        (lambda objs: [np.full(len(o.points), 2, np.int64) for o in objs], "outside 0"),
        (lambda objs: [np.zeros((len(o.points), 1), np.uint8) for o in objs], "shape"),
    ],
    ids=["one short", "probabilities", "a third class", "2-D"],
)
def test_a_segmenter_whose_output_is_not_one_0_1_label_per_point_is_an_error(
    mug_frame, make, match
):
    """A short list silently dropped objects; probabilities or a third class counted
    as "handle" for every point; a 2-D mask crashed in the middle of a frame."""
    from pointgrasp.segmentation import ModelError

    cfg = PipelineConfig()
    cfg.handle.mode = "auto"
    pipeline = Pipeline(cfg, segmenter=_BadSegmenter(make))
    with pytest.raises(ModelError, match=match):
        pipeline.process(
            mug_frame.depth_m, INTR, gravity=mug_frame.gt["gravity_cam_mps2"], depth_scale=1.0
        )


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("yaw_deg", [0, 35, 90])
def test_a_handle_lying_flat_is_measured_across_its_width(seed, yaw_deg):
    """A flat handle 14 mm across and 40 mm long, 0.3 mm of noise: its 3-D minor
    axis is the table normal, whose horizontal remainder is noise, and the point
    "closest in angle" to it could sit next to the centroid: widths of 6.6, 9.8 and
    25.4 mm came out. The footprint's minor axis and the farthest point of the cone
    around it measure the width."""
    from pointgrasp.pipeline import handle_grasp

    rng = np.random.default_rng(seed)
    table = np.array([0.0, 0.0, -1.0, 0.5])  # camera 0.5 m above, looking down +z
    k = 2000
    across, along = rng.uniform(-0.007, 0.007, k), rng.uniform(-0.02, 0.02, k)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    x, y = c * across - s * along, s * across + c * along
    pts = np.stack([x, y, 0.45 + rng.normal(0, 3e-4, k)], axis=1).astype(np.float32)
    out = handle_grasp(pts, np.ones(k, dtype=bool), table, eps_m=0.01, min_points=5)
    assert out is not None
    points, _, width, _ = out
    assert abs(width - 0.014) < 0.0015, width
    axis = (points[1] - points[0]) / width
    assert abs(axis @ np.array([c, s, 0.0])) > np.cos(np.radians(20.0)), axis  # across


def test_a_handle_wider_than_a_hand_holds_falls_back_to_the_simple_grasp(mug_frame):
    """A segmenter that takes a body for the handle (a pan's rim, an upright drill's
    body) gave handle-mode grasps 5-12 cm wide, where handles are at most about 5 cm
    across: such a grasp is the object's simple-mode one instead."""
    cfg = PipelineConfig()
    cfg.handle.mode = "auto"
    everything = _BadSegmenter(lambda objs: [np.ones(len(o.points), np.uint8) for o in objs])
    frame = Pipeline(cfg, segmenter=everything).process(
        mug_frame.depth_m, INTR, gravity=mug_frame.gt["gravity_cam_mps2"], depth_scale=1.0
    )
    body = max(frame.objects, key=lambda o: o.n_points)
    assert body.width > cfg.handle.max_handle_width_m  # the mug's body, 7.5 cm across
    assert body.mode == "simple"
    # Narrow enough, the same prediction is a handle grasp.
    cfg.handle.max_handle_width_m = 0.2
    frame = Pipeline(cfg, segmenter=everything).process(
        mug_frame.depth_m, INTR, gravity=mug_frame.gt["gravity_cam_mps2"], depth_scale=1.0
    )
    assert max(frame.objects, key=lambda o: o.n_points).mode == "handle"


def test_a_speck_among_scattered_predictions_is_not_a_handle():
    """28 isolated predicted points and a 5-point speck pass the count and fraction
    gates; DBSCAN keeps only the speck, and a 0.5 mm handle grasp came out of it (a
    full closure). The cluster the grasp is made on needs min_handle_points itself."""
    from pointgrasp.pipeline import handle_grasp

    rng = np.random.default_rng(0)
    plane = np.array([0.0, 0.0, -1.0, 0.5])  # a table at z = 0.5 m, facing the camera
    body = rng.uniform([-0.04, -0.04, 0.42], [0.04, 0.04, 0.49], size=(500, 3))
    grid = np.linspace(-0.04, 0.04, 7)
    scattered = np.stack(np.meshgrid(grid, grid[::2], [0.45]), -1).reshape(-1, 3)
    speck = np.array([0.0, 0.0, 0.43]) + rng.normal(0, 0.0005, (5, 3))
    pts = np.vstack([body, scattered, speck]).astype(np.float32)
    mask = np.zeros(len(pts), bool)
    mask[len(body) :] = True
    cfg = PipelineConfig()
    assert mask.sum() >= cfg.handle.min_handle_points
    assert mask.mean() >= cfg.handle.min_handle_fraction
    args = dict(eps_m=cfg.handle.dbscan_eps_m, min_points=cfg.handle.dbscan_min_points)
    assert handle_grasp(pts, mask, plane, **args) is not None  # the default: any 4
    assert handle_grasp(pts, mask, plane, **args, min_cluster_points=30) is None


def test_train_eval_only_checks_its_arguments_before_rendering(tmp_path, capsys):
    """A missing --model was found after minutes of rendering, with a traceback; a
    corrupt cached split and a --data-dir that is a file gave tracebacks too."""
    from pointgrasp.cli import main

    data = tmp_path / "data"
    frames = ["--test-frames", "1", "--heldout-frames", "1"]
    missing = str(tmp_path / "missing.onnx")
    assert main(["train", "--eval-only", "--data-dir", str(data), *frames, "--model", missing]) == 2
    assert "missing.onnx: handle model not found" in capsys.readouterr().err
    assert not data.exists()  # nothing was rendered
    data.mkdir()
    (data / "test_ycb.npz").write_bytes(b"junk")
    assert main(["train", "--eval-only", "--data-dir", str(data), *frames]) == 2
    assert "test_ycb.npz: cannot read this cached split" in capsys.readouterr().err
    a_file = tmp_path / "file"
    a_file.write_text("")
    assert main(["train", "--eval-only", "--data-dir", str(a_file), *frames]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_a_cached_split_is_reused_only_for_the_same_frame_count(tmp_path, capsys):
    """A split cached from 0 frames was reused by a later run asking for 300: empty
    tables, exit status 0."""
    from pointgrasp.train.cli import _split
    from pointgrasp.train.data import rendered_frames_of

    path = tmp_path / "test_heldout.npz"
    assert len(_split(tmp_path, "test_heldout", 0)) == 0
    assert rendered_frames_of(path) == 0
    one = _split(tmp_path, "test_heldout", 1)
    assert len(one) > 0 and rendered_frames_of(path) == 1
    assert "was rendered from 0 frames, not 1" in capsys.readouterr().err
    again = _split(tmp_path, "test_heldout", 1)  # now from the cache
    assert len(again) == len(one)
    assert "clouds from" in capsys.readouterr().err
