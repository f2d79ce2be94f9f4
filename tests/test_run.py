"""`pointgrasp run` end to end: a synthetic approach sequence, the pipeline, intent,
and the simulated glove over a real pty."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pointgrasp.cli import main
from pointgrasp.synth import DatasetSpec, generate_dataset


def _scene(tmp_path_factory, sequence: str, seed: int):
    out = tmp_path_factory.mktemp(sequence)
    spec = DatasetSpec(
        scenes=1,
        seed=seed,
        objects="procedural",
        sequence=sequence,
        frames=70,
        resolution=(424, 240),
        n_objects=3,
    )
    generate_dataset(out, spec)
    return next(p for p in sorted(out.iterdir()) if (p / "groundtruth.json").is_file())


@pytest.fixture(scope="module")
def approach(tmp_path_factory):
    return _scene(tmp_path_factory, "approach", 11)


@pytest.fixture(scope="module")
def passby(tmp_path_factory):
    return _scene(tmp_path_factory, "passby", 12)


def _events(path):
    return [json.loads(x) for x in path.read_text().splitlines()]


def test_approach_gives_one_grasp_on_the_target(approach, tmp_path):
    log = tmp_path / "events.jsonl"
    assert main(["run", "--source", str(approach), "--glove", "sim", "--log", str(log)]) == 0
    events = _events(log)
    grasps = [e for e in events if e["event"] == "grasp"]
    assert len(grasps) == 1, [e["event"] for e in events]
    g = grasps[0]
    assert g["sent"] is True and g["dwell_s"] >= 3.0
    gt = json.loads((approach / "groundtruth.json").read_text())
    frame = next(f for f in gt["frames"] if f["stem"] == g["frame"])
    target = next(
        o for o in frame["objects"] if o["instance_id"] == gt["sequence"]["target_instance"]
    )
    others = [o for o in frame["objects"] if o["instance_id"] != gt["sequence"]["target_instance"]]
    d_target = np.linalg.norm(np.subtract(g["centroid"], target["footprint"]["centre_m"]))
    for o in others:
        assert d_target < np.linalg.norm(np.subtract(g["centroid"], o["footprint"]["centre_m"]))
    assert 0 < g["motor_targets"]["flexion"] <= 1
    assert g["latency_ms"] < 50  # the benchmark holds the real < 10 ms target


def test_passby_gives_no_grasp(passby, tmp_path):
    log = tmp_path / "events.jsonl"
    assert main(["run", "--source", str(passby), "--glove", "sim", "--log", str(log)]) == 0
    assert not [e for e in _events(log) if e["event"] == "grasp"]


def test_dry_run_and_bad_source(approach, tmp_path, capsys):
    log = tmp_path / "e.jsonl"
    assert (
        main(
            [
                "run",
                "--source",
                str(approach),
                "--glove",
                "none",
                "--log",
                str(log),
                "--max-frames",
                "5",
            ]
        )
        == 0
    )
    assert main(["run", "--source", str(tmp_path / "missing"), "--glove", "none"]) == 2
    assert "missing" in capsys.readouterr().err


def test_a_single_depth_png_runs_with_intrinsics(approach, capsys):
    """docs/sources.md lists FILE.png as a source; it needs intrinsics, which `run` now
    takes (it named the flag in its error, without having it)."""
    png = str(approach / "depth" / "000000.png")
    intrinsics = str(approach / "camera_intrinsic.json")
    assert main(["run", "--source", png, "--glove", "none"]) == 2
    assert "--intrinsics" in capsys.readouterr().err
    assert main(["run", "--source", png, "--intrinsics", intrinsics, "--glove", "none"]) == 0
    assert "1 frames" in capsys.readouterr().err
