"""`pointgrasp detect` end to end on a small Open3D-layout folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analytic import Camera, Shape, d435_noise, render
from pointgrasp.cli import main
from pointgrasp.io import Intrinsics, write_depth_png

INTR = Intrinsics.d435()
OBJECT_KEYS = {
    "id",
    "mode",
    "shape",
    "centroid",
    "grasp_points",
    "width",
    "axis",
    "box",
    "n_points",
    "confidence",
    "truncated",
}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    (root / "depth").mkdir()
    shapes = [
        Shape("sphere", (0.0, 0.0), (0.033,)),
        Shape("box", (0.12, 0.0), (0.05, 0.07, 0.05), 20),
    ]
    rng = np.random.default_rng(0)
    for i, dist in enumerate((0.35, 0.45)):
        depth = d435_noise(
            render(shapes, Camera.look_at((0.05, 0, 0.03), dist, 45), INTR), INTR, rng
        )
        write_depth_png(root / "depth" / f"{i:06d}.png", np.round(depth * 1000).astype(np.uint16))
    (root / "depth" / "000002.png").write_bytes(b"not a png")
    INTR.to_open3d_json(root / "camera_intrinsic.json")
    return root


def test_detect_writes_the_documented_schema(dataset, tmp_path, capsys):
    out = tmp_path / "r.jsonl"
    assert (
        main(["detect", str(dataset), "--out", str(out), "--overlays", str(tmp_path / "ov")]) == 0
    )
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["frame"] for x in lines] == ["000000", "000001"]  # the corrupt frame is skipped
    assert "000002" in capsys.readouterr().err  # ... and reported
    for rec in lines:
        assert set(rec) == {"frame", "plane", "objects", "rejected", "timings_ms"}
        assert len(rec["plane"]) == 4 and rec["plane"][3] > 0
        assert len(rec["objects"]) == 2
        for o in rec["objects"]:
            assert set(o) == OBJECT_KEYS
            assert set(o["box"]) == {"center", "extent", "rotation"}
            gp = np.array(o["grasp_points"])
            assert abs(np.linalg.norm(gp[1] - gp[0]) - o["width"]) < 1e-5
        assert "total" in rec["timings_ms"]
    assert sorted(p.name for p in (tmp_path / "ov").iterdir()) == ["000000.png", "000001.png"]


def test_detect_is_byte_identical_without_timings(dataset, tmp_path):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    assert main(["detect", str(dataset), "--out", str(a), "--no-timings"]) == 0
    assert main(["detect", str(dataset), "--out", str(b), "--no-timings"]) == 0
    assert a.read_bytes() == b.read_bytes()


def test_detect_single_png_needs_intrinsics(dataset, tmp_path, capsys):
    png = dataset / "depth" / "000000.png"
    assert main(["detect", str(png), "--out", str(tmp_path / "x.jsonl")]) == 2
    assert "intrinsics" in capsys.readouterr().err
    assert (
        main(
            [
                "detect",
                str(png),
                "--out",
                str(tmp_path / "x.jsonl"),
                "--intrinsics",
                str(dataset / "camera_intrinsic.json"),
            ]
        )
        == 0
    )


def test_detect_bad_config_is_reported(dataset, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[nope]\nx = 1\n")
    assert (
        main(["detect", str(dataset), "--out", str(tmp_path / "x.jsonl"), "--config", str(cfg)])
        == 2
    )
    assert "nope" in capsys.readouterr().err


def test_detect_checks_its_outputs_before_the_first_frame(dataset, tmp_path, capsys):
    """A directory as --out failed only after every frame was processed, with a
    traceback, and left a stray .part file beside it."""
    assert main(["detect", str(dataset), "--out", str(tmp_path)]) == 2
    assert "is a directory" in " ".join(capsys.readouterr().err.split())  # rich wraps
    not_a_dir = tmp_path / "overlays.txt"
    not_a_dir.write_text("")
    out = tmp_path / "r.jsonl"
    assert main(["detect", str(dataset), "--out", str(out), "--overlays", str(not_a_dir)]) == 2
    assert "--overlays" in " ".join(capsys.readouterr().err.split())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["overlays.txt"]


def test_an_interrupted_detect_leaves_no_half_written_results(dataset, tmp_path, monkeypatch):
    from pointgrasp.pipeline import Pipeline

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(Pipeline, "process", interrupted)
    assert main(["detect", str(dataset), "--out", str(tmp_path / "r.jsonl")]) == 130
    assert list(tmp_path.iterdir()) == []


def test_a_malformed_gravity_file_is_ignored_with_a_note(dataset, tmp_path, capsys):
    """As `pointgrasp run` reads the same dataset: a traceback in `detect` before."""
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    (copy / "gravity.jsonl").write_text("not json\n")
    assert main(["detect", str(copy), "--out", str(tmp_path / "r.jsonl")]) == 0
    assert "gravity.jsonl: ignored" in " ".join(capsys.readouterr().err.split())
