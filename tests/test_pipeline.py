"""End-to-end tests of the simple-geometry pipeline on exact analytic scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analytic import Camera, Shape, d435_noise, render
from pointgrasp.config import ConfigError, PipelineConfig
from pointgrasp.io import DatasetError, Intrinsics, open_dataset, write_depth_png
from pointgrasp.pipeline import Pipeline

INTR = Intrinsics.d435()


def _match(result, shapes, cam):
    """Pair each shape with the detection nearest to it (world xy)."""
    r = cam.world_from_camera
    pairs = []
    for s in shapes:
        best = None
        for o in result.objects:
            c = r[:3, :3] @ o.grasp_center + r[:3, 3]
            d = math.hypot(c[0] - s.center[0], c[1] - s.center[1])
            if best is None or d < best[0]:
                best = (d, o)
        assert best is not None and best[0] < 0.03, f"{s.kind} at {s.center} not detected"
        o = best[1]
        true = s.width_across(r[:3, :3] @ o.axis, r[:3, :3] @ o.grasp_center + r[:3, 3])
        pairs.append((s, o, true))
    return pairs


SCENE = [
    Shape("sphere", (0.0, 0.0), (0.035,)),
    Shape("box", (0.13, 0.02), (0.05, 0.09, 0.07), 30),
    Shape("upright", (-0.13, 0.03), (0.03, 0.1)),
    Shape("lying", (0.0, 0.13), (0.01, 0.12), 20),
]


@pytest.mark.parametrize("distance_m,elevation_deg", [(0.35, 40), (0.45, 55), (0.5, 30)])
def test_widths_exact_without_noise(distance_m, elevation_deg):
    cam = Camera.look_at((0, 0.03, 0.03), distance_m, elevation_deg)
    result = Pipeline().process(render(SCENE, cam, INTR), INTR)
    assert result.plane is not None
    assert len(result.objects) == len(SCENE)
    expected_shape = {"sphere": "sphere", "box": "box", "upright": "cylinder", "lying": "cylinder"}
    for s, o, true in _match(result, SCENE, cam):
        assert abs(o.width - true) < 1e-3, (s.kind, o.shape, o.width, true)
        assert o.shape == expected_shape[s.kind]
        assert abs(o.axis @ result.plane[:3]) < 0.02, "grasp axis must be parallel to the table"
        assert not o.truncated


@pytest.mark.parametrize(
    ("distance_m", "elevation_deg"), [(0.45, 45), (0.6, 30), (0.35, 60), (0.7, 20)]
)
def test_a_gravity_estimate_off_by_more_than_the_angle_limit_gives_no_table(
    distance_m, elevation_deg
):
    """Gravity 21-30 degrees off the table's normal (a miscalibrated IMU, a wrist
    accelerating): the plane held near it cut through the real table a few degrees
    off, and the part of the table rising above it became phantom objects (a patch
    of table as a 35 mm "box", the 20 mm cylinder measured 9.6 mm). That plane has
    the rest of the table under it: no table, so no objects. Within the limit, the
    true table and every object."""
    cam = Camera.look_at((0, 0.03, 0.03), distance_m, elevation_deg)
    depth = d435_noise(render(SCENE, cam, INTR), INTR, np.random.default_rng(0))
    down = cam.world_from_camera[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    for tilt_deg in (0, 10, 19, 21, 25, 30):
        a = math.radians(tilt_deg)
        tilt = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        result = Pipeline().process(depth, INTR, gravity=tilt @ down)
        if tilt_deg < PipelineConfig().plane.max_angle_deg:
            assert result.plane is not None, tilt_deg
            assert abs(result.plane[:3] @ cam.table_plane()[:3]) > math.cos(math.radians(1))
            assert len(result.objects) >= len(SCENE) - 1, tilt_deg  # the lying one can hide
        else:
            assert result.plane is None and result.objects == [], (tilt_deg, result.plane)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_widths_with_d435_noise(seed):
    rng = np.random.default_rng(seed)
    distance_m = 0.3 + 0.1 * seed
    cam = Camera.look_at((0, 0.03, 0.03), distance_m, 35 + 10 * seed)
    depth = d435_noise(render(SCENE, cam, INTR), INTR, rng)
    result = Pipeline().process(depth, INTR)
    for s, o, true in _match(result, SCENE, cam):
        assert abs(o.width - true) < 3e-3, (s.kind, o.shape, o.width, true)


@pytest.mark.parametrize("size", [(424, 240), (480, 270), (640, 480)])
def test_far_objects_at_low_resolution_are_found_whole(size):
    """At 0.7 m and 424x240, every third pixel puts the coarse samples ~1 cm apart on
    the objects: a fixed 12 mm DBSCAN radius split them into fragments that were then
    dropped. The coarse stride follows the focal length and the radius the spacing."""
    intr = Intrinsics.d435(*size)
    cam = Camera.look_at((0, 0.03, 0.03), 0.7, 45)
    result = Pipeline().process(render(SCENE, cam, intr), intr)
    assert len(result.objects) == len(SCENE), [(o.shape, o.width) for o in result.objects]
    for s, o, true in _match(result, SCENE, cam):
        assert abs(o.width - true) < 3e-3, (s.kind, o.shape, o.width, true)


def test_float_depth_in_millimetres_is_a_clear_error():
    cam = Camera.look_at((0, 0.03, 0.03), 0.45, 45)
    metres = render(SCENE, cam, INTR)
    with pytest.raises(ValueError, match="millimetres"):
        Pipeline().process(metres * 1000.0, INTR)
    assert len(Pipeline().process(metres, INTR).objects) == len(SCENE)


def test_camera_scale_follows_the_focal_length():
    """The config is set for 848x480; other D435 modes scale the coarse stride, the
    object pixel count, the noise model and the minimum range (facts.md)."""
    from pointgrasp.pipeline import CameraScale

    cfg = PipelineConfig()
    ref = CameraScale.of(cfg, Intrinsics.d435().fx)
    low = CameraScale.of(cfg, Intrinsics.d435(424, 240).fx)
    high = CameraScale.of(cfg, Intrinsics.d435(1280, 720).fx)
    assert (ref.stride, ref.min_object_points) == (3, 200)
    assert (low.stride, low.min_object_points) == (1, 50)
    assert (high.stride, high.min_object_points) == (3, 200)  # never coarser, never more
    assert 0.17 <= ref.min_range_m <= 0.19 and 0.26 <= high.min_range_m <= 0.28
    assert low.min_range_m == cfg.depth.min_depth_m  # the config's floor is the larger
    assert low.sigma_per_m2 == pytest.approx(2 * ref.sigma_per_m2)
    assert high.sigma_per_m2 < ref.sigma_per_m2


def test_plane_normal_faces_camera_and_matches_truth():
    cam = Camera.look_at((0, 0, 0), 0.4, 50)
    result = Pipeline().process(render(SCENE[:1], cam, INTR), INTR)
    truth = cam.table_plane()
    assert result.plane[3] > 0
    assert np.degrees(np.arccos(min(1.0, abs(result.plane[:3] @ truth[:3])))) < 0.5
    assert abs(result.plane[3] - truth[3]) < 2e-3


def test_gravity_rejects_a_dominant_wall():
    """Without the prior a big wall wins; with gravity the table is found."""
    cam = Camera.look_at((0, 0, 0), 0.45, 45)
    depth = render(SCENE[:2], cam, INTR, table_half_m=0.12)
    # A wall: everything beyond 0.55 m becomes a fronto-parallel plane at 0.55 m.
    wall = depth.copy()
    wall[(wall == 0) | (wall > 0.55)] = 0.55
    down_world = np.array([0.0, 0.0, -1.0])
    gravity_cam = np.linalg.inv(cam.world_from_camera)[:3, :3] @ down_world
    result = Pipeline().process(wall, INTR, gravity=gravity_cam)
    truth = cam.table_plane()
    assert result.plane is not None
    assert abs(result.plane[:3] @ truth[:3]) > 0.99


def test_deterministic_jsonl():
    cam = Camera.look_at((0, 0.03, 0.03), 0.4, 45)
    depth = d435_noise(render(SCENE, cam, INTR), INTR, np.random.default_rng(7))
    a = Pipeline().process(depth, INTR, frame="f").to_jsonl(timings=False)
    b = Pipeline().process(depth.copy(), INTR, frame="f").to_jsonl(timings=False)
    assert a == b


def test_object_cut_by_the_border_is_flagged():
    cam = Camera.look_at((0.12, 0.0, 0.03), 0.3, 45)  # the sphere at x=0 leaves the image
    shapes = [
        Shape("sphere", (-0.13, 0.0), (0.035,)),
        Shape("box", (0.12, 0.0), (0.04, 0.04, 0.04)),
    ]
    result = Pipeline().process(render(shapes, cam, INTR), INTR)
    flags = {round(float(o.width), 2): o.truncated for o in result.objects}
    assert any(flags.values()), flags
    assert not all(flags.values()), flags


# ---- degraded input ---------------------------------------------------------------


def test_all_zero_frame_gives_empty_result():
    r = Pipeline().process(np.zeros((INTR.height, INTR.width), np.uint16), INTR)
    assert r.plane is None and r.objects == []


def test_no_table_gives_null_plane():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 1.0, (INTR.height, INTR.width)).astype(np.float32)  # a cloud of noise
    r = Pipeline().process(depth, INTR)
    assert r.plane is None and r.objects == []


def test_empty_table_gives_plane_and_no_objects():
    cam = Camera.look_at((0, 0, 0), 0.4, 50)
    depth = d435_noise(render([], cam, INTR), INTR, np.random.default_rng(1))
    r = Pipeline().process(depth, INTR)
    assert r.plane is not None
    assert r.objects == []


def test_holes_nan_and_border_band():
    cam = Camera.look_at((0, 0.03, 0.03), 0.4, 45)
    depth = render(SCENE, cam, INTR)
    rng = np.random.default_rng(3)
    holes = rng.random(depth.shape) < 0.2
    depth[holes] = np.nan
    depth[:20] = 5.0  # garbage in the border band / beyond range
    r = Pipeline().process(depth, INTR)
    assert r.plane is not None
    assert len(r.objects) == len(SCENE)


def test_intrinsics_that_do_not_match_the_image():
    with pytest.raises(DatasetError, match="intrinsics"):
        Pipeline().process(np.zeros((100, 100), np.uint16), INTR)
    with pytest.raises(ValueError, match="2-D"):
        Pipeline().process(np.zeros((10, 10, 3), np.uint16), INTR)


def test_corrupt_png_is_a_clear_error(tmp_path):
    (tmp_path / "depth").mkdir()
    (tmp_path / "depth" / "000000.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    write_depth_png(
        tmp_path / "depth" / "000001.png", np.zeros((INTR.height, INTR.width), np.uint16)
    )
    INTR.to_open3d_json(tmp_path / "camera_intrinsic.json")
    ds = open_dataset(tmp_path)
    with pytest.raises(DatasetError, match=r"000000\.png"):
        ds.read(0)
    assert ds.read(1).depth.shape == (INTR.height, INTR.width)


def test_config_rejects_typos_and_bad_values(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[plane]\ndistance_treshold_m = 0.01\n")
    with pytest.raises(ConfigError, match="distance_treshold_m"):
        PipelineConfig.from_toml(f)
    f.write_text("[cluster]\neps_m = -1\n")
    with pytest.raises(ConfigError, match="eps_m"):
        PipelineConfig.from_toml(f)
    f.write_text("[plane]\ndistance_threshold_m = 0.012\n[cluster]\nmin_points = 8\n")
    c = PipelineConfig.from_toml(f)
    assert c.plane.distance_threshold_m == 0.012 and c.cluster.min_points == 8


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("plane", "max_iterations", 10**7),
        ("plane", "max_iterations", 0),
        ("shape", "fit_iterations", 2_000_000),
        ("outlier", "nb_neighbors", 1000),
    ],
)
def test_config_rejects_values_past_the_core_limits(tmp_path, section, key, value):
    # Caught when the file is loaded, not on the first frame.
    f = tmp_path / "c.toml"
    f.write_text(f"[{section}]\n{key} = {value}\n")
    with pytest.raises(ConfigError, match=rf"{section}\.{key} must be in"):
        PipelineConfig.from_toml(f)


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("plane", "confidence", 1.5),
        ("plane", "confidence", 0.0),
        ("cluster", "min_points", 0),
        ("plane", "min_inlier_fraction", 1.5),
        ("shape", "min_inlier_fraction", 2.0),
        ("handle", "min_handle_fraction", 1.01),
        ("handle", "dbscan_min_points", 0),
        ("handle", "model_path", 5),
    ],
)
def test_config_rejects_values_every_frame_would_fail_or_silently_ignore(
    tmp_path, section, key, value
):
    """A confidence or a cluster size the core refuses crashed every frame; a fraction
    above 1 made a rule that can never pass (no table, every shape irregular)."""
    f = tmp_path / "c.toml"
    f.write_text(f"[{section}]\n{key} = {value}\n")
    with pytest.raises(ConfigError, match=rf"{section}\.{key} must"):
        PipelineConfig.from_toml(f)


def test_a_45_cm_dowel_is_an_object_and_a_cluster_past_the_length_limit_is_rejected_with_why():
    """Long graspable things (a broom handle, a pan) are objects; a cluster longer than
    ``cluster.max_object_extent_m`` is listed in ``rejected`` with its reason, not
    silently dropped."""
    cam = Camera.look_at((0, 0, 0.02), 0.55, 55)
    depth = render([Shape("lying", (0.0, 0.0), (0.015, 0.45))], cam, INTR)
    result = Pipeline().process(depth, INTR)
    (dowel,) = result.objects
    assert dowel.shape == "cylinder" and abs(dowel.width - 0.03) < 2e-3
    assert result.rejected == []
    cfg = PipelineConfig()
    cfg.cluster.max_object_extent_m = 0.3
    result = Pipeline(cfg).process(depth, INTR)
    assert result.objects == []
    (rejected,) = result.rejected
    assert rejected.reason == "too_large" and not rejected.truncated
    world = cam.world_from_camera[:3, :3] @ rejected.centroid + cam.world_from_camera[:3, 3]
    assert math.hypot(world[0], world[1]) < 0.02  # it names where the dowel is
    assert result.to_json()["rejected"][0]["reason"] == "too_large"
    # Cut by the image border, a long footprint may be furniture going on out of
    # view: past cluster.max_truncated_extent_m (35 cm) it is rejected too.
    cam = Camera.look_at((0, 0, 0.02), 0.4, 55)
    off_centre = Pipeline().process(
        render([Shape("lying", (0.2, 0.0), (0.015, 0.45))], cam, INTR), INTR
    )
    assert off_centre.objects == []
    (cut,) = off_centre.rejected
    assert cut.reason == "too_large" and cut.truncated


def test_a_tall_box_seen_from_nearer_than_the_minimum_depth_is_reported_cut():
    """From 30 cm, a 20 cm tall box's top is inside the D435's minimum range: only its
    front face has depth, a footprint a sliver thick. It cannot be gripped from that
    view, and the frame says so (too_small, truncated) instead of saying nothing."""
    cam = Camera.look_at((0, 0, 0.02), 0.3, 65)
    result = Pipeline().process(
        render([Shape("box", (0.0, 0.0), (0.04, 0.04, 0.2))], cam, INTR), INTR
    )
    assert result.objects == []
    (rejected,) = result.rejected
    assert rejected.reason == "too_small" and rejected.truncated


@pytest.mark.parametrize("depth_stride,tolerance_m", [(1, 0.004), (2, 0.006)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_box_top_seen_at_a_grazing_angle_is_measured_whole(seed, depth_stride, tolerance_m):
    """From 15 degrees of elevation the coarse samples of a box's top lie farther apart
    along the line of sight than DBSCAN's radius: the top fell into strips and the box
    was measured from the front strip (1.3 cm of its 4 cm). The full-resolution
    surface between the strips joins them (at half resolution too, less exactly)."""
    cam = Camera.look_at((0, 0, 0.04), 0.45, 15, -90 + 2 * seed - 3)
    box = Shape("box", (0.0, 0.0), (0.06, 0.04, 0.08))
    depth = d435_noise(render([box], cam, INTR), INTR, np.random.default_rng(seed))
    cfg = PipelineConfig()
    cfg.depth.stride = depth_stride
    (o,) = Pipeline(cfg).process(depth, INTR).objects
    assert abs(o.width - 0.04) < tolerance_m, o.width


@pytest.mark.parametrize("elevation_deg", [12, 15])
@pytest.mark.parametrize("gap_m", [0.008, 0.01])
def test_a_short_can_just_in_front_of_a_tall_one_stays_apart(elevation_deg, gap_m):
    """Seen low over the table, the top of a short can and the side of a tall can just
    behind it are one step apart in the image, a step shorter than DBSCAN's radius: the
    surface join must see an edge there (one long step beside the top's short ones),
    not a surface, or the two merge and the grasp lands in the gap."""
    cam = Camera.look_at((0, 0, 0.03), 0.45, elevation_deg)
    off = 0.03 + gap_m / 2
    cans = [
        Shape("upright", (0.0, -off), (0.03, 0.03)),
        Shape("upright", (0.0, off), (0.03, 0.12)),
    ]
    depth = d435_noise(render(cans, cam, INTR), INTR, np.random.default_rng(1))
    result = Pipeline().process(depth, INTR)
    assert sorted(o.shape for o in result.objects) == ["cylinder", "cylinder"]
    for _shape, o, true in _match(result, cans, cam):
        assert abs(o.width - true) < 2e-3


@pytest.mark.parametrize("gap_m", [0.015, 0.025])
@pytest.mark.parametrize("behind", [False, True])
def test_objects_a_little_apart_stay_apart_at_grazing_angles(gap_m, behind):
    """The join follows surfaces only: two cans a gap apart, seen low over the table,
    side by side (the gap shows table pixels) or a short one in front of a tall one
    (the gap is a depth jump in the image), stay two objects."""
    cam = Camera.look_at((0, 0, 0.03), 0.45, 15)
    off = 0.03 + gap_m / 2
    cans = (
        [Shape("upright", (0.0, -off), (0.03, 0.06)), Shape("upright", (0.0, off), (0.03, 0.12))]
        if behind
        else [Shape("upright", (-off, 0.0), (0.03, 0.1)), Shape("upright", (off, 0.0), (0.03, 0.1))]
    )
    result = Pipeline().process(render(cans, cam, INTR), INTR)
    assert len(result.objects) == 2
    for _shape, o, true in _match(result, cans, cam):
        assert abs(o.width - true) < 2e-3


def _ring(radius, z_lo, z_hi, n, rng, arc=(0.0, 2 * math.pi)):
    a = rng.uniform(*arc, n)
    return np.stack([radius * np.cos(a), radius * np.sin(a), rng.uniform(z_lo, z_hi, n)], 1)


def test_the_inside_bottom_of_a_cup_is_part_of_the_cup():
    """Seen from above, a cup's inside bottom lies apart from its outside (the rim's
    top in the stereo shadow): DBSCAN made it an object of its own, 2.6 cm "wide"
    inside an 8 cm mug. Its inside wall, as wide as the cup, stays a cluster."""
    from pointgrasp.pipeline import merge_contained

    rng = np.random.default_rng(0)
    table = np.array([0.0, 0.0, 1.0, 0.0])  # z up, the table at z = 0
    outside = np.vstack(
        [
            _ring(0.04, 0.0, 0.08, 1500, rng, (math.pi, 2 * math.pi)),  # the near wall
            _ring(0.04, 0.079, 0.08, 800, rng),  # the rim, all round
        ]
    )
    inner_wall = _ring(0.036, 0.005, 0.07, 600, rng, (0.2, math.pi - 0.2))  # the far inside
    # The part of the bottom seen past the near rim: a sliver of the cup's footprint.
    x = rng.uniform(-0.025, 0.025, 300)
    y = rng.uniform(0.005, 0.02, 300)
    bottom = np.stack([x, y, rng.uniform(0.003, 0.004, 300)], 1)
    pts = np.vstack([outside, inner_wall, bottom]).astype(np.float32)
    labels = np.repeat(np.array([0, 1, 2], np.int32), [len(outside), len(inner_wall), 300])
    merged = merge_contained(pts, labels, table)
    np.testing.assert_array_equal(merged, np.where(labels == 2, 0, labels))
    # From straight above the whole inside shows: ring and disk would fit a sphere
    # wider than the cup, so they stay apart (two grasps as wide as the cup).
    r = 0.036 * np.sqrt(rng.uniform(0, 1, 1000))
    a = rng.uniform(0, 2 * math.pi, 1000)
    disk = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0.003, 0.004, 1000)], 1)
    pts = np.vstack([outside, disk]).astype(np.float32)
    labels = np.repeat(np.array([0, 1], np.int32), [len(outside), 1000])
    np.testing.assert_array_equal(merge_contained(pts, labels, table), labels)


def test_objects_in_a_tray_stay_objects():
    """A box, a lying marker or a knife handle in a tray (or a ball in a pan) is
    inside the container's footprint and lower than its walls, but it has a height
    of its own: an object the user may reach for, not the tray's floor."""
    from pointgrasp.pipeline import merge_contained

    rng = np.random.default_rng(2)
    table = np.array([0.0, 0.0, 1.0, 0.0])
    xy = rng.uniform([-0.13, -0.1], [0.13, 0.1], (3000, 2))
    floor = np.column_stack([xy, np.full(3000, 0.002)])
    walls = np.vstack(
        [
            np.column_stack(
                [np.full(300, x), rng.uniform(-0.1, 0.1, 300), rng.uniform(0, 0.035, 300)]
            )
            for x in (-0.13, 0.13)
        ]
        + [
            np.column_stack(
                [rng.uniform(-0.13, 0.13, 300), np.full(300, y), rng.uniform(0, 0.035, 300)]
            )
            for y in (-0.1, 0.1)
        ]
    )
    tray = np.vstack([floor, walls])
    # A box, a knife's handle, a spoon's bowl; and a key, flat like a cup's floor,
    # but in a container wider than a cup.
    for thickness in (0.03, 0.012, 0.008, 0.004):
        top = np.column_stack(
            [rng.uniform(-0.03, 0.03, (400, 2)), 0.002 + thickness * rng.uniform(0.0, 1.0, 400)]
        )
        pts = np.vstack([tray, top]).astype(np.float32)
        labels = np.repeat(np.array([0, 1], np.int32), [len(tray), 400])
        np.testing.assert_array_equal(merge_contained(pts, labels, table), labels)


