"""LASMAP Model: local views of corners from laser scans (issue 3)."""

from __future__ import annotations

import gzip
import math

import numpy as np
import pytest

from diktiometric.evaluation.corners import evaluate_views, true_corners, visible_corners
from diktiometric.lasmap.features import FeatureConfig, extract_local_view
from diktiometric.lasmap.views import CornerKind, EndingReason
from sensors.errors import ConfigError
from sensors.geometry import inverse, transform_points
from sensors.laser import Laser, LaserConfig
from sensors.robot import SimRobot, drive_route
from sensors.types import LaserScan
from sensors.world import resolve_world, world_from_dict


def _world(*obstacles, start=(1.0, 1.0, 0.0)):
    return world_from_dict(
        {"name": "t", "robot": {"start": list(start), "radius": 0.2}, "obstacles": list(obstacles)}
    )


def _scan(world, pose, seed=0, **laser):
    return Laser(world, LaserConfig(**laser)).scan(
        np.asarray(pose, float), np.random.default_rng(seed)
    )


ROOM = {"name": "room", "material": "wall", "polygon": [[0, 0], [6, 0], [6, 4], [0, 4]]}


def test_square_room_is_one_closed_chain_of_four_concave_corners():
    world = _world(ROOM)
    pose = np.array([2.0, 1.5, 0.3])
    view = extract_local_view(_scan(world, pose))
    assert len(view.chains) == 1 and view.chains[0].closed
    assert len(view.chains[0].edges) == 4
    assert [c.kind for c in view.corners] == [CornerKind.CONCAVE] * 4
    truth = transform_points(inverse(pose), np.array(ROOM["polygon"], float))
    for c in view.corners:
        assert np.min(np.linalg.norm(truth - c.xy, axis=1)) < 0.02
        assert abs(c.width_rad - math.pi / 2) < math.radians(1.0)
        assert c.width_var > 0 and np.all(np.linalg.eigvalsh(c.cov) > 0)
    assert sorted(view.corner(i).id for i in view.chains[0].corner_ids) == [0, 1, 2, 3]


def test_box_corner_is_convex_and_its_chain_ends_say_why():
    box = {"name": "box", "material": "wall", "polygon": [[4, 4], [5, 4], [5, 5], [4, 5]]}
    world = _world({**ROOM, "polygon": [[0, 0], [8, 0], [8, 8], [0, 8]]}, box)
    pose = np.array([2.0, 2.5, 0.0])
    view = extract_local_view(_scan(world, pose))
    convex = [c for c in view.corners if c.kind is CornerKind.CONVEX]
    assert len(convex) == 1
    assert np.allclose(transform_points(pose, convex[0].xy[None])[0], [4, 4], atol=0.02)
    assert abs(convex[0].width_rad - 1.5 * math.pi) < math.radians(1.5)
    box_chain = next(ch for ch in view.chains if convex[0].id in ch.corner_ids)
    ends = [view.corner(box_chain.corner_ids[k]) for k in (0, -1)]
    # The box is the nearer surface: past its ends the beams go on to the far walls.
    assert {e.ending_reason for e in ends} == {EndingReason.DEPTH_JUMP}
    reasons = {c.ending_reason for c in view.corners if not c.is_real}
    assert EndingReason.OCCLUDED in reasons  # the walls behind the box are hidden by it
    # The room's four corners are concave; the one behind the box (8, 8) is hidden.
    concave = [c for c in view.corners if c.kind is CornerKind.CONCAVE]
    assert len(concave) == 3


