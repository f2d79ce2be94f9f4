"""``pointgrasp.synth``: sensor model, ground truth, trajectories, labels,
the written dataset (read back with Open3D), determinism and bad input."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from pointgrasp import synth
from pointgrasp.geometry import depth_to_points
from pointgrasp.io import Intrinsics, open_dataset, read_depth_png
from pointgrasp.synth import meshes as pm
from pointgrasp.synth import scene as sc
from pointgrasp.synth import writer
from pointgrasp.synth.cli import main as cli_main
from pointgrasp.synth.geometry import footprint, rotation_about, transform

INTR = Intrinsics.d435(424, 240)


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# --------------------------------------------------------------------------- sensor model


@pytest.mark.parametrize("z_m", [0.3, 0.6, 1.0])
def test_noise_sigma_matches_the_d435_model(z_m: float) -> None:
    intr = Intrinsics.d435()
    cfg = synth.D435Config(
        shadow=False, grazing_dropout=False, range_limits=False, dropout_rate=0.0, quantize=False
    )
    truth = np.full((intr.height, intr.width), z_m, dtype=np.float32)
    depth = synth.apply_depth_model(
        truth, intrinsics=intr, config=cfg, rng=np.random.default_rng(int(z_m * 10))
    )
    err = depth.astype(np.float64) - z_m
    model = float(synth.axial_sigma_m(z_m, fx_px=intr.fx))
    assert abs(err.std() / model - 1.0) < 0.10
    assert abs(err.mean()) < 0.1 * model
    # Intel's figures at 848x480: ~0.3 mm at 0.3 m, 3.8 mm at 1 m.
    assert model == pytest.approx(z_m**2 * 0.08 / (intr.fx * 0.05))
    # Spatially correlated over a few pixels, independent far apart.
    e = err / model
    assert np.mean(e[:, 1:] * e[:, :-1]) > 0.5
    assert abs(np.mean(e[:, 10:] * e[:, :-10])) < 0.05


def test_quantisation_range_and_dropout() -> None:
    intr = Intrinsics.d435()
    truth = np.linspace(0.05, 3.5, intr.width * intr.height, dtype=np.float32).reshape(
        intr.height, intr.width
    )
    cfg = synth.D435Config(shadow=False, grazing_dropout=False, dropout_rate=0.01)
    depth = synth.apply_depth_model(
        truth, intrinsics=intr, config=cfg, rng=np.random.default_rng(1)
    )
    valid = depth > 0
    mm = depth[valid].astype(np.float64) * 1000.0
    np.testing.assert_allclose(mm, np.round(mm), atol=1e-3)
    min_range = cfg.min_range_m(intr.fx)
    assert 0.16 < min_range < 0.18  # ~0.17 m at 848x480
    assert synth.D435Config().min_range_m(Intrinsics.d435(1280, 720).fx) == pytest.approx(
        0.267, abs=0.01
    )
    assert depth[valid].min() >= min_range - 0.001 and depth[valid].max() <= 3.0 + 0.001
    in_range = (truth > min_range + 0.01) & (truth < 2.7)  # 4 sigma inside the limits
    assert abs((~valid[in_range]).mean() - 0.01) < 0.003


def test_stereo_shadow_falls_left_of_objects() -> None:
    box = pm.box((0.06, 0.06, 0.12))
    scene = synth.scene_from_objects([(box, transform(translation=[0.0, 0.05, 0.0]))])
    wfc = synth.look_at([0.0, -0.25, 0.3], [0.0, 0.05, 0.03])
    cfg = synth.D435Config(
        noise=False,
        grazing_dropout=False,
        range_limits=False,
        dropout_rate=0.0,
        quantize=False,
        color_noise_sigma=0.0,
    )
    depth, _, labels, _ = synth.render_frame(scene, wfc, intrinsics=INTR, sensor=cfg)
    truth = synth.render_truth(scene, wfc, INTR)
    # Table pixels only: the table's own edge also shadows the floor beyond it.
    shadowed = (truth.mesh_id == 1) & (depth == 0)
    assert shadowed.sum() > 20
    v, u = np.nonzero(shadowed)
    assert (labels[v, u] == 0).all()  # the shadow falls on the table
    obj = labels // 4 == 1
    # Every shadowed pixel has the object close on its right, none on its left.
    right = np.array([obj[r, c + 1 : c + 25].any() for r, c in zip(v, u)])
    left = np.array([obj[r, max(c - 3, 0) : c].any() for r, c in zip(v, u)])
    assert right.all() and not left.any()


def test_docs_quote_the_range_and_noise_the_code_computes() -> None:
    # docs/dataset.md and the sensor module doc quote numbers for the
    # generator's own intrinsics (HFOV 87 deg), recomputed here from the code.
    from pointgrasp.synth import sensor

    docs = (Path(__file__).resolve().parent.parent / "docs" / "dataset.md").read_text()
    texts = {
        "docs/dataset.md": " ".join(docs.split()),
        "sensor.py": " ".join(sensor.__doc__.split()),
    }
    cfg = synth.D435Config()
    expected = [
        f"{cfg.min_range_m(Intrinsics.d435(w, h).fx):.3f} m at {w}x{h}"
        for w, h in ((848, 480), (1280, 720), (424, 240))
    ]
    fx = Intrinsics.d435().fx
    expected += [
        f"{float(synth.axial_sigma_m(0.3, fx_px=fx)) * 1e3:.2f} mm at 0.3 m",
        f"{float(synth.axial_sigma_m(1.0, fx_px=fx)) * 1e3:.1f} mm at 1 m",
        f"fx = {fx:.1f} px",
    ]
    for where, text in texts.items():
        for quote in expected:
            assert quote in text, f"{where} should say {quote!r}"


# --------------------------------------------------------------------------- ground truth


def test_procedural_footprints_are_exact_and_match_the_mesh() -> None:
    yaw = 0.6
    box = pm.box((0.08, 0.05, 0.1))
    cyl = pm.lying_cylinder(0.02, 0.15)
    sph = pm.sphere(0.03)
    poses = [
        transform(rotation_about([0, 0, 1], yaw), [0.1, 0.0, 0.0]),
        transform(rotation_about([0, 0, 1], -0.3), [-0.1, 0.1, 0.0]),
        transform(None, [-0.1, -0.1, 0.0]),
    ]
    scene = synth.scene_from_objects([(box, poses[0]), (cyl, poses[1]), (sph, poses[2])])
    fb, fc, fs = (o.footprint for o in scene.objects)
    np.testing.assert_allclose(fb.width_m, [0.08, 0.05])
    np.testing.assert_allclose(abs(fb.axes[0] @ [math.cos(yaw), math.sin(yaw), 0]), 1.0, atol=1e-9)
    np.testing.assert_allclose(fc.width_m, [0.15, 0.04])
    np.testing.assert_allclose(fs.width_m, [0.06, 0.06])
    assert fb.exact and fs.symmetric and not fc.symmetric
    # The mesh-based computation (used for YCB) agrees up to tessellation.
    for obj, exact in zip(scene.objects, (fb, fc, fs)):
        v = (
            obj.model.mesh.vertices_m.astype(np.float64) @ obj.world_from_object[:3, :3].T
            + obj.world_from_object[:3, 3]
        )
        mesh_fp = footprint(v, obj.model.mesh.triangles)
        np.testing.assert_allclose(mesh_fp.width_m, exact.width_m, atol=2e-4)
        np.testing.assert_allclose(mesh_fp.centre_m, exact.centre_m, atol=2e-4)
        assert mesh_fp.height_m == pytest.approx(exact.height_m, abs=2e-4)


def test_handle_width_counts_only_the_handle_triangles() -> None:
    # The handle is sliced with the whole mesh's vertex array (Mesh.part keeps
    # every vertex); at the identity pose the screwdriver's shaft vertices lie
    # on the slice plane and must not widen the handle.
    m = pm.make_procedural("screwdriver", np.random.default_rng(0))
    handle = synth.scene_from_objects([(m, np.eye(4))]).objects[0].handle
    assert handle is not None
    assert (handle.footprint.width_m <= handle.footprint.extent_m + 1e-9).all()
    assert handle.footprint.width_m[0] == pytest.approx(handle.length_m, abs=1e-6)
    # A vertex on the plane that no triangle uses changes nothing.
    box = pm.box((0.04, 0.02, 0.02)).mesh
    v = box.vertices_m.astype(np.float64)
    fp = footprint(v, box.triangles)
    v_extra = np.vstack([v, [[0.5, 0.0, 0.01]]])
    np.testing.assert_allclose(footprint(v_extra, box.triangles).width_m, fp.width_m)


def test_frame_groundtruth_is_consistent_in_the_camera_frame() -> None:
    mug = pm.mug()
    scene = synth.scene_from_objects(
        [(mug, transform(rotation_about([0, 0, 1], 1.0), [0.0, 0.0, 0.0]))]
    )
    wfc = synth.look_at([0.05, -0.25, 0.25], [0.0, 0.0, 0.05], roll_rad=0.1)
    _, _, labels, gt = synth.render_frame(
        scene, wfc, intrinsics=INTR, noise=False, target_instance=1
    )
    a, b, c, d = gt["table_plane_cam"]
    n = np.array([a, b, c])
    assert np.linalg.norm(n) == pytest.approx(1.0) and d > 0
    down = np.array(gt["down_cam"])
    np.testing.assert_allclose(down, -n, atol=1e-6)
    np.testing.assert_allclose(gt["gravity_cam_mps2"], -9.81 * down, atol=1e-5)
    o = gt["objects"][0]
    cfo = np.array(o["camera_from_object"])
    np.testing.assert_allclose(
        cfo, np.linalg.inv(wfc) @ scene.objects[0].world_from_object, atol=1e-6
    )
    axes = np.array(o["footprint"]["axes"])
    np.testing.assert_allclose(axes @ n, 0.0, atol=1e-6)  # parallel to the table
    centre = np.array(o["footprint"]["centre_m"])
    assert n @ centre + d == pytest.approx(0.0, abs=1e-6)  # on the table
    h = o["handle"]
    assert h is not None and h["width_m"] > 0.005 and h["length_m"] > 0.02
    hc = np.array(h["centroid_m"])
    # The mug handle sticks out: its centroid is farther from the body axis than the body radius.
    body_axis = centre
    radial = (hc - body_axis) - ((hc - body_axis) @ n) * n
    assert np.linalg.norm(radial) > mug.params["radius_m"]
    assert (
        o["visible_px"] == (labels // 4 == 1).sum()
        and o["handle_visible_px"] == (labels == 5).sum() > 0
    )
    assert gt["target_distance_m"] == pytest.approx(
        np.linalg.norm(scene.objects[0].aim_point_m() - wfc[:3, 3]), abs=1e-6
    )


# --------------------------------------------------------------------------- trajectories


def _project(aim: np.ndarray, wfc: np.ndarray, intr: Intrinsics) -> tuple[float, float, float]:
    p = np.linalg.inv(wfc) @ [*aim, 1.0]
    return intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy, p[2]


def test_approach_sequence_hovers_then_closes_in() -> None:
    rng = np.random.default_rng(4)
    scene = synth.generate_scene(rng, objects="procedural", n_objects=3)
    seq = synth.approach_sequence(scene, rng)
    assert seq.kind == "approach" and seq.target_instance is not None
    np.testing.assert_allclose(np.diff(seq.timestamps_s), 1 / 30, atol=1e-9)
    aim = scene.object(seq.target_instance).aim_point_m()
    dist = np.linalg.norm(seq.world_from_camera[:, :3, 3] - aim, axis=1)
    assert dist[0] == pytest.approx(0.6, abs=0.03) and dist[-1] == pytest.approx(0.15, abs=0.02)
    hover = np.abs(dist - 0.25) < 0.015
    assert hover.sum() / 30.0 >= 4.0
    # The target stays in view, the camera above the table, 20-70 deg up.
    for wfc in seq.world_from_camera:
        u, v, z = _project(aim, wfc, INTR)
        assert 0 <= u < INTR.width and 0 <= v < INTR.height and z > 0
    elev = np.degrees(np.arcsin((seq.world_from_camera[:, 2, 3] - aim[2]) / dist))
    assert elev.min() > 19.0 and elev.max() < 71.0
    # At rest during the hover the accelerometer reads ~gravity.
    assert np.abs(seq.accel_world_mps2[hover]).max() < 1.0
    fewer = synth.approach_sequence(scene, np.random.default_rng(4), frames=5)
    assert len(fewer) == 5 and fewer.timestamps_s[-1] > 7.0


def test_passby_never_stops() -> None:
    rng = np.random.default_rng(5)
    scene = synth.generate_scene(rng, objects="procedural", n_objects=2)
    seq = synth.passby_sequence(scene, rng)
    assert seq.target_instance is None
    step = np.linalg.norm(np.diff(seq.world_from_camera[:, :3, 3], axis=0), axis=1)
    assert step.min() > 0.2 / 30 and len(seq) > 40


# --------------------------------------------------------------------------- scenes and labels


def test_scenes_rest_stably_without_overlap(ycb_root: str) -> None:
    for seed in range(3):
        scene = synth.generate_scene(
            np.random.default_rng(seed),
            objects="all",
            n_objects=5,
            clutter=True,
            ycb_folder=ycb_root,
        )
        assert 1 <= len(scene.objects) <= 5
        hulls = []
        for o in scene.objects:
            v = (
                o.model.mesh.vertices_m.astype(np.float64) @ o.world_from_object[:3, :3].T
                + o.world_from_object[:3, 3]
            )
            assert v[:, 2].min() == pytest.approx(0.0, abs=1e-6)  # resting on the table
            hulls.append(v[:, :2])
        for i in range(len(hulls)):
            for j in range(i + 1, len(hulls)):
                assert not sc._overlap(
                    hulls[i][pm_hull(hulls[i])], hulls[j][pm_hull(hulls[j])], 0.0
                )
    sugar = synth.load_ycb("004_sugar_box", ycb_root)
    assert len(sugar.lying_poses) >= 2  # the scan pose plus at least one side
    ball = synth.load_ycb("056_tennis_ball", ycb_root)
    assert len(ball.lying_poses) == 1  # a ball has no other stable side


def pm_hull(xy: np.ndarray) -> np.ndarray:
    from pointgrasp.geometry import convex_hull_2d

    return convex_hull_2d(np.ascontiguousarray(xy))


# Handle surface-area fraction and (length, width across) of every YCB handle
# object's labelled handle, as reviewed by rendering: a change to
# handle_rules.json or to the meshes must be deliberate.
YCB_HANDLES = {
    "019_pitcher_base": (0.122, 0.180, 0.029),
    "025_mug": (0.053, 0.058, 0.014),
    "028_skillet_lid": (0.205, 0.142, 0.022),
    "030_fork": (0.522, 0.097, 0.017),
    "031_spoon": (0.436, 0.100, 0.017),
    "032_knife": (0.449, 0.090, 0.016),
    "035_power_drill": (0.243, 0.117, 0.044),
    "043_phillips_screwdriver": (0.855, 0.117, 0.033),
    "048_hammer": (0.640, 0.282, 0.034),
}


def test_ycb_handle_labels_are_pinned(ycb_root: str) -> None:
    from pointgrasp.synth.geometry import handle_geometry

    index = json.loads((Path(ycb_root) / "objects.json").read_text())
    assert {e["name"] for e in index if e["category"] == "handle"} == set(YCB_HANDLES)
    for name, (fraction, length_m, width_m) in YCB_HANDLES.items():
        mesh = synth.load_ycb(name, ycb_root).mesh
        area = mesh.triangle_areas()
        handle = mesh.part_labels == synth.HANDLE
        assert area[handle].sum() / area.sum() == pytest.approx(fraction, abs=0.005), name
        h = handle_geometry(mesh.vertices_m, mesh.triangles[handle])
        assert h.length_m == pytest.approx(length_m, abs=0.002), name
        assert h.footprint.width_m[1] == pytest.approx(width_m, abs=0.002), name
    # The mug's handle is entirely outside the body's outer wall (r = 41 mm).
    mug = synth.load_ycb("025_mug", ycb_root).mesh
    c = mug.triangle_centroids()[mug.part_labels == synth.HANDLE]
    assert (np.hypot(c[:, 0] + 0.0207, c[:, 1] - 0.0173) > 0.0415).all()


def _root(parent: np.ndarray, a: int) -> int:
    """Union-find root of ``a``, halving the path."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = int(parent[a])
    return a


