"""The glass rule: near glass the sonar heard, a cell counts as free for PP only when a ray
the pane would have echoed cleared it (diktiometric.sonmap.glass)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diktiometric.agents.knowledge import Knowledge
from diktiometric.planner import PlannerConfig, build_costmap, reachable_mask
from diktiometric.sonmap.glass import GlassConfig, glass_cells, pane_normals, unproven_free
from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid, SonarModel
from sensors.errors import ConfigError
from sensors.robot import SimRobot, drive_route
from sensors.world import world_from_dict

BEHIND_XY = (6.3, 3.6)  # past the pane's upper stretch, which no transducer faced


def _explored(pane: bool) -> tuple[Knowledge, np.ndarray]:
    """A 10 x 4.5 m room, a glass pane across it at x = 6 m (or none) and a slanted wall
    beyond it. The robot hears the pane's lower stretch face-on from x = 5.2 m, then stays
    2-3 m west of it: its cones cross the upper stretch at 40-55° off the normal (no echo) and
    echo from the slanted wall beyond, clearing the cells past the pane."""
    obstacles = [
        {"name": "outer", "material": "wall", "polygon": [[0, 0], [10, 0], [10, 4.5], [0, 4.5]]},
        {"name": "slant", "material": "wall", "polyline": [[6.5, 4.5], [9.0, 2.0]]},
    ]
    if pane:
        obstacles.append({"name": "pane", "material": "glass", "polyline": [[6, 0], [6, 4.5]]})
    robot_doc = {"start": [5.2, 0.7, 0.0], "radius": 0.25}
    world = world_from_dict({"name": "pane", "robot": robot_doc, "obstacles": obstacles})
    robot = SimRobot(world, np.random.default_rng(1))
    spec = GridSpec.for_world(world, 0.05)
    grid = OccupancyGrid(spec, SonarModel.fused())
    k = Knowledge.create(
        spec, grid, PlannerConfig(0.3, free_thresh=0.46), frozenset({"SONMAP", "LASMAP"})
    )
    route = np.array([[5.2, 1.3], [4.0, 1.0], [3.2, 0.8], [3.6, 1.4], [3.0, 1.2]])
    last = None
    for obs, _ in drive_route(robot, route):
        T = obs.true_pose
        grid.update_sonar(T, obs.sonar, obs.scan)
        grid.clear_swept(T if last is None else last, T, 0.25)
        k.laser.update(T, obs.scan)
        last = T
    k.robot_xy = np.asarray(last[:2], dtype=float)
    return k, k.robot_xy


def _reaches(costmap, start_xy, xy) -> bool:
    (r,), (c,) = costmap.spec.cell_of(np.array([xy]))
    return bool(reachable_mask(costmap, start_xy)[r, c])


def test_pp_does_not_plan_past_a_pane_whose_unheard_stretch_cones_crossed_at_grazing():
    k, start = _explored(pane=True)
    grid = k.grid
    laser = k.laser.occupied()
    glass = glass_cells(grid, laser_occupied=laser)
    xs, _ = grid.spec.centres_xy()
    assert glass.any() and np.all(np.abs(xs[np.nonzero(glass)[1]] - 6.0) < 0.5)
    normal, on_line = pane_normals(grid, glass)
    assert on_line.sum() >= 0.5 * glass.sum()  # a pane: mostly along one line
    normal = normal[on_line]
    off = np.minimum(normal, math.pi - normal)  # from the pane's true normal, +x
    assert np.median(off) < math.radians(10)
    # The grid alone holds a way through the unheard stretch; PP's costmap does not.
    assert _reaches(build_costmap(grid.probability(), grid.spec, k.planner), start, BEHIND_XY)
    assert not _reaches(k.costmap(), start, BEHIND_XY)
    # What the robot drove and the cells it cleared face-on stay free.
    assert _reaches(k.costmap(), start, (4.5, 1.0))
    unproven = unproven_free(grid, laser_occupied=laser)
    cfg = GlassConfig()
    assert not (unproven & grid.driven).any()
    # Localised: every unproven cell lies within reach of the glass (its disk, its line).
    from scipy import ndimage

    to_glass_m = ndimage.distance_transform_edt(~glass) * grid.spec.resolution_m
    assert unproven.any()
    assert to_glass_m[unproven].max() <= max(cfg.near_m, cfg.extend_m) + 0.05


def test_without_glass_nothing_changes():
    k, start = _explored(pane=False)
    assert not glass_cells(k.grid, laser_occupied=k.laser.occupied()).any()
    assert not unproven_free(k.grid, laser_occupied=k.laser.occupied()).any()
    assert _reaches(k.costmap(), start, BEHIND_XY)


def test_glass_rule_needs_the_fused_grid_and_sane_parameters():
    spec = GridSpec((0.0, 0.0), 0.05, (20, 20))
    sonar_only = OccupancyGrid(spec, SonarModel(occlusion_logodds=None))
    assert sonar_only.glass_memory is None
    assert not unproven_free(sonar_only).any()
    with pytest.raises(ConfigError):
        SonarModel(glass_memory=True)  # no laser to tell glass from walls
    with pytest.raises(ConfigError):
        GlassConfig(face_on_rad=math.pi / 2)


def test_only_a_pane_heard_along_enough_of_itself_is_extended_along_its_line():
    """One echo's arc, smeared in front of a pane, is fitted along the arc: its 'line' would
    fan across the room. A pane's line is extended only where enough glass lies round it."""
    k, start = _explored(pane=True)
    laser = k.laser.occupied()
    default = unproven_free(k.grid, GlassConfig(), laser)
    no_extension = unproven_free(k.grid, GlassConfig(extend_min_cells=10**6), laser)
    assert (no_extension <= default).all() and no_extension.sum() < default.sum()
    with pytest.raises(ConfigError):
        GlassConfig(extend_min_cells=-1)


