"""`pointgrasp eval` and the documentation that must track the code."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pointgrasp.cli import main
from pointgrasp.config import PipelineConfig
from pointgrasp.evaluate import chord_length
from pointgrasp.io import read_depth_png
from pointgrasp.synth import DatasetSpec, generate_dataset

ROOT = Path(__file__).resolve().parent.parent


def test_chord_length_of_square_and_circle():
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    assert chord_length(square, [0.5, 0.5], [1, 0]) == pytest.approx(1.0)
    assert chord_length(square, [0.5, 0.5], [1, 1]) == pytest.approx(math.sqrt(2))
    assert chord_length(square[::-1], [0.5, 0.25], [0, 1]) == pytest.approx(1.0)
    assert chord_length(square, [2.0, 2.0], [1, 0]) == 0.0
    circle = [[math.cos(a), math.sin(a)] for a in np.linspace(0, 2 * math.pi, 720, endpoint=False)]
    assert chord_length(circle, [0, 0], [0.3, 0.7]) == pytest.approx(2.0, abs=1e-4)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    spec = DatasetSpec(
        scenes=1,
        seed=5,
        objects=("sphere", "box", "lying_cylinder"),
        sequence="approach",
        frames=8,
        resolution=(640, 480),
    )
    generate_dataset(out, spec)
    return next(p for p in sorted(out.iterdir()) if (p / "groundtruth.json").is_file())


def test_detect_then_eval_scores_the_synthetic_scene(scene, tmp_path, capsys):
    res = tmp_path / "r.jsonl"
    assert main(["detect", str(scene), "--out", str(res)]) == 0
    assert main(["eval", str(scene), "--results", str(res), "--report", str(tmp_path / "rep")]) == 0
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    allrow = summary["per_object"]["ALL"]
    assert allrow["recall"] >= 0.9
    assert allrow["n"] >= 4
    assert allrow["width_rmse_cm"] < 1.0
    assert summary["precision"] >= 0.9
    assert (tmp_path / "rep" / "rmse_per_object.png").stat().st_size > 0
    assert "per object" in capsys.readouterr().out


def test_detect_masks_give_eval_a_handle_iou(tmp_path, capsys):
    """detect --masks writes the segmenter's part labels; eval --masks scores the
    mug's handle pixels against the ground-truth labels (paper Table I)."""
    spec = DatasetSpec(
        scenes=1, seed=11, objects=("mug", "sphere"), sequence="approach", frames=6, n_objects=2
    )
    generate_dataset(tmp_path / "data", spec)
    scene = next(p for p in sorted((tmp_path / "data").iterdir()) if p.is_dir())
    cfg = tmp_path / "handle.toml"
    cfg.write_text('[handle]\nmode = "auto"\n')
    res, masks = tmp_path / "r.jsonl", tmp_path / "masks"
    assert (
        main(["detect", str(scene), "--out", str(res), "--config", str(cfg), "--masks", str(masks)])
        == 0
    )
    label = read_depth_png(next(masks.glob("*.png")))
    assert label.dtype == np.uint16 and label.max() >= 4  # (id + 1) * 4 + part
    rep = tmp_path / "rep"
    argv = ["eval", str(scene), "--results", str(res), "--masks", str(masks), "--report", str(rep)]
    assert main(argv) == 0
    mug = json.loads((rep / "summary.json").read_text())["per_object"]["mug"]
    assert mug["handle_iou"] > 0.5, mug
    assert "sphere" not in json.loads((rep / "summary.json").read_text())["per_object"] or (
        "handle_iou" not in json.loads((rep / "summary.json").read_text())["per_object"]["sphere"]
    )
    assert "Table I" in capsys.readouterr().out


def test_eval_without_groundtruth_is_a_clear_error(tmp_path, capsys):
    assert main(["eval", str(tmp_path), "--results", str(tmp_path / "x.jsonl")]) == 2
    assert "groundtruth.json" in capsys.readouterr().out


def test_config_doc_lists_every_key():
    doc = (ROOT / "docs" / "config.md").read_text()
    cfg = PipelineConfig()
    for section in dataclasses.fields(cfg):
        assert f"[{section.name}]" in doc, section.name
        for f in dataclasses.fields(getattr(cfg, section.name)):
            assert f"`{f.name}`" in doc, f"{section.name}.{f.name} missing from docs/config.md"