def test_each_ycb_handle_is_one_piece_of_its_mesh(ycb_root: str) -> None:
    """A handle is one connected surface: a rule that also catches a separate piece (the
    hammer's claw tip, 6 cm from its handle) labels pixels on the steel head as handle."""
    for name in YCB_HANDLES:
        mesh = synth.load_ycb(name, ycb_root).mesh
        handle = np.flatnonzero(mesh.part_labels == synth.HANDLE)
        tris = mesh.triangles[handle].astype(np.int64)
        parent = np.arange(len(mesh.vertices_m))
        for a, b, c in tris:
            ra = _root(parent, int(a))
            parent[_root(parent, int(b))] = ra
            parent[_root(parent, int(c))] = ra
        roots = np.array([_root(parent, int(t[0])) for t in tris])
        area = mesh.triangle_areas()[handle]
        per_piece = np.bincount(np.unique(roots, return_inverse=True)[1], weights=area)
        # Scanning crumbs of a few square millimetres are allowed.
        assert per_piece.sum() - per_piece.max() < 1e-4, (name, np.sort(per_piece)[::-1][:3])


def _handle_distance(obj: sc.PlacedObject, points_world: np.ndarray) -> np.ndarray:
    o3d = pytest.importorskip("open3d")
    part = obj.model.mesh.part(pm.HANDLE)
    assert part is not None
    v = (
        part.vertices_m.astype(np.float64) @ obj.world_from_object[:3, :3].T
        + obj.world_from_object[:3, 3]
    )
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(part.triangles))
    return rs.compute_distance(o3d.core.Tensor(points_world.astype(np.float32))).numpy()


