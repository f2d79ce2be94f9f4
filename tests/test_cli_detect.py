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
