import json

import numpy as np
import pytest

from sensors.errors import WorldError
from sensors.world import (
    builtin_world_names,
    load_route,
    load_world,
    resolve_world,
    world_from_dict,
)


def box_world(material="wall", extra=()):
    return world_from_dict(
        {
            "name": "box",
            "robot": {"start": [0.0, 0.0, 0.0], "radius": 0.25},
            "obstacles": [
                {
                    "name": "room",
                    "material": material,
                    "polygon": [[-2, -1], [3, -1], [3, 1], [-2, 1]],
                },
                *extra,
            ],
        }
    )


def test_ray_casting_exact_on_a_box():
    w = box_world()
    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2, np.arctan2(1, 3)])
    r, seg = w.cast_rays([0.0, 0.0], angles, ["wall"])
    np.testing.assert_allclose(r, [3.0, 1.0, 2.0, 1.0, np.hypot(3, 1)], atol=1e-12)
    assert np.all(seg >= 0)


def test_ray_casting_from_many_origins_and_max_range():
    w = box_world()
    r, seg = w.cast_rays(np.array([[0.0, 0.0], [2.0, 0.5]]), np.array([0.0, 0.0]), ["wall"], 2.0)
    assert r[0] == np.inf and seg[0] == -1  # 3 m away: beyond max range
    assert r[1] == pytest.approx(1.0)


def test_rays_ignore_materials_not_asked_for():
    w = box_world(extra=[{"name": "pane", "material": "glass", "polyline": [[1, -1], [1, 1]]}])
    r_laser, _ = w.cast_rays([0, 0], [0.0], ["wall", "absorber"])
    r_sonar, _ = w.cast_rays([0, 0], [0.0], ["wall", "glass"])
    assert r_laser[0] == pytest.approx(3.0) and r_sonar[0] == pytest.approx(1.0)


def test_first_contact_of_a_disk():
    w = box_world()
    assert w.first_contact([0, 0], 0.0, 0.25) == pytest.approx(2.75)
    # towards a corner at 45 degrees the disk touches a face first
    d = w.first_contact([2.0, 0.0], np.pi / 4, 0.25)
    assert d == pytest.approx(0.75 * np.sqrt(2))
    assert w.first_contact([0, 0], np.pi / 2, 0.25) == pytest.approx(0.75)


def test_first_contact_with_a_segment_end():
    w = world_from_dict(
        {
            "name": "stub",
            "robot": {"start": [0, 0, 0], "radius": 0.2},
            "obstacles": [{"material": "wall", "polyline": [[2, 0.1], [2, 3]]}],
        }
    )
    # the disk passes 0.1 m beside the end point at (2, 0.1): it touches the end point first
    d = w.first_contact([0, 0], 0.0, 0.2)
    assert d == pytest.approx(2.0 - np.sqrt(0.2**2 - 0.1**2))


def test_first_contact_beside_a_segment_on_its_line():
    # fig3's foam block: the robot 0.05 m below the line of its bottom edge (y = 4) and 1 m
    # left of it, heading west and a little north, is not touching it (it was counted a
    # collision at distance 0: the face's contact lay behind the robot)
    w = resolve_world("fig3")
    c = np.array([3.0, 3.95])
    assert w.clearance(c) == pytest.approx(0.95)
    assert w.first_contact(c, 3.0, 0.25) > 2.0
    # a disk overlapping a segment's face and moving into it touches it at once
    assert w.first_contact([4.5, 3.9], np.pi / 2, 0.25) == 0.0


@pytest.mark.parametrize("name", builtin_world_names())
def test_builtin_worlds_load_and_routes_are_free(name):
    w = resolve_world(name)
    assert len(w.route_xy) > 0
    pts = np.vstack([w.start_pose[:2], w.route_xy])
    for p, q in zip(pts[:-1], pts[1:], strict=True):
        d = q - p
        assert w.first_contact(p, np.arctan2(d[1], d[0]), w.robot_radius_m) > np.hypot(*d)


def test_builtin_worlds_are_the_four_named():
    assert {"fig3", "office", "corridor", "symmetric"} <= set(builtin_world_names())