@pytest.mark.parametrize("name", ["mug", "pan", "025_mug", "048_hammer", "035_power_drill"])
def test_handle_pixels_lie_on_handle_triangles(name: str, request: pytest.FixtureRequest) -> None:
    folder = request.getfixturevalue("ycb_root") if name[0].isdigit() else None
    rng = np.random.default_rng(11)
    scene = synth.generate_scene(rng, objects=[name], clutter=False, ycb_folder=folder)
    obj = scene.objects[0]
    aim = obj.aim_point_m()
    for az in (0.3, 2.5):
        eye = aim + 0.35 * np.array(
            [math.sin(az) * math.cos(0.9), -math.cos(az) * math.cos(0.9), math.sin(0.9)]
        )
        wfc = synth.look_at(eye, aim)
        depth, _, labels, _ = synth.render_frame(scene, wfc, intrinsics=INTR, noise=False)
        pts, pix = depth_to_points(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy)
        world = pts.astype(np.float64) @ wfc[:3, :3].T + wfc[:3, 3]
        lab = labels.ravel()[pix]
        handle = lab == synth.label_value(obj.instance_id, synth.HANDLE)
        body = lab == synth.label_value(obj.instance_id, synth.BODY)
        if handle.sum() < 10:
            continue
        assert _handle_distance(obj, world[handle]).max() < 5e-4
        # ...and body pixels are not on the handle (far from it, bar the seam).
        assert np.median(_handle_distance(obj, world[body])) > 2e-3
        break
    else:
        pytest.fail(f"{name}: the handle is not visible from either test view")