def test_eval_refuses_results_it_cannot_score(scene, tmp_path, capsys):
    """Malformed results gave tracebacks; one results file for a folder of scenes was
    scored against every scene (their frame stems repeat) and gave wrong figures."""
    import shutil

    bad = tmp_path / "bad.jsonl"
    for text, why in (("garbage\n", "not JSON"), ('{"frame": "000000"}\n', "no 'objects'")):
        bad.write_text(text)
        assert main(["eval", str(scene), "--results", str(bad)]) == 2
        assert why in " ".join(capsys.readouterr().out.split())
    two = tmp_path / "two"
    for name in ("scene_a", "scene_b"):
        shutil.copytree(scene, two / name)
    res = tmp_path / "r.jsonl"
    assert main(["detect", str(scene), "--out", str(res)]) == 0
    assert main(["eval", str(two), "--results", str(res)]) == 2
    assert "must be a folder" in " ".join(capsys.readouterr().out.split())
    assert main(["eval", str(tmp_path / "nowhere"), "--results", str(res)]) == 2
    assert main(["eval", str(scene), "--results", str(res), "--masks", str(tmp_path / "no")]) == 2


def test_eval_scores_the_scenes_dataset_json_lists(scene, tmp_path, capsys):
    """A folder with a dataset.json is scored by its index: a stray scene folder
    beside the dataset (an older run's) is not read as part of it."""
    import shutil

    from pointgrasp.evaluate import _datasets

    ds = tmp_path / "ds"
    shutil.copytree(scene.parent, ds)
    shutil.copytree(ds / scene.name, ds / "scene_0009")  # stale, not in dataset.json
    res = tmp_path / "res"
    res.mkdir()
    assert main(["detect", str(ds / scene.name), "--out", str(res / f"{scene.name}.jsonl")]) == 0
    assert [p.name for p in _datasets(ds)] == [scene.name]
    assert main(["eval", str(ds), "--results", str(res)]) == 0
    capsys.readouterr()
    # A listed scene that is missing is an error, not silently skipped.
    index = json.loads((ds / "dataset.json").read_text())
    (ds / "dataset.json").write_text(json.dumps({**index, "scenes": [scene.name, "scene_0001"]}))
    assert main(["eval", str(ds), "--results", str(res)]) == 2
    assert "scene_0001 but it has no groundtruth.json" in " ".join(capsys.readouterr().out.split())
    (ds / "dataset.json").write_text(json.dumps({**index, "scenes": ["../elsewhere"]}))
    assert main(["eval", str(ds), "--results", str(res)]) == 2
    # Without an index, every folder with a groundtruth.json is a scene.
    (ds / "dataset.json").unlink()
    assert [p.name for p in _datasets(ds)] == [scene.name, "scene_0009"]


@pytest.mark.parametrize("name", ["hammer", "fork", "box"])
def test_a_grasp_across_the_true_footprint_scores_no_width_error(name, tmp_path):
    """The true width is the mesh's own cross-section, for procedural objects too (rebuilt
    from their recorded params): a hammer's footprint hull is 8 cm across where its
    handle is 3 cm."""
    from pointgrasp import synth
    from pointgrasp.evaluate import evaluate
    from pointgrasp.io import Intrinsics
    from pointgrasp.synth import meshes
    from pointgrasp.synth.scene import _place

    model = meshes.make_procedural(name, np.random.default_rng(3))
    pose, _ = _place(model, np.eye(3), 0.4, (0.0, 0.0))
    camera = synth.static_camera(synth.look_at([0.0, -0.25, 0.35], [0, 0, 0]), target_instance=1)
    folder = synth.write_scene(
        tmp_path / name,
        synth.scene_from_objects([(model, pose)]),
        camera,
        intrinsics=Intrinsics.d435(),
        sensor=synth.D435Config(),
        noise=False,
    )
    frame = json.loads((folder / "groundtruth.json").read_text())["frames"][0]
    fp = frame["objects"][0]["footprint"]  # camera frame
    centre, axis, width = np.array(fp["centre_m"]), np.array(fp["axes"][1]), fp["width_m"][1]
    centroid = centre - 0.5 * fp["height_m"] * np.array(frame["down_cam"])
    detection = {
        "id": 0,
        "centroid": centroid.tolist(),
        "grasp_points": [
            (centre - axis * width / 2).tolist(),
            (centre + axis * width / 2).tolist(),
        ],
        "axis": axis.tolist(),
        "width": width,
        "mode": "body",
        "shape": "box",
        "n_points": 1000,
    }
    results = folder / "det.jsonl"
    results.write_text(json.dumps({"frame": "000000", "objects": [detection]}) + "\n")
    (match,) = evaluate(folder, results, min_visible_px=1).matches
    assert match.true_width_m == pytest.approx(width, abs=5e-4)