def test_fig3_has_glass_and_an_unreachable_right_side():
    w = resolve_world("fig3")
    materials = {o.material for o in w.obstacles}
    assert {"wall", "glass", "absorber"} <= materials
    # the laser sees past the glass partition into the right-hand side, the sonar does not
    r_laser, _ = w.cast_rays([8.8, 3.0], [0.0], ["wall", "absorber"])
    r_sonar, _ = w.cast_rays([8.8, 3.0], [0.0], ["wall", "glass"])
    assert r_laser[0] > 3.0 and r_sonar[0] == pytest.approx(1.2)


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ({"robot": {"start": [0, 0, 0]}, "obstacles": []}, "name"),
        ({"name": "x", "robot": {"start": [0, 0]}, "obstacles": [{}]}, "robot.start"),
        (
            {"name": "x", "robot": {"start": [0, 0, 0], "radius": -1}, "obstacles": [{}]},
            "robot.radius",
        ),
        ({"name": "x", "robot": {"start": [0, 0, 0]}, "colour": 1, "obstacles": [{}]}, "colour"),
        (
            {
                "name": "x",
                "robot": {"start": [5, 5, 0]},
                "obstacles": [{"material": "steel", "polygon": [[0, 0], [1, 0], [1, 1]]}],
            },
            "obstacles[0].material",
        ),
        (
            {
                "name": "x",
                "robot": {"start": [5, 5, 0]},
                "obstacles": [{"material": "wall", "polyline": [[0, 0]]}],
            },
            "obstacles[0].polyline",
        ),
        (
            {
                "name": "x",
                "robot": {"start": [5, 5, 0]},
                "obstacles": [{"material": "wall", "polyline": [[0, 0], ["a", 1]]}],
            },
            "obstacles[0].polyline",
        ),
        (
            {
                "name": "x",
                "robot": {"start": [0.1, 0, 0]},
                "obstacles": [{"material": "wall", "polyline": [[0, -1], [0, 1]]}],
            },
            "robot.start",
        ),
    ],
)
def test_bad_world_names_file_and_field(tmp_path, doc, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(WorldError) as err:
        load_world(path)
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)


ROOM = {"name": "room", "material": "wall", "polygon": [[0, 0], [10, 0], [10, 6], [0, 6]]}
BLOCK = {"name": "block", "material": "wall", "polygon": [[4, 2], [7, 2], [7, 5], [4, 5]]}


@pytest.mark.parametrize(
    ("start", "obstacles", "message"),
    [
        ([5.5, 3.5, 0], [ROOM, BLOCK], "inside obstacle 'block' (obstacles[1])"),  # deep inside
        ([4.1, 3.5, 0], [ROOM, BLOCK], "overlaps an obstacle"),  # its disk crosses the edge
        ([5.5, 3.5, 0], [BLOCK], None),  # a lone closed outline is the robot's room
        (
            [5.5, 3.5, 0],
            [BLOCK, {"name": "wall", "material": "glass", "polyline": [[0, 0], [10, 0]]}],
            "inside obstacle 'block' (obstacles[0])",  # a wall outside it: a solid block
        ),
        ([2.0, 3.0, 0], [ROOM, BLOCK], None),  # in the room, beside the block
    ],
)
def test_robot_start_inside_an_obstacle_is_refused(tmp_path, start, obstacles, message):
    path = tmp_path / "start.json"
    path.write_text(json.dumps({"name": "s", "robot": {"start": start}, "obstacles": obstacles}))
    if message is None:
        assert load_world(path).start_pose[0] == start[0]
        return
    with pytest.raises(WorldError) as err:
        load_world(path)
    text = str(err.value)
    assert str(path) in text and "'robot.start'" in text and message in text


def test_world_and_route_files_of_binary_bytes(tmp_path):
    path = tmp_path / "blob.json"
    path.write_bytes(bytes([0x89, 0xB8, 0x00, 0xFF]) * 64)
    for load in (load_world, load_route, resolve_world):
        with pytest.raises(WorldError, match=r"blob\.json: not a text file \(byte 0"):
            load(path)


def test_world_file_that_is_not_json(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"name": "x",\n  oops}')
    with pytest.raises(WorldError, match=r"broken\.json:2"):
        load_world(path)


def test_unknown_builtin_world_lists_the_others():
    with pytest.raises(WorldError, match="fig3"):
        resolve_world("atlantis")


def test_route_files(tmp_path):
    p = tmp_path / "route.txt"
    p.write_text("# waypoints\n1 2\n3, 4\n")
    np.testing.assert_array_equal(load_route(p), [[1, 2], [3, 4]])
    p.write_text("1 2\n3 x\n")
    with pytest.raises(WorldError, match=r"route\.txt:2"):
        load_route(p)