def test_stacked_objects_and_an_object_by_a_concave_one_stay_apart():
    from pointgrasp.pipeline import merge_contained

    rng = np.random.default_rng(1)
    table = np.array([0.0, 0.0, 1.0, 0.0])
    # A 4 cm box on a 10 cm one: inside its footprint, but above its top.
    big = np.column_stack([rng.uniform(-0.05, 0.05, (2000, 2)), np.full(2000, 0.05)])
    small = np.column_stack([rng.uniform(-0.02, 0.02, (400, 2)), rng.uniform(0.05, 0.09, 400)])
    pts = np.vstack([big, small]).astype(np.float32)
    labels = np.repeat(np.array([0, 1], np.int32), [2000, 400])
    np.testing.assert_array_equal(merge_contained(pts, labels, table), labels)
    # A coin inside a banana's curve (inside its hull, lower, but not surrounded by it).
    banana = _ring(0.06, 0.0, 0.03, 2000, rng, (0.0, math.pi))
    coin = np.column_stack(
        [rng.uniform(-0.01, 0.01, (200, 2)) + np.array([0.0, 0.03]), np.full(200, 0.003)]
    )
    pts = np.vstack([banana, coin]).astype(np.float32)
    labels = np.repeat(np.array([0, 1], np.int32), [2000, 200])
    np.testing.assert_array_equal(merge_contained(pts, labels, table), labels)
    # Noise (-1) stays noise, and one cluster is left alone.
    one = np.zeros(2000, np.int32)
    one[:5] = -1
    np.testing.assert_array_equal(merge_contained(big.astype(np.float32), one, table), one)
    nothing = np.zeros((0, 3), np.float32)
    assert len(merge_contained(nothing, np.zeros(0, np.int32), table)) == 0


def test_an_open_mugs_inside_bottom_is_not_an_object(ycb_root):
    """The YCB mug at 60 deg elevation: three objects (outside, inside wall, inside
    bottom) before the containment merge."""
    from pointgrasp.synth.geometry import look_at
    from pointgrasp.synth.scene import load_ycb, render_frame, scene_from_objects

    model = load_ycb("025_mug", ycb_root)
    yaw, el = math.radians(135), math.radians(60)
    pose = np.eye(4)
    pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    aim = np.array([0.0, 0.0, 0.03])
    eye = aim + 0.35 * np.array([0.0, -math.cos(el), math.sin(el)])
    frame = render_frame(
        scene_from_objects([(model, pose)]),
        look_at(eye, aim),
        intrinsics=INTR,
        rng=np.random.default_rng(195),
    )
    result = Pipeline().process(
        frame.depth_m, INTR, gravity=frame.gt["gravity_cam_mps2"], depth_scale=1.0
    )
    # The outside and, apart, the inside wall: both as wide as the mug; not the
    # inside bottom, 2.6 cm "wide", before the merge.
    widths = sorted(o.width for o in result.objects)
    assert len(widths) <= 2 and 0.07 < widths[0] and widths[-1] < 0.095, widths