# --------------------------------------------------------------------------- dataset output


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "out"
    spec = writer.DatasetSpec(
        scenes=2, seed=3, objects="procedural", frames=3, resolution=(424, 240)
    )
    writer.generate_dataset(out, spec)
    return out


def test_written_dataset_reads_back_with_open3d(small_dataset: Path) -> None:
    o3d = pytest.importorskip("open3d")
    index = json.loads((small_dataset / "dataset.json").read_text())
    assert index["complete"] and index["scenes"] == ["scene_0000", "scene_0001"]
    scene_dir = small_dataset / "scene_0000"
    intr_o3d = o3d.io.read_pinhole_camera_intrinsic(str(scene_dir / "camera_intrinsic.json"))
    assert (intr_o3d.width, intr_o3d.height) == (424, 240)
    np.testing.assert_allclose(intr_o3d.intrinsic_matrix, INTR.matrix)
    ds = open_dataset(scene_dir)
    assert len(ds) == 3 and ds.intrinsics == INTR
    gt = json.loads((scene_dir / "groundtruth.json").read_text())
    assert len(gt["frames"]) == 3
    for frame in ds:
        depth_o3d = o3d.io.read_image(str(scene_dir / "depth" / f"{frame.stem}.png"))
        cloud = o3d.geometry.PointCloud.create_from_depth_image(
            depth_o3d, intr_o3d, depth_scale=1000.0, depth_trunc=1000.0
        )
        theirs = np.asarray(cloud.points)
        ours, _ = depth_to_points(
            frame.depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, depth_scale=1000.0
        )
        assert len(ours) == len(theirs) > 1000
        # Both keep the pixels with depth in row-major order.
        np.testing.assert_allclose(ours.astype(np.float64), theirs, atol=1e-5)
        color = np.asarray(o3d.io.read_image(str(scene_dir / "color" / f"{frame.stem}.jpg")))
        assert color.shape == (240, 424, 3) and frame.color is not None
        labels = read_depth_png(scene_dir / "labels" / f"{frame.stem}.png")
        ids = {o["instance_id"] for o in gt["objects"]}
        assert set(np.unique(labels // 4)) <= ids | {0}
        assert set(np.unique(labels % 4)) <= {0, 1}


def test_same_seed_same_bytes(small_dataset: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    writer.generate_dataset(
        again,
        writer.DatasetSpec(scenes=2, seed=3, objects="procedural", frames=3, resolution=(424, 240)),
    )
    assert _tree_digest(again) == _tree_digest(small_dataset)
    other = tmp_path / "other"
    writer.generate_dataset(
        other,
        writer.DatasetSpec(scenes=1, seed=4, objects="procedural", frames=3, resolution=(424, 240)),
    )
    assert (
        _tree_digest(other)["scene_0000/groundtruth.json"]
        != _tree_digest(small_dataset)["scene_0000/groundtruth.json"]
    )


def test_cli_writes_a_dataset_and_reports_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli"
    argv = [
        "synth",
        str(out),
        "--scenes",
        "1",
        "--seed",
        "1",
        "--objects",
        "procedural",
        "--frames",
        "2",
        "--resolution",
        "424x240",
        "--no-noise",
        "--sequence",
        "passby",
    ]
    assert cli_main(argv) == 0
    gt = json.loads((out / "scene_0000" / "groundtruth.json").read_text())
    assert gt["sequence"]["kind"] == "passby" and gt["sensor"]["enabled"] is False
    assert cli_main(argv) == 2  # the scenes exist now
    assert "already holds" in capsys.readouterr().err
    assert (
        cli_main(
            [
                "synth",
                str(tmp_path / "bad"),
                "--scenes",
                "1",
                "--seed",
                "1",
                "--resolution",
                "800x600",
            ]
        )
        == 2
    )
    assert "not a D435 depth mode" in capsys.readouterr().err


def _synth_argv(out: Path, scenes: int, seed: int, *extra: str) -> list[str]:
    return [
        "synth",
        str(out),
        "--scenes",
        str(scenes),
        "--seed",
        str(seed),
        "--objects",
        "procedural",
        "--frames",
        "1",
        "--resolution",
        "424x240",
        "--no-noise",
        *extra,
    ]


def test_overwrite_replaces_every_scene_of_the_old_dataset(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert cli_main(_synth_argv(out, 3, 1)) == 0
    # Things the generator did not write: a scene-like folder without its
    # ground truth, a folder of another name, a file. They must survive.
    (out / "scene_0005").mkdir()
    (out / "scene_0005" / "mine.txt").write_text("keep")
    (out / "notes").mkdir()
    (out / "README.txt").write_text("keep")
    assert cli_main(_synth_argv(out, 1, 2, "--overwrite")) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "README.txt",
        "dataset.json",
        "notes",
        "scene_0000",
        "scene_0005",
    ]
    assert (out / "scene_0005" / "mine.txt").read_text() == "keep"
    gt = json.loads((out / "scene_0000" / "groundtruth.json").read_text())
    assert gt["generator"]["seed"] == 2
    # Without --overwrite, any old scene (not only those the new run would
    # reuse) makes the folder taken.
    (out / "dataset.json").unlink()
    shutil.move(out / "scene_0000", out / "scene_0003")
    with pytest.raises(synth.SynthError, match="already holds scene_0003"):
        writer.generate_dataset(out, writer.DatasetSpec(scenes=1, seed=1, objects="procedural"))
    # A folder the new run needs that the generator did not write is refused,
    # and nothing is deleted.
    spec = writer.DatasetSpec(
        scenes=6, seed=1, objects="procedural", frames=1, resolution=(424, 240), noise=False
    )
    with pytest.raises(synth.SynthError, match="scene_0005 is not a scene written by"):
        writer.generate_dataset(out, spec, overwrite=True)
    assert (out / "scene_0003" / "groundtruth.json").is_file()
    assert (out / "scene_0005" / "mine.txt").is_file()


def test_an_overwrite_that_fails_keeps_the_old_dataset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An --overwrite run that failed on its first scene (a mistyped --ycb-dir) had
    already deleted every old scene; one that fails part way keeps every old scene
    it has not replaced yet."""
    out = tmp_path / "ds"
    assert cli_main(_synth_argv(out, 3, 1)) == 0
    before = {p.name: (p / "groundtruth.json").read_bytes() for p in out.glob("scene_*")}
    index = (out / "dataset.json").read_bytes()
    missing = str(tmp_path / "no_such_ycb")
    argv = [*_synth_argv(out, 3, 2, "--overwrite"), "--objects", "ycb", "--ycb-dir", missing]
    assert cli_main(argv) == 2
    assert (out / "dataset.json").read_bytes() == index
    assert {p.name: (p / "groundtruth.json").read_bytes() for p in out.glob("scene_*")} == before
    # Stopped while rendering the second scene: the first is new, the others old.
    real = writer.write_scene
    calls = []

    def stop_on_the_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(writer, "write_scene", stop_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        writer.generate_dataset(
            out,
            writer.DatasetSpec(
                scenes=3, seed=2, objects="procedural", frames=1, resolution=(424, 240), noise=False
            ),
            overwrite=True,
        )
    assert sorted(p.name for p in out.glob("scene_*")) == ["scene_0000", "scene_0001", "scene_0002"]
    assert (out / "scene_0000" / "groundtruth.json").read_bytes() != before["scene_0000"]
    for name in ("scene_0001", "scene_0002"):
        assert (out / name / "groundtruth.json").read_bytes() == before[name]


def test_a_failed_swap_puts_the_old_scene_back_and_a_rerun_clears_leftovers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A move that failed while swapping a scene in left the new scene hidden (and
    scored by eval, which read hidden folders too), the old one moved aside and
    missing, and the index deleted; a rerun never removed the leftovers."""
    from pointgrasp.evaluate import _datasets

    out = tmp_path / "ds"
    assert cli_main(_synth_argv(out, 2, 1)) == 0
    before = {p.name: (p / "groundtruth.json").read_bytes() for p in out.glob("scene_*")}
    real_replace = writer.os.replace

    def fail_into_scene_0000(src, dst):
        if Path(dst).name == "scene_0000" and ".incoming-" in Path(src).name:
            raise OSError(5, "I/O error")
        return real_replace(src, dst)

    monkeypatch.setattr(writer.os, "replace", fail_into_scene_0000)
    with pytest.raises(synth.SynthError, match=r"replacing .*scene_0000 failed"):
        writer.generate_dataset(
            out,
            writer.DatasetSpec(
                scenes=2, seed=2, objects="procedural", frames=1, resolution=(424, 240), noise=False
            ),
            overwrite=True,
        )
    monkeypatch.setattr(writer.os, "replace", real_replace)
    assert sorted(p.name for p in out.iterdir()) == ["dataset.json", "scene_0000", "scene_0001"]
    assert {p.name: (p / "groundtruth.json").read_bytes() for p in out.glob("scene_*")} == before
    # A killed run's hidden work (this process's pid: not a live writer) is cleared,
    # and never scored.
    (out / f".scene_0001.replaced-{os.getpid()}").mkdir()
    shutil.copy(
        out / "scene_0000" / "groundtruth.json", out / f".scene_0001.replaced-{os.getpid()}"
    )
    (out / "dataset.json").unlink()
    assert [p.name for p in _datasets(out)] == ["scene_0000", "scene_0001"]
    assert cli_main(_synth_argv(out, 2, 3, "--overwrite")) == 0
    assert sorted(p.name for p in out.iterdir()) == ["dataset.json", "scene_0000", "scene_0001"]


def test_fewer_objects_than_asked_are_recorded_and_warned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # An explicit list is repeated to the count asked for.
    three = synth.generate_scene(np.random.default_rng(0), objects=["box"], n_objects=3)
    assert [o.model.name for o in three.objects] == ["box"] * 3
    assert three.info["skipped_objects"] == []
    # Scene 0 of seed 1 with 8 procedural objects has no room left for one.
    out = tmp_path / "dense"
    assert cli_main(_synth_argv(out, 1, 1, "--num-objects", "8")) == 0
    err = capsys.readouterr().err
    gt = json.loads((out / "scene_0000" / "groundtruth.json").read_text())
    assert len(gt["requested_objects"]) == 8
    assert len(gt["objects"]) == 7 and len(gt["skipped_objects"]) == 1
    skipped = gt["skipped_objects"][0]
    assert skipped["name"] in gt["requested_objects"]
    assert skipped["reason"].startswith("no free spot")
    warning = [line for line in err.splitlines() if "warning" in line]
    assert len(warning) == 1
    assert f"scene_0000: placed 7 of 8 objects ({skipped['name']}: no free spot" in warning[0]


def test_an_object_too_large_for_the_table_is_skipped_with_its_reason(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = sc._make_object
    made = {"n": 0}

    def second_is_huge(name: str, rng: np.random.Generator, folder: object) -> pm.ObjectModel:
        made["n"] += 1
        return pm.box((1.5, 0.05, 0.05)) if made["n"] == 2 else real(name, rng, None)

    monkeypatch.setattr(sc, "_make_object", second_is_huge)
    scene = synth.generate_scene(
        np.random.default_rng(0), objects=["box", "sphere"], n_objects=2, clutter=False
    )
    assert [o.model.name for o in scene.objects] == ["box"]
    gt = sc.scene_groundtruth(scene)
    assert gt["requested_objects"] == ["box", "sphere"]
    assert [s["name"] for s in gt["skipped_objects"]] == ["sphere"]
    assert gt["skipped_objects"][0]["reason"].startswith("too large")


def test_the_recorded_spec_builds_the_same_dataset_spec(small_dataset: Path) -> None:
    index = json.loads((small_dataset / "dataset.json").read_text())
    spec = writer.DatasetSpec(**index["spec"])
    spec.validate()
    assert spec == writer.DatasetSpec(
        scenes=2, seed=3, objects="procedural", frames=3, resolution=(424, 240)
    )
    # Every field survives the JSON round trip, explicit object lists too.
    full = writer.DatasetSpec(
        scenes=2,
        seed=9,
        objects=("box", "mug"),
        sequence="passby",
        frames=4,
        resolution=(640, 360),
        noise=False,
        clutter=True,
        n_objects=3,
    )
    back = writer.DatasetSpec(**json.loads(json.dumps(full.to_json())))
    back.validate()
    assert back == full and hash(back) == hash(full)
    assert writer.DatasetSpec(scenes=1, seed=1, resolution="424x240").to_json()["resolution"] == [
        424,
        240,
    ]
    assert writer.parse_resolution([848, 480]) == (848, 480)
    for bad in (848, None, [848], [848, 480, 3], [848.0, 480.0], ["848", "480"], (True, 480)):
        with pytest.raises(synth.SynthError, match="resolution must"):
            writer.parse_resolution(bad)  # type: ignore[arg-type]
    with pytest.raises(synth.SynthError, match="objects must be"):
        writer.DatasetSpec(scenes=1, seed=1, objects=("box", 3)).validate()  # type: ignore[arg-type]


# --------------------------------------------------------------------------- bad input


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    body = vertices.astype("<f4").tobytes() + b"".join(struct.pack("<B3i", 3, *f) for f in faces)
    path.write_bytes(header.encode() + body)


def test_bad_meshes_and_names_are_clear_errors(tmp_path: Path) -> None:
    box = pm.box((0.05, 0.05, 0.05)).mesh
    folder = tmp_path / "ycb"
    folder.mkdir()
    _write_ply(folder / "mm_box.ply", box.vertices_m * 1000.0, box.triangles)
    _write_ply(folder / "ok_box.ply", box.vertices_m, box.triangles)
    entries = [
        {"name": "mm_box", "file": "mm_box.ply", "category": "simple"},
        {"name": "ok_box", "file": "ok_box.ply", "category": "simple"},
        {"name": "gone", "file": "gone.ply", "category": "simple"},
    ]
    (folder / "objects.json").write_text(json.dumps(entries))
    assert synth.read_ply(folder / "ok_box.ply").triangle_count == 12
    with pytest.raises(synth.SynthError, match="millimetres"):
        synth.load_ycb("mm_box", folder)
    with pytest.raises(synth.SynthError, match="not found"):
        synth.load_ycb("gone", folder)
    with pytest.raises(synth.SynthError, match="unknown YCB object"):
        synth.load_ycb("nope", folder)
    with pytest.raises(synth.SynthError, match="unknown object name"):
        synth.generate_scene(np.random.default_rng(0), objects=["no_such_thing"], ycb_folder=folder)
    with pytest.raises(synth.SynthError, match="unknown object set"):
        synth.object_catalogue("everything")
    with pytest.raises(synth.SynthError, match="YCB folder not found"):
        synth.object_catalogue("ycb", tmp_path / "missing")
    (folder / "bad.ply").write_bytes(b"not a ply")
    with pytest.raises(synth.SynthError, match="not a PLY"):
        synth.read_ply(folder / "bad.ply")


def test_ascii_ply_colours_follow_the_declared_type(tmp_path: Path) -> None:
    box = pm.box((0.05, 0.05, 0.05)).mesh

    def ascii_ply(path: Path, colour_type: str, colour: str) -> None:
        lines = ["ply", "format ascii 1.0", f"element vertex {len(box.vertices_m)}"]
        lines += [f"property float {k}" for k in "xyz"]
        lines += [f"property {colour_type} {k}" for k in ("red", "green", "blue")]
        lines += [f"element face {len(box.triangles)}", "property list uchar int vertex_indices"]
        lines += ["end_header"]
        lines += [" ".join(f"{x:.6f}" for x in v) + f" {colour}" for v in box.vertices_m]
        lines += ["3 " + " ".join(map(str, t)) for t in box.triangles]
        path.write_text("\n".join(lines) + "\n")

    ascii_ply(tmp_path / "uchar.ply", "uchar", "200 30 30")
    np.testing.assert_allclose(
        synth.read_ply(tmp_path / "uchar.ply").vertex_colors, [[200 / 255, 30 / 255, 30 / 255]] * 8
    )
    ascii_ply(tmp_path / "float.ply", "float", "0.5 0.25 1.0")
    np.testing.assert_allclose(
        synth.read_ply(tmp_path / "float.ply").vertex_colors, [[0.5, 0.25, 1.0]] * 8
    )
    for bad in ("200.5 30 30", "300 30 30"):
        ascii_ply(tmp_path / "bad.ply", "uchar", bad)
        with pytest.raises(synth.SynthError):
            synth.read_ply(tmp_path / "bad.ply")


def test_bad_dataset_arguments(tmp_path: Path) -> None:
    with pytest.raises(synth.SynthError, match="scenes must be >= 1"):
        writer.generate_dataset(tmp_path / "zero", writer.DatasetSpec(scenes=0, seed=1))
    with pytest.raises(synth.SynthError, match="not a D435 depth mode"):
        writer.generate_dataset(
            tmp_path / "res", writer.DatasetSpec(scenes=1, seed=1, resolution=(800, 600))
        )
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(synth.SynthError, match="not writable"):
        writer.generate_dataset(
            blocker / "out", writer.DatasetSpec(scenes=1, seed=1, objects="procedural", frames=1)
        )


def test_a_failed_run_leaves_nothing_that_looks_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"n": 0}
    real = writer.render_frame

    def flaky(*args: object, **kwargs: object) -> sc.RenderedFrame:
        calls["n"] += 1
        if calls["n"] > 4:
            raise OSError("disk full")
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(writer, "render_frame", flaky)
    out = tmp_path / "out"
    with pytest.raises(synth.SynthError, match="disk full"):
        writer.generate_dataset(
            out,
            writer.DatasetSpec(
                scenes=2, seed=1, objects="procedural", frames=3, resolution=(424, 240)
            ),
        )
    left = sorted(p.name for p in out.iterdir())
    # Scene 0 finished (3 frames) and was kept; scene 1 failed mid-way and
    # left no folder; no dataset.json marks the dataset complete.
    assert left == ["scene_0000"]
    shutil.rmtree(out / "scene_0000")


def test_a_passby_over_an_empty_table_has_finite_poses() -> None:
    """The sweep followed the mean of the objects' positions: NaN poses for a table
    without objects, which failed later, in the renderer."""
    scene = sc.scene_from_objects([])
    seq = sc.passby_sequence(scene, np.random.default_rng(0), frames=4)
    assert np.isfinite(seq.world_from_camera).all()


def test_a_run_that_fails_before_writing_leaves_no_folder_it_made(tmp_path: Path) -> None:
    out = tmp_path / "new"
    argv = [*_synth_argv(out, 1, 1), "--objects", "ycb", "--ycb-dir", str(tmp_path / "none")]
    assert cli_main(argv) == 2
    assert not out.exists()
    # A folder that was there stays, and so does what is in it.
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert cli_main(argv) == 2
    assert (out / "keep.txt").read_text() == "mine"