def test_one_wall_gives_a_chain_without_real_corners_ending_in_no_echo():
    wall = {"name": "wall", "material": "wall", "polyline": [[-3, 2], [3, 2]]}
    world = _world(wall, start=(0.0, 0.0, 0.0))
    view = extract_local_view(_scan(world, [0.0, 0.0, math.pi / 2]))
    assert len(view.chains) == 1 and not view.real_corners()
    assert [c.ending_reason for c in view.corners] == [EndingReason.NO_ECHO] * 2
    edge = view.chains[0].edges[0]
    assert abs(edge.rho_m - 2.0) < 0.01 and edge.cov.shape == (2, 2)
    # Ending corners are less certain along the edge than across it.
    for c in view.corners:
        along = np.array([-math.sin(edge.alpha_rad), math.cos(edge.alpha_rad)])
        across = np.array([math.cos(edge.alpha_rad), math.sin(edge.alpha_rad)])
        assert along @ c.cov @ along > 10 * (across @ c.cov @ across)


def test_a_180_degree_scan_ends_its_chain_at_the_field_of_view():
    world = _world({**ROOM, "polygon": [[0, 0], [8, 0], [8, 8], [0, 8]]}, start=(4, 4, 0))
    scan = _scan(world, [4.0, 4.0, 0.0], n_beams=181, field_of_view_rad=math.pi)
    view = extract_local_view(scan)
    ending = [c for c in view.corners if not c.is_real]
    assert [c.ending_reason for c in ending] == [EndingReason.FIELD_OF_VIEW] * 2
    assert [c.kind for c in view.real_corners()] == [CornerKind.CONCAVE] * 2


def _degenerate_scans():
    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    wall = np.full(360, np.inf)
    wall[100:140] = 2.0 / np.cos(a[100:140] - a[120])
    nan_wall = wall.copy()
    nan_wall[110:113] = np.nan
    single = np.full(360, np.inf)
    single[7] = 1.5
    return {
        "no echo at all": LaserScan(a, np.full(360, np.inf), 8.0),
        "all NaN": LaserScan(a, np.full(360, np.nan), 8.0),
        "a single point": LaserScan(a, single, 8.0),
        "no beams": LaserScan(np.zeros(0), np.zeros(0), 8.0),
        "two beams": LaserScan(np.array([0.0, 0.1]), np.array([1.0, 1.0]), 8.0),
        "negative and zero ranges": LaserScan(a, np.where(np.arange(360) % 2, -1.0, 0.0), 8.0),
        "one wall with NaN holes": LaserScan(a, nan_wall, 8.0),
        "NaN noise figures": LaserScan(a, wall, 8.0, range_sigma_m=np.nan, angle_sigma_rad=np.nan),
        "every beam at max range": LaserScan(a, np.full(360, 8.0), 8.0),
    }


@pytest.mark.parametrize("name", list(_degenerate_scans()))
def test_degenerate_scans_give_an_empty_or_partial_view(name):
    view = extract_local_view(_degenerate_scans()[name])
    assert not view.real_corners()
    for c in view.corners:
        assert np.all(np.isfinite(c.xy)) and np.all(np.isfinite(c.cov))
    if name == "one wall with NaN holes":
        assert len(view.chains) == 2  # the hole splits the wall: partial, not an error
        reasons = [
            view.corner(ch.corner_ids[k]).ending_reason for ch in view.chains for k in (0, -1)
        ]
        assert reasons.count(EndingReason.NO_ECHO) == 4


def test_beams_in_clockwise_order_give_the_same_corners():
    import dataclasses

    world = resolve_world("fig3")
    scan = _scan(world, [5.0, 1.2, 0.4], seed=3)
    flipped = dataclasses.replace(
        scan, angles_rad=scan.angles_rad[::-1], ranges_m=scan.ranges_m[::-1]
    )
    a, b = extract_local_view(scan), extract_local_view(flipped)
    assert len(a.real_corners()) >= 2
    assert np.allclose(a.corners_xy, b.corners_xy)
    assert [c.kind for c in a.corners] == [c.kind for c in b.corners]


def test_the_same_scan_gives_the_same_view():
    world = resolve_world("fig3")
    scan = _scan(world, [5.0, 1.2, 0.4], seed=3)
    a, b = extract_local_view(scan), extract_local_view(scan)
    assert np.array_equal(a.corners_xy, b.corners_xy)
    assert np.array_equal(a.corner_covs, b.corner_covs)
    assert [c.kind for c in a.corners] == [c.kind for c in b.corners]