def _heard_glass(cells_xy: np.ndarray, heard_from_xy: np.ndarray) -> OccupancyGrid:
    """A 12 x 12 m fused grid holding glass at ``cells_xy`` (held occupied, heard once each
    from ``heard_from_xy``) and no free evidence from any direction."""
    spec = GridSpec((0.0, 0.0), 0.05, (240, 240))
    grid = OccupancyGrid(spec, SonarModel.fused())
    rows, cols = spec.cell_of(cells_xy)
    flat = np.ravel_multi_index((rows, cols), spec.shape)
    d = cells_xy - heard_from_xy
    twice = 2.0 * np.arctan2(d[:, 1], d[:, 0])
    mem = grid.glass_memory
    mem[0, flat] = 1.0
    mem[1, flat], mem[2, flat] = np.cos(twice), np.sin(twice)
    mem[3, flat], mem[4, flat] = heard_from_xy[:, 0], heard_from_xy[:, 1]
    grid.logodds.reshape(-1)[flat] = 2.0
    return grid


def _beyond_near_m(grid: OccupancyGrid, config: GlassConfig) -> int:
    """Unproven cells farther than ``near_m`` from every glass cell: a line's extension."""
    from scipy import ndimage

    glass = glass_cells(grid, config)
    to_glass_m = ndimage.distance_transform_edt(~glass) * grid.spec.resolution_m
    unproven = unproven_free(grid, config)
    return int((unproven & (to_glass_m > config.near_m + grid.spec.resolution_m)).sum())


def test_an_echo_arc_heard_from_one_place_is_not_extended_a_pane_heard_along_it_is():
    """The arc one place's echoes smear over a cone (cells on a circle round where the robot
    stood) fits a line along the arc as well as a pane does; only the pane was heard from
    positions that move along it with its cells, so only its line is extended."""
    offsets = np.array([-0.05, 0.0, 0.05])  # three cells thick
    # A pane along x = 3 m, y 2-4 m (cell centres), each cell heard face-on from 2 m away.
    y = np.arange(2.025, 4.0, 0.05)
    pane = np.array([(3.025 + o, v) for v in y for o in offsets])
    pane_grid = _heard_glass(pane, np.column_stack([pane[:, 0] - 2.0, pane[:, 1]]))
    # An arc of radius 2.5 m round (9, 6), 60° of it, all heard from there.
    a = np.radians(np.arange(200.0, 260.0, 1.0))
    arc = np.array(
        [(9.0 + (2.5 + o) * np.cos(t), 6.0 + (2.5 + o) * np.sin(t)) for t in a for o in offsets]
    )
    arc_grid = _heard_glass(arc, np.tile([9.0, 6.0], (len(arc), 1)))
    cfg, before = GlassConfig(), GlassConfig(extend_min_advance=None)
    assert glass_cells(arc_grid, cfg).sum() >= 100  # a pane's worth of glass: not a lone cell
    _, on_line = pane_normals(arc_grid, glass_cells(arc_grid, cfg), cfg)
    assert on_line[glass_cells(arc_grid, cfg)].mean() > 0.9  # fitted as a line along the arc
    assert _beyond_near_m(arc_grid, before) > 0  # the rule before fanned its tangents out
    assert _beyond_near_m(arc_grid, cfg) == 0
    assert _beyond_near_m(pane_grid, cfg) > 0
    assert _beyond_near_m(pane_grid, cfg) == _beyond_near_m(pane_grid, before)
    # Heard from one place, a pane is not told from an arc: its line is not extended either.
    one_place = _heard_glass(pane, np.tile([1.0, 3.0], (len(pane), 1)))
    assert _beyond_near_m(one_place, before) > 0 and _beyond_near_m(one_place, cfg) == 0
    with pytest.raises(ConfigError):
        GlassConfig(extend_min_advance=math.nan)