@pytest.mark.parametrize(
    "bad",
    [
        {"min_points": 2},
        {"split_sigmas": 0},
        {"relations": "some"},
        {"jump_lambda_rad": 2.0},
        {"range_sigma_m": -0.01},
        {"max_range_m": float("nan")},
    ],
)
def test_bad_config_is_a_config_error(bad):
    with pytest.raises(ConfigError):
        FeatureConfig(**bad)


@pytest.mark.parametrize("world_name", ["fig3", "office"])
def test_acceptance_along_the_route(world_name):
    """Issue 3: precision >= 0.95, recall >= 0.9 within 6 m, RMSE <= 2 cm, NEES consistent."""
    world = resolve_world(world_name)
    robot = SimRobot(world, np.random.default_rng(1))
    obs = [o for o, _ in drive_route(robot, world.route_xy)]
    views = [extract_local_view(o.scan, index=o.index) for o in obs]
    score = evaluate_views(world, [o.true_pose for o in obs], [o.scan for o in obs], views)
    assert score.true_positives > 150
    assert score.precision >= 0.95
    assert score.recall >= 0.9
    assert score.rmse_m <= 0.02
    lo, hi = score.nees_interval(0.95)
    assert lo <= score.mean_nees <= hi


def test_true_corners_kinds_and_visibility_rules():
    box = {"name": "box", "material": "wall", "polygon": [[4, 4], [5, 4], [5, 5], [4, 5]]}
    partition = {"name": "p", "material": "wall", "polyline": [[0, 7], [2, 7]]}  # T-junction
    glass = {"name": "g", "material": "glass", "polygon": [[6, 1], [7, 1], [7, 2], [6, 2]]}
    world = _world({**ROOM, "polygon": [[0, 0], [9, 0], [9, 9], [0, 9]]}, box, partition, glass)
    truth = true_corners(world)
    kinds = {(tuple(np.round(xy, 3)), k) for xy, k in zip(truth.xy, truth.kinds, strict=True)}
    assert ((4.0, 4.0), CornerKind.CONVEX) in kinds
    assert ((0.0, 7.0), CornerKind.CONCAVE) in kinds  # the partition meets the wall
    assert not any(np.allclose(xy, [6, 1]) for xy in truth.xy)  # glass: laser passes through
    assert not any(np.allclose(xy, [2, 7]) for xy in truth.xy)  # a free end is no corner
    pose = np.array([2.0, 2.5, 0.0])
    vis = visible_corners(world, truth, pose, _scan(world, pose))
    seen = transform_points(pose, vis.xy[~vis.ambiguous])
    assert any(np.allclose(p, [4, 4]) for p in seen)
    # (5, 4) is a vertex of the box whose second edge faces away from the robot.
    assert not any(np.allclose(p, [5, 4]) for p in seen)
    assert not any(np.allclose(p, [5, 5]) for p in seen)  # behind the box


def _carmen_scans(path):
    from sensors.logs.carmen import read_carmen

    return [o.scan for o in read_carmen(path) if o.scan is not None]


@pytest.mark.slow
def test_every_scan_of_every_real_log_gives_a_view(shared_data):
    logs = [
        "intel-raw.clf",
        "intel-corrected.log.gz",
        "aces-corrected.log.gz",
        "seattle-corrected.log.gz",
    ]
    total_real = 0
    for name in logs:
        scans = _carmen_scans(shared_data / name)
        assert scans, name
        for k, scan in enumerate(scans):
            view = extract_local_view(scan, index=k)
            assert len({c.id for c in view.corners}) == len(view.corners)
            total_real += len(view.real_corners())
    assert total_real > 1000  # cluttered offices have corners


def test_features_command_on_a_world(tmp_path):
    import json

    from diktiometric.cli import main

    out = tmp_path / "out"
    assert main(["features", "--world", "fig3", "--scan", "3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scans"] > 50 and summary["corners"] > 0
    ev = summary["evaluation"]
    assert ev["precision"] >= 0.95 and ev["recall"] >= 0.9
    assert (out / "scan_00003.png").stat().st_size > 10_000
    assert (out / "config.json").exists()


def test_features_command_on_a_carmen_file_and_bad_input(tmp_path, capsys):
    from diktiometric.cli import main

    a = np.linspace(-math.pi / 2, math.pi / 2, 181)
    r = np.minimum(
        2.0 / np.maximum(np.abs(np.cos(a)), 1e-3), 3.0 / np.maximum(np.abs(np.sin(a)), 1e-3)
    )
    line = "FLASER 181 " + " ".join(f"{v:.3f}" for v in r) + " 0 0 0 0 0 0 1.0 host 1.0\n"
    log = tmp_path / "tiny.log.gz"
    with gzip.open(log, "wt") as f:
        f.write(line * 3)
    assert main(["features", str(log), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "scan_00000.png").exists()
    assert main(["features", str(tmp_path / "missing.clf"), "--out", str(tmp_path / "x")]) == 1
    assert "missing.clf" in capsys.readouterr().err


def test_a_laser_ahead_of_the_robot_centre_gives_corners_in_the_robot_frame():
    import dataclasses

    from sensors.geometry import compose

    world = _world(ROOM)
    T_world_robot = np.array([2.0, 1.5, 0.3])
    T_robot_sensor = np.array([0.25, 0.05, 0.1])
    scan = _scan(world, compose(T_world_robot, T_robot_sensor))
    view = extract_local_view(dataclasses.replace(scan, T_robot_sensor=T_robot_sensor))
    truth = transform_points(inverse(T_world_robot), np.array(ROOM["polygon"], float))
    assert len(view.real_corners()) == 4
    for c in view.corners:
        assert np.min(np.linalg.norm(truth - c.xy, axis=1)) < 0.02
    for edge in view.chains[0].edges:  # every edge's line passes through two true corners
        n = np.array([math.cos(edge.alpha_rad), math.sin(edge.alpha_rad)])
        assert np.sum(np.abs(truth @ n - edge.rho_m) < 0.02) == 2 and edge.rho_m >= 0


def test_a_corner_seen_only_at_grazing_incidence_is_ambiguous_not_missed():
    world = _world({**ROOM, "polygon": [[0, 0], [8, 0], [8, 6], [0, 6]]}, start=(5.5, 5.4, 0))
    truth = true_corners(world)
    pose = np.array([5.5, 5.4, 0.0])
    scan = _scan(world, pose)
    k = next(i for i, xy in enumerate(truth.xy) if np.allclose(xy, [0, 6]))
    strict = visible_corners(world, truth, pose, scan)  # the top wall meets the beam at 84°
    row = list(strict.world_index).index(k)
    assert strict.ambiguous[row]
    lax = visible_corners(world, truth, pose, scan, max_incidence_rad=math.pi / 2)
    assert not lax.ambiguous[list(lax.world_index).index(k)]


def test_features_command_evaluates_a_simulated_run_log(tmp_path):
    import json

    from diktiometric.cli import main

    assert main(["simulate", "--world", "fig3", "--out", str(tmp_path / "run"), "--no-figure"]) == 0
    out = tmp_path / "feat"
    assert main(["features", str(tmp_path / "run" / "run.jsonl"), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["evaluation"]["precision"] >= 0.95
    assert summary["evaluation"]["recall"] >= 0.9


def test_an_evaluation_with_nothing_to_score_writes_nulls_not_nan(tmp_path):
    import json

    from diktiometric.cli import main

    out = tmp_path / "o"
    assert main(["features", "--world", "fig3", "--radius", "0.3", "--out", str(out)]) == 0
    ev = json.loads((out / "summary.json").read_text())["evaluation"]
    assert ev["precision"] is None and ev["true_positives"] == 0
    assert main(["features", "--world", "fig3", "--radius", "-1", "--out", str(out)]) == 1
