"""SONMAP's occupancy grid: the sonar model on hand-made readings, Bayes in log-odds, the truth
raster, exports, the entropy targets, and the fig3 acceptance figures."""

from __future__ import annotations

import dataclasses
import math
import zlib

import numpy as np
import pytest

from diktiometric.sonmap.occupancy import (
    PGM_FREE,
    PGM_OCCUPIED,
    PGM_UNKNOWN,
    GridSpec,
    MapFormatError,
    OccupancyGrid,
    SonarModel,
    agreement,
    build_grid,
    entropy_bits,
    logodds_to_probability,
    material_cells,
    obstacle_cell_stats,
    rasterise_world,
    read_map_server,
    scan_points,
    sonar_logodds_update,
    write_map_server,
    write_png,
)
from diktiometric.sonmap.sonar_model import LaserPoints
from diktiometric.sonmap.strategy import SonmapConfig, entropy_targets
from sensors.errors import ConfigError
from sensors.sonar import Sonar, SonarConfig
from sensors.types import LaserScan, SonarRing
from sensors.world import world_from_dict

BETA = math.radians(12.5)


def one_beam(range_m: float, angle_rad: float = 0.0, sigma_m: float = 0.02) -> SonarRing:
    """A ring of one transducer at the robot's centre."""
    return SonarRing(
        angles_rad=np.array([angle_rad]),
        ranges_m=np.array([range_m]),
        offsets_robot_xy=np.zeros((1, 2)),
        max_range_m=6.0,
        half_angle_rad=BETA,
        range_sigma_m=sigma_m,
    )


@pytest.fixture
def spec() -> GridSpec:
    # Cell centres on multiples of 5 cm: the origin is half a cell off.
    return GridSpec((-3.025, -3.025), 0.05, (121, 181))


def lo_at(grid: OccupancyGrid, x: float, y: float) -> float:
    (r,), (c,) = grid.spec.cell_of(np.array([[x, y]]))
    return float(grid.logodds[r, c])


def fresh(spec: GridSpec, model: SonarModel = SonarModel()) -> OccupancyGrid:
    return OccupancyGrid(spec, model)


# --- the sensor model on single readings ------------------------------------------------------


def test_grid_starts_at_half_with_one_bit_of_entropy(spec):
    g = fresh(spec)
    assert np.all(g.probability() == 0.5)
    assert np.allclose(g.entropy_bits(), 1.0)
    assert entropy_bits(np.array([0.0, 1.0])).max() < 1e-9


def test_probability_and_entropy_follow_the_logodds_in_place(spec):
    """The grid's probability and entropy are made once per content of its log-odds (and are
    read-only): a change in place gives new ones, equal to those computed afresh."""
    g = fresh(spec)
    p, h = g.probability(), g.entropy_bits()
    assert g.probability() is p and g.entropy_bits() is h
    assert not p.flags.writeable and not h.flags.writeable
    g.logodds[3, 4] = 2.0
    assert g.probability()[3, 4] == logodds_to_probability(np.array(2.0))
    assert np.array_equal(g.entropy_bits(), entropy_bits(logodds_to_probability(g.logodds)))
    assert p[3, 4] == 0.5


def test_free_cone_short_of_the_range(spec):
    g = fresh(spec)
    g.update_sonar(np.zeros(3), one_beam(2.0))
    for x in (0.3, 1.0, 1.8):  # on the axis, short of the arc
        assert lo_at(g, x, 0.0) < 0
    assert lo_at(g, 1.0, 1.0 * math.tan(math.radians(9))) < 0  # inside the cone, off axis
    assert lo_at(g, 1.0, 1.0 * math.tan(math.radians(16))) == 0  # outside the cone
    assert lo_at(g, -1.0, 0.0) == 0  # behind the transducer
    assert lo_at(g, 2.5, 0.0) == 0  # beyond the echo: nothing is known
    # The cone follows the robot's pose: turned by 90°, it points along +y.
    h = fresh(spec)
    h.update_sonar(np.array([0.0, 0.0, math.pi / 2]), one_beam(2.0))
    assert lo_at(h, 0.0, 1.0) < 0 and lo_at(h, 1.0, 0.0) == 0


def test_occupied_arc_spread_over_width_and_range(spec):
    g = fresh(spec, SonarModel(condition_arc=False))
    g.update_sonar(np.zeros(3), one_beam(2.0))
    peak = lo_at(g, 2.0, 0.0)
    assert peak > 0
    off = lo_at(g, 2.0 * math.cos(math.radians(8)), 2.0 * math.sin(math.radians(8)))
    assert 0 < off < peak  # the arc covers the width, weaker off axis
    outside = lo_at(g, 2.0 * math.cos(math.radians(15)), 2.0 * math.sin(math.radians(15)))
    assert outside == 0
    # Across the range: occupied within the uncertainty, free before it, nothing after it.
    assert lo_at(g, 2.05, 0.0) >= 0 and lo_at(g, 1.85, 0.0) < 0 and lo_at(g, 2.15, 0.0) == 0
    assert g.logodds.max() == pytest.approx(peak, rel=0.35)  # the peak is on the arc


def test_a_far_arc_says_less_per_cell_than_a_near_one(spec):
    near, far = fresh(spec), fresh(spec)
    near.update_sonar(np.zeros(3), one_beam(1.0))
    far.update_sonar(np.zeros(3), one_beam(2.8))
    assert lo_at(far, 2.8, 0.0) < lo_at(near, 1.0, 0.0)


def wall_points(xy: np.ndarray, normal_xy) -> LaserPoints:
    """Laser points on one surface, all with the same normal."""
    xy = np.asarray(xy, dtype=float)
    return LaserPoints(xy, np.tile(np.asarray(normal_xy, dtype=float), (len(xy), 1)))


def arc_evidence(spec, laser: LaserPoints | None, range_m: float = 2.0) -> OccupancyGrid:
    g = fresh(spec, SonarModel(condition_arc=False, explain_echoes=True))
    flat, delta = sonar_logodds_update(
        spec, np.zeros(3), one_beam(range_m), g.model, g.logodds, laser=laser
    )
    np.add.at(g.logodds.reshape(-1), flat, delta)
    return g


def test_an_echo_the_laser_explains_keeps_only_the_arc_cells_near_its_points(spec):
    """A wall segment at the echo's range, facing the transducer, at the cone's edge (the
    wall beside a door): the arc across the opening gets nothing, the wall's cells their
    usual share; the free cone is the same."""
    jamb = np.column_stack([np.full(4, 2.0), np.linspace(0.30, 0.42, 4)])
    alone, fused = arc_evidence(spec, None), arc_evidence(spec, wall_points(jamb, (-1.0, 0.0)))
    assert lo_at(alone, 2.0, 0.0) > 0 and lo_at(fused, 2.0, 0.0) == 0  # the opening
    assert lo_at(fused, 2.0, 0.35) == pytest.approx(lo_at(alone, 2.0, 0.35))  # the wall
    assert lo_at(fused, 1.0, 0.0) == lo_at(alone, 1.0, 0.0) < 0


def test_an_echo_the_laser_does_not_explain_keeps_its_whole_arc(spec):
    """The laser sees through the echoing surface (glass: its points lie behind it), or sees
    a surface at that range only at an angle the sonar could not hear it from: the sonar is
    the only witness, its arc stays whole."""
    alone = arc_evidence(spec, None)
    behind = np.column_stack([np.full(5, 3.0), np.linspace(-0.4, 0.4, 5)])
    oblique = np.column_stack([np.linspace(1.9, 2.05, 4), np.full(4, 0.40)])  # along the ray
    for laser in (wall_points(behind, (-1.0, 0.0)), wall_points(oblique, (0.0, 1.0))):
        assert np.array_equal(arc_evidence(spec, laser).logodds, alone.logodds)
    unknown = arc_evidence(spec, wall_points([[2.0, 0.38]], (np.nan, np.nan)))
    assert lo_at(unknown, 2.0, 0.0) == 0 < lo_at(unknown, 2.0, 0.38)  # no normal: may have


def test_scan_points_fit_the_normal_of_the_surface():
    """A straight wall 2 m ahead: every point on it, the normal along x; a lone point (no
    neighbour near enough) has none."""
    angles = np.radians(np.arange(-60.0, 61.0))
    ranges = 2.0 / np.cos(angles)
    ranges[0] = np.inf
    ranges[60] = 1.0  # one point far in front of the wall: no neighbour
    scan = LaserScan(angles, ranges, max_range_m=8.0)
    pts = scan_points(np.array([1.0, -1.0, 0.0]), scan)
    assert pts.xy.shape == (120, 2)
    on_wall = np.isclose(pts.xy[:, 0], 3.0)
    assert on_wall.sum() == 119
    assert np.allclose(np.abs(pts.normal_xy[on_wall, 0]), 1.0, atol=1e-6)
    assert np.isnan(pts.normal_xy[~on_wall]).all()


def test_no_echo_clears_only_up_to_its_limit(spec):
    model = SonarModel(no_echo_clear_m=0.8)
    g = fresh(spec, model)
    g.update_sonar(np.zeros(3), one_beam(math.inf))
    assert lo_at(g, 0.4, 0.0) < 0
    assert lo_at(g, 1.2, 0.0) == 0 and lo_at(g, 3.0, 0.0) == 0
    assert g.logodds.max() == 0  # no occupied evidence at all
    echo = fresh(spec, model)
    echo.update_sonar(np.zeros(3), one_beam(2.0))
    assert lo_at(g, 0.4, 0.0) > lo_at(echo, 0.4, 0.0)  # weaker than an echo's free cone


def _glass_world(angle_deg: float) -> object:
    """A glass pane crossing the x axis at x = 1.5 m, turned by ``angle_deg`` from facing the
    robot, inside a big absorbing room (absorber is silent to the sonar)."""
    a = math.radians(angle_deg)
    d = np.array([-math.sin(a), math.cos(a)])  # direction along the pane
    p, q = np.array([1.5, 0.0]) - 1.2 * d, np.array([1.5, 0.0]) + 1.2 * d
    return world_from_dict(
        {
            "name": "pane",
            "robot": {"start": [0.0, 0.0, 0.0], "radius": 0.2},
            "obstacles": [
                {"name": "room", "material": "absorber",
                 "polygon": [[-2.9, -2.9], [5.9, -2.9], [5.9, 2.9], [-2.9, 2.9]]},
                {"name": "pane", "material": "glass", "polyline": [p.tolist(), q.tolist()]},
            ],
        }
    )  # fmt: skip


@pytest.mark.parametrize("angle_deg,expect_echo", [(0.0, True), (60.0, False)])
def test_specular_miss_leaves_the_glass_alone(spec, angle_deg, expect_echo):
    world = _glass_world(angle_deg)
    sonar = Sonar(world, SonarConfig(n_transducers=1, ring_radius_m=0.0, range_sigma_m=0.0))
    ring = sonar.ring(np.zeros(3), np.random.default_rng(0))
    assert np.isfinite(ring.ranges_m[0]) == expect_echo
    g = fresh(spec)
    g.update_sonar(np.zeros(3), ring)
    glass = material_cells(world, spec, "pane")
    (r,), (c,) = spec.cell_of(np.array([[1.5, 0.0]]))
    if expect_echo:
        assert g.logodds[r, c] > 0  # seen head-on: occupied where the pane crosses the axis
    else:
        # Steep pane: the sound slid off. The reading clears near the robot only; the pane's
        # cells keep their prior.
        assert np.all(g.logodds[glass] == 0)
        assert lo_at(g, 0.4, 0.0) < 0


def test_log_odds_add_up_and_clamp(spec):
    model = SonarModel(clamp_logodds=3.0, condition_arc=False)
    one, two = fresh(spec, model), fresh(spec, model)
    ring = one_beam(2.0)
    one.update_sonar(np.zeros(3), ring)
    two.update_sonar(np.zeros(3), ring)
    two.update_sonar(np.zeros(3), ring)
    small = np.abs(one.logodds) < 1.0
    assert np.allclose(two.logodds[small], 2 * one.logodds[small])
    for _ in range(50):
        two.update_sonar(np.zeros(3), ring)
    assert two.logodds.max() == pytest.approx(3.0)
    assert two.logodds.min() == pytest.approx(-3.0)


def test_conditioning_moves_arc_evidence_off_known_free_cells(spec):
    plain = fresh(spec, SonarModel(condition_arc=False))
    cond = fresh(spec)
    # Make the left half of the arc known empty first.
    for g in (plain, cond):
        g.logodds[:, :] = 0.0
        rows, cols = np.nonzero(np.ones(spec.shape, bool))
        xy = spec.centre_of(rows, cols)
        left = (xy[:, 1] > 0.05).reshape(spec.shape)
        g.logodds[left] = -3.0
        g.update_sonar(np.zeros(3), one_beam(2.0))
    y = -2.0 * math.sin(math.radians(6))
    x = 2.0 * math.cos(math.radians(6))
    assert lo_at(cond, x, y) > lo_at(plain, x, y)  # the not-empty side gets more


def test_occlusion_keeps_what_lies_behind_a_known_wall(spec):
    """Sound does not pass through a wall the grid is sure of: a long reading clears up to
    it (and the wall cell itself, which may be a specular surface it missed) but not behind
    it; without occlusion it clears straight through."""
    for model, behind_cleared in (
        (SonarModel(), False),
        (SonarModel(occlusion_logodds=None), True),
    ):
        g = fresh(spec, model)
        (r,), (c,) = spec.cell_of(np.array([[1.0, 0.0]]))
        g.logodds[r, c] = 3.5
        g.update_sonar(np.zeros(3), one_beam(2.5))
        assert lo_at(g, 0.5, 0.0) < 0
        assert (lo_at(g, 1.5, 0.0) < 0) == behind_cleared
        assert (lo_at(g, 2.0, 0.0) < 0) == behind_cleared
        assert lo_at(g, 2.0, 0.3) < 0  # beside the wall's slice the cone still clears


def test_arc_covers_the_cell_on_the_surface_of_a_short_reading(spec):
    """A reading 2.5 sigma short of a surface at 2.0 m: the cell centred on the surface holds
    points within two sigmas of the range, so the default arc (2 sigma + half a cell's
    diagonal) reaches it; the first round's max(2 sigma, cell) stops at its centre."""
    ring = one_beam(1.95)
    default, first = fresh(spec), fresh(spec, SonarModel.first_round())
    default.update_sonar(np.zeros(3), ring)
    first.update_sonar(np.zeros(3), ring)
    assert lo_at(default, 2.0, 0.0) > 0.3
    assert lo_at(first, 2.0, 0.0) < 1e-4


def test_bayes_arc_shares_by_odds_and_refills_what_the_cap_cuts(spec):
    """Arc shared by odds: a cell known occupied takes most of the echo; what the per-cell
    cap cuts off goes to the arc's other cells, so the arc's total stays that of the
    unconditioned arc (within the refill's two passes)."""
    prior = np.zeros(spec.shape)
    (r,), (c,) = spec.cell_of(np.array([[2.0, 0.0]]))
    prior[r, c] = 3.0
    ring = one_beam(2.0)
    plain_model = SonarModel(condition_arc=False)
    _, plain = sonar_logodds_update(spec, np.zeros(3), ring, plain_model)
    _, elfes = sonar_logodds_update(spec, np.zeros(3), ring, SonarModel(), prior)
    _, odds = sonar_logodds_update(spec, np.zeros(3), ring, SonarModel(arc_share="odds"), prior)
    flat_b, bayes = sonar_logodds_update(spec, np.zeros(3), ring, SonarModel.bayes_arc(), prior)
    total = plain[plain > 0].sum()
    assert elfes[elfes > 0].sum() <= total + 1e-6
    assert odds[odds > 0].sum() < 0.9 * total  # the known cell hit the cap, the rest is lost
    assert bayes[bayes > 0].sum() == pytest.approx(total, rel=1e-3)
    assert bayes.max() == pytest.approx(SonarModel().l_occupied)
    assert flat_b[np.argmax(bayes)] == r * spec.shape[1] + c


def test_specular_miss_probability_from_the_echo_directions():
    from diktiometric.sonmap.occupancy import specular_miss_probability

    limit = math.radians(30.0)
    one = np.array([[1.0], [1.0], [0.0]])  # one echo along 0° (doubled angle 0)
    for ray_deg, expect in ((0, 0.0), (30, 0.5), (60, 1.0), (90, 1.0), (180, 0.0), (-15, 0.25)):
        a = math.radians(2 * ray_deg)
        got = specular_miss_probability(
            one, np.array([math.cos(a)]), np.array([math.sin(a)]), limit
        )
        assert got[0] == pytest.approx(expect, abs=1e-6)
    # Echoes from two perpendicular directions (a corner): no idea of the normal, no sparing.
    corner = np.array([[2.0], [0.0], [0.0]])
    assert specular_miss_probability(corner, np.array([1.0]), np.array([0.0]), limit)[0] == 0
    never = np.zeros((3, 1))
    assert specular_miss_probability(never, np.array([0.0]), np.array([1.0]), limit)[0] == 0


def test_specular_memory_spares_a_cell_seen_head_on_from_an_oblique_reading(spec):
    """A cell that echoed along +x is not cleared by a long reading crossing it at 79° (a
    surface facing +x would have reflected that reading away); without the memory it is."""
    out = {}
    for memory in (True, False):
        g = fresh(spec, SonarModel(specular_memory=memory, occlusion_logodds=None))
        g.update_sonar(np.zeros(3), one_beam(1.0))
        before = lo_at(g, 1.0, 0.0)
        assert before > 0
        T = np.array([0.8, -1.0, math.atan2(1.0, 0.2)])
        g.update_sonar(T, one_beam(2.5))
        out[memory] = lo_at(g, 1.0, 0.0) - before
    assert out[True] == pytest.approx(0.0, abs=1e-6)
    assert out[False] < -0.05


def test_model_presets():
    assert SonarModel.preset("default") == SonarModel()
    assert SonarModel.preset("elfes").free_profile == "elfes"
    assert SonarModel.preset("bayes-arc").arc_share == "odds"
    fused = SonarModel.preset("fused")
    assert fused.explain_echoes and fused.occlusion_logodds is None
    first = SonarModel.preset("first-round")
    assert first.occlusion_logodds is None and first.arc_width == "first_round"
    with pytest.raises(ConfigError, match="preset"):
        SonarModel.preset("nope")
    with pytest.raises(ConfigError, match="arc_share"):
        SonarModel(arc_share="max")
    with pytest.raises(ConfigError, match="incidence"):
        SonarModel(incidence_limit_rad=2.0)


def test_degenerate_readings_and_poses(spec):
    g = fresh(spec, SonarModel(no_echo_clear_m=0.0))
    g.update_sonar(np.zeros(3), one_beam(math.inf))
    assert np.all(g.logodds == 0)
    h = fresh(spec)
    h.update_sonar(np.array([100.0, 100.0, 0.0]), one_beam(2.0))  # far outside the grid
    assert np.all(h.logodds == 0)
    flat, delta = sonar_logodds_update(spec, np.zeros(3), one_beam(0.03))  # nearer than eps
    assert np.all(delta >= 0)  # an echo at the transducer leaves no free cone
    grid, poses = build_grid([], spec)
    assert poses.shape == (0, 3) and np.all(grid.logodds == 0)
    with pytest.raises(ConfigError, match="pose"):
        h.update_sonar(np.array([0.0, math.nan, 0.0]), one_beam(2.0))
    with pytest.raises(ConfigError, match="NaN"):
        h.update_sonar(np.zeros(3), one_beam(math.nan))


def test_bad_configuration_is_refused():
    with pytest.raises(ConfigError):
        GridSpec((0, 0), 0.0, (10, 10))
    with pytest.raises(ConfigError):
        GridSpec((0, 0), 0.05, (0, 10))
    with pytest.raises(ConfigError, match="resolution"):
        GridSpec.around((0, 0, 10, 10), 0.0)
    with pytest.raises(ConfigError, match="cells"):
        GridSpec.around((0, 0, 100, 100), 0.001)
    with pytest.raises(ConfigError):
        SonarModel(l_occupied=-1.0)
    with pytest.raises(ConfigError):
        SonarModel(free_profile="gaussian")
    with pytest.raises(ConfigError):
        build_grid([], GridSpec((0, 0), 0.05, (4, 4)), pose="estimate")


def test_whole_ring_matches_sum_of_single_beams(spec):
    """Vectorising over beams changes nothing: one ring = the sum of its beams alone."""
    rng = np.random.default_rng(3)
    n = 6
    ranges = rng.uniform(0.5, 2.5, n)
    ranges[2] = math.inf
    angles = np.arange(n) * 2 * math.pi / n
    offsets = 0.2 * np.column_stack([np.cos(angles), np.sin(angles)])
    T = np.array([0.3, -0.2, 0.4])
    model = SonarModel(condition_arc=False)
    ring = SonarRing(angles, ranges, offsets, 6.0, BETA, 0.02)
    whole = fresh(spec, model)
    whole.update_sonar(T, ring)
    parts = np.zeros(spec.size)
    for i in range(n):
        single = SonarRing(
            angles[i : i + 1], ranges[i : i + 1], offsets[i : i + 1], 6.0, BETA, 0.02
        )
        flat, delta = sonar_logodds_update(spec, T, single, model)
        np.add.at(parts, flat, delta)
    assert np.allclose(whole.logodds.ravel(), np.clip(parts, -4, 4), atol=1e-5)


# --- truth, agreement, exports ------------------------------------------------------------------


def _box_world():
    return world_from_dict(
        {
            "name": "box",
            "robot": {"start": [1.0, 1.0, 0.0], "radius": 0.2},
            "obstacles": [
                {"name": "outer", "material": "wall", "polygon": [[0, 0], [4, 0], [4, 3], [0, 3]]},
                {"name": "pillar", "material": "wall",
                 "polygon": [[2, 1], [3, 1], [3, 2], [2, 2]]},
            ],
        }
    )  # fmt: skip


def test_truth_raster_solid_pillar_free_room_solid_outside():
    world = _box_world()
    spec = GridSpec.for_world(world, 0.1)
    truth = rasterise_world(world, spec)

    def at(x, y):
        (r,), (c,) = spec.cell_of(np.array([[x, y]]))
        return bool(truth[r, c])

    assert at(2.5, 1.5)  # inside the pillar
    assert at(2.0, 1.5) and at(0.0, 1.5)  # on outlines
    assert not at(1.0, 1.0) and not at(3.5, 2.5)  # the room
    assert at(-0.3, 1.5)  # beyond the outer wall


def test_agreement_counts_observed_cells_only():
    world = _box_world()
    spec = GridSpec.for_world(world, 0.1)
    truth = rasterise_world(world, spec)
    g = OccupancyGrid(spec)
    empty = agreement(g, truth)
    assert empty.n_observed == 0 and empty.strict is None and empty.tolerant is None  # not NaN
    g.logodds[truth] = 2.0
    g.logodds[~truth] = -2.0
    a = agreement(g, truth)
    assert a.strict == 1.0 and a.tolerant == 1.0 and a.n_observed == spec.size
    g.logodds[~truth] = 2.0  # everything claimed occupied
    a = agreement(g, truth)
    assert a.strict == pytest.approx(truth.mean())
    assert a.strict < a.tolerant < 1.0


def test_map_server_round_trip(tmp_path):
    spec = GridSpec((-1.0, 2.0), 0.1, (5, 7))
    g = OccupancyGrid(spec)
    g.logodds[0, 0] = 3.0  # occupied, bottom-left
    g.logodds[4, 6] = -3.0  # free, top-right
    yaml_path = write_map_server(g, tmp_path)
    text = yaml_path.read_text()
    for key in ("image: map.pgm", "resolution: 0.1", "origin: [-1, 2, 0.0]", "negate: 0",
                "occupied_thresh: 0.65", "free_thresh: 0.196"):  # fmt: skip
        assert key in text
    pgm = (tmp_path / "map.pgm").read_bytes()
    assert pgm.startswith(b"P5\n7 5\n255\n")
    img = np.frombuffer(pgm[len(b"P5\n7 5\n255\n") :], np.uint8).reshape(5, 7)
    assert img[4, 0] == PGM_OCCUPIED and img[0, 6] == PGM_FREE and img[2, 3] == PGM_UNKNOWN
    back = read_map_server(yaml_path)
    assert back.spec == spec
    occ = back.occupancy()
    assert occ[0, 0] == 1 and occ[4, 6] == 0 and occ[2, 3] == -1


@pytest.mark.parametrize(
    "yaml_text,field",
    [
        ("image: map.pgm\norigin: [0, 0, 0]\n", "resolution"),
        ("image: map.pgm\nresolution: abc\norigin: [0, 0, 0]\n", "resolution"),
        ("image: map.pgm\nresolution: 0.1\norigin: [0, 0]\n", "origin"),
        ("image: map.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", "origin"),
        ("resolution: 0.1\norigin: [0, 0, 0]\n", "image"),
    ],
)
def test_bad_map_yaml_names_the_field(tmp_path, yaml_text, field):
    (tmp_path / "map.pgm").write_bytes(b"P5\n2 2\n255\n\x00\x00\x00\x00")
    (tmp_path / "map.yaml").write_text(yaml_text)
    with pytest.raises(MapFormatError, match=f"field '{field}'"):
        read_map_server(tmp_path / "map.yaml")


def test_truncated_pgm_is_an_error(tmp_path):
    (tmp_path / "map.pgm").write_bytes(b"P5\n4 4\n255\n\x00\x00")
    (tmp_path / "map.yaml").write_text("image: map.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFormatError, match="map.pgm: data"):
        read_map_server(tmp_path / "map.yaml")


def test_png_export_decodes_to_the_probabilities(tmp_path):
    spec = GridSpec((0.0, 0.0), 0.1, (3, 4))
    g = OccupancyGrid(spec)
    g.logodds[0, 0] = 4.0
    g.logodds[2, 3] = -4.0
    data = write_png(g, tmp_path / "map.png").read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    idat = data.index(b"IDAT")
    length = int.from_bytes(data[idat - 4 : idat], "big")
    raw = zlib.decompress(data[idat + 4 : idat + 4 + length])
    rows = np.frombuffer(raw, np.uint8).reshape(3, 5)[:, 1:]  # drop the filter bytes
    assert rows[2, 0] < 10 and rows[0, 3] > 245 and rows[1, 1] in (127, 128)


# --- SONMAP targets ----------------------------------------------------------------------------


def test_entropy_targets_lie_at_the_reachable_frontier():
    spec = GridSpec((0.0, 0.0), 0.05, (80, 160))  # 8 m x 4 m
    g = OccupancyGrid(spec)
    xs, _ = spec.centres_xy()
    g.logodds[:, xs < 4.0] = -3.0  # the left half is known free, the right half unknown
    g.logodds[:, (xs > 1.9) & (xs < 2.1)] = 3.0  # a wall at x = 2 ...
    g.logodds[30:50, (xs > 1.9) & (xs < 2.1)] = -3.0  # ... with a 1 m door
    targets = entropy_targets(g, np.array([1.0, 2.0, 0.0]))
    assert targets
    gains = [t.gain_bits for t in targets]
    assert gains == sorted(gains, reverse=True)
    for t in targets:
        assert t.xy[0] < 4.0  # targets stand on known free, reachable cells
    best = targets[0]
    assert 3.0 < best.xy[0] < 4.0  # next to the unknown half, through the door
    # The maxima tried before are left out before the best ten are taken: with the ten best
    # tried, the others are still proposed.
    few = SonmapConfig(max_targets=3)
    top = entropy_targets(g, np.array([1.0, 2.0, 0.0]), few)
    tried = np.array([t.xy for t in top])
    rest = entropy_targets(g, np.array([1.0, 2.0, 0.0]), few, avoid_xy=tried, avoid_m=0.4)
    assert len(rest) == 3
    assert all(np.hypot(*(np.asarray(t.xy) - tried).T).min() > 0.4 for t in rest)
    # A robot boxed in by walls has no reachable target.
    boxed = OccupancyGrid(spec)
    boxed.logodds[:, :] = 3.0
    assert entropy_targets(boxed, np.array([1.0, 2.0, 0.0])) == []
    with pytest.raises(ConfigError):
        SonmapConfig(separation_m=0.0)


def test_information_gain_sums_entropy_within_the_radius():
    from diktiometric.sonmap.strategy import information_gain

    h = np.ones((41, 41))  # every cell unknown: one bit each
    gain = information_gain(h, 0.05, 0.5)
    yy, xx = np.mgrid[-10:11, -10:11]
    in_disk = int(((xx * xx + yy * yy) * 0.05**2 <= 0.5**2).sum())
    assert gain[20, 20] == pytest.approx(in_disk)
    assert gain[0, 0] < gain[20, 20]  # a corner sees a quarter of the disk inside the grid
    h[:, 21:] = 0.0  # the right half known
    assert information_gain(h, 0.05, 0.5)[20, 20] < in_disk


# --- fig3: the acceptance figures ---------------------------------------------------------------


@pytest.fixture(scope="module")
def fig3_grid():
    from sensors.robot import SimRobot, drive_route
    from sensors.world import resolve_world

    world = resolve_world("fig3")
    robot = SimRobot(world, np.random.default_rng(1))
    observations = [obs for obs, _ in drive_route(robot, world.route_xy)]
    grid, poses = build_grid(observations, GridSpec.for_world(world, 0.05))
    return world, grid, poses


def test_fig3_glass_wall_is_occupied(fig3_grid):
    """Every cell the glass pane passes through (201, its two ends at the outer wall
    included) ends at p >= 0.8 along the built-in route."""
    world, grid, _ = fig3_grid
    stats = obstacle_cell_stats(grid, world, "glass")["glass-partition"]
    assert stats["cells"] == 201
    assert stats["observed"] == stats["cells"]
    assert stats["occupied_fraction"] == 1.0
    assert stats["p_median"] >= 0.95


def test_fig3_observed_cells_agree_with_truth(fig3_grid):
    world, grid, _ = fig3_grid
    a = agreement(grid, rasterise_world(world, grid.spec))
    assert a.tolerant >= 0.90
    assert a.strict >= 0.85


def test_fig3_bayes_arc_model_agrees_strictly():
    """The Bayes-shared arc (SonarModel.bayes_arc) trades glass cells for fewer false walls:
    strict agreement at least 0.90 (0.901-0.902 on seeds 1-3; docs/occupancy.md), and the
    right-hand side stays cut off."""
    from sensors.robot import SimRobot, drive_route
    from sensors.world import resolve_world

    world = resolve_world("fig3")
    robot = SimRobot(world, np.random.default_rng(1))
    observations = [obs for obs, _ in drive_route(robot, world.route_xy)]
    grid, poses = build_grid(observations, GridSpec.for_world(world, 0.05), SonarModel.bayes_arc())
    a = agreement(grid, rasterise_world(world, grid.spec))
    assert a.strict >= 0.90 and a.tolerant >= 0.93
    from diktiometric.planner import PlannerConfig, build_costmap, reachable_mask

    cm = build_costmap(grid.probability(), grid.spec, PlannerConfig(allow_unknown=True))
    xs, _ = grid.spec.centres_xy()
    assert not reachable_mask(cm, poses[0])[:, xs > 10.0].any()


@pytest.mark.parametrize("allow_unknown", [False, True])
def test_fig3_right_hand_side_is_unreachable(fig3_grid, allow_unknown):
    from diktiometric.planner import PlannerConfig, build_costmap, plan, reachable_mask

    world, grid, poses = fig3_grid
    cm = build_costmap(grid.probability(), grid.spec, PlannerConfig(allow_unknown=allow_unknown))
    for goal in ((13.0, 5.0), (12.0, 8.0), (11.0, 1.0)):
        assert not plan(cm, poses[0], goal).reachable
    xs, _ = grid.spec.centres_xy()
    reach = reachable_mask(cm, poses[0])
    assert not reach[:, xs > 10.0].any()
    assert plan(cm, poses[0], (4.0, 8.0)).reachable  # room A, through its door


def test_fused_grid_opens_a_door_the_sonar_alone_shuts_and_keeps_the_glass():
    """Symmetric's 1 m door, approached from the west room (8 sensings): the sonar alone
    puts its wide arcs across it and PP cannot plan into the east room even through unknown
    cells; fused with the laser (SonarModel.fused) the door is open. Along fig3's route the
    fused grid keeps the glass pane (at least 90 % of its cells at p >= 0.8; 92 % measured)
    and the right-hand side cut off."""
    from diktiometric.planner import PlannerConfig, build_costmap, plan, reachable_mask
    from sensors.robot import SimRobot, drive_route
    from sensors.world import resolve_world

    sonar_alone, fused = SonarModel(occlusion_logodds=None), SonarModel.fused()
    planner = PlannerConfig(robot_radius_m=0.30, allow_unknown=True)
    world = resolve_world("symmetric")
    robot = SimRobot(world, np.random.default_rng(1))
    observations = [obs for obs, _ in drive_route(robot, np.array([[3.5, 3.0], [3.8, 2.0]]))]
    passable = {}
    for name, model in (("sonar", sonar_alone), ("fused", fused)):
        grid, poses = build_grid(observations, GridSpec.for_world(world, 0.05), model)
        cm = build_costmap(grid.probability(), grid.spec, planner)
        passable[name] = plan(cm, poses[-1], (6.5, 2.0)).reachable
    assert passable == {"sonar": False, "fused": True}

    world = resolve_world("fig3")
    robot = SimRobot(world, np.random.default_rng(1))
    observations = [obs for obs, _ in drive_route(robot, world.route_xy)]
    grid, poses = build_grid(observations, GridSpec.for_world(world, 0.05), fused)
    assert obstacle_cell_stats(grid, world, "glass")["glass-partition"]["occupied_fraction"] >= 0.9
    cm = build_costmap(grid.probability(), grid.spec, planner)
    xs, _ = grid.spec.centres_xy()
    assert not reachable_mask(cm, poses[0])[:, xs > 10.0].any()
    assert plan(cm, poses[0], (4.0, 8.0)).reachable  # room A, through its door


def test_fused_grid_keeps_a_pane_that_later_readings_cross_at_grazing_incidence():
    """fig3's partition near its lower corner, heard face-on from x = 9.3 m, then crossed at
    grazing incidence by the cones of readings taken 1-4 m north-west (their echoes from the
    walls beyond): without the specular memory those cones erase the pane, and a target
    behind it is reachable through cells the grid knows free (SONMAP would vouch for it: the
    gap the robot was sent towards); the fused grid spares the cells that echoed and keeps
    the pane, and the target is cut off."""
    from diktiometric.planner import PlannerConfig, build_costmap, reachable_mask
    from sensors.robot import SimRobot, drive_route
    from sensors.world import resolve_world

    world = resolve_world("fig3")
    robot = SimRobot(world, np.random.default_rng(1))
    north_west = [[8.4, 3.2], [9.4, 3.6], [8.0, 4.4], [9.4, 4.6]]
    route = np.array([[9.3, 0.7], [9.3, 1.3]] + north_west * 3)
    observations = [obs for obs, _ in drive_route(robot, route)]
    held, behind = {}, {}
    for name, model in (
        ("fused", SonarModel.fused()),
        ("no memory", dataclasses.replace(SonarModel.fused(), specular_memory=False)),
    ):
        grid, poses = build_grid(observations, GridSpec.for_world(world, 0.05), model)
        xs, ys = grid.spec.centres_xy()
        pane = grid.logodds[np.ix_((ys > 0.4) & (ys < 1.2), (xs > 9.95) & (xs < 10.05))]
        held[name] = float((pane.max(axis=1) > math.log(0.65 / 0.35)).mean())
        cm = build_costmap(grid.probability(), grid.spec, PlannerConfig(0.3, free_thresh=0.46))
        (r,), (c,) = grid.spec.cell_of(np.array([10.6, 0.8]))  # behind the pane
        behind[name] = bool(reachable_mask(cm, poses[-1])[r, c])
    assert held["fused"] >= 0.9 and held["no memory"] <= 0.1
    assert behind == {"fused": False, "no memory": True}


# --- the command ---------------------------------------------------------------------------------


def _small_run_log(path):
    """A short run log of fig3 (the first few steps of its route), written by the run-log
    writer of sensors.logs."""
    from sensors.logs import RunLogHeader, RunLogWriter
    from sensors.robot import SimRobot, drive_route
    from sensors.world import resolve_world

    world = resolve_world("fig3")
    robot = SimRobot(world, np.random.default_rng(4))
    with RunLogWriter(path, RunLogHeader(world="fig3", seed=4, sensors={})) as writer:
        for k, (obs, _) in enumerate(drive_route(robot, world.route_xy)):
            writer.write(obs)
            if k == 8:
                break


def test_occupancy_command_on_a_run_log(tmp_path):
    import json

    from diktiometric.cli import main

    log_path = tmp_path / "run.jsonl"
    _small_run_log(log_path)
    out = tmp_path / "out"
    assert main(["occupancy", str(log_path), "--out", str(out), "--goal", "5", "1"]) == 0
    for name in ("map.yaml", "map.pgm", "map.png", "grid.png", "summary.json", "config.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pose"] == "true" and summary["ring_updates"] == 9
    assert summary["agreement"]["n_observed"] > 0
    assert "glass-partition" in summary["glass"]
    check = summary["planner_checks"][0]
    assert check["goal_xy"] == [5.0, 1.0] and check["unknown_allowed"]["reachable"]
    assert check["unknown_allowed"]["goal_region_reachable_cells"] > 0
    assert summary["reachability"]["truly_reachable_cells"] > 0
    loaded = read_map_server(out / "map.yaml")
    assert loaded.spec.shape == tuple(summary["grid_shape"])


def test_occupancy_command_refuses_a_log_without_sonar(tmp_path, capsys):
    from diktiometric.cli import main

    carmen = tmp_path / "laser.log"
    carmen.write_text("ODOM 0 0 0 0 0 0 0.0 host 0.0\n")
    assert main(["occupancy", str(carmen), "--out", str(tmp_path / "o")]) == 1
    assert "error" in capsys.readouterr().err


def test_strips_cover_exactly_the_cells_in_each_sector(spec):
    """The row strips hold every cell whose centre lies in a beam's sector, and no other."""
    from diktiometric.sonmap.sectors import sector_strips

    rng = np.random.default_rng(9)
    n = 40
    apex = rng.uniform(-2.0, 2.0, (n, 2))
    axis = rng.uniform(-math.pi, math.pi, n)
    axis[:4] = [0.0, math.pi / 2, math.pi, -math.pi / 2]  # edge rays near the axes
    reach = rng.uniform(0.05, 3.0, n)
    inner = np.where(np.arange(n) % 2 == 0, 0.0, reach * rng.uniform(0.2, 0.95, n))
    sector, row, c_lo, n_cols = sector_strips(spec, apex, axis, BETA, reach, inner)
    xs, ys = spec.centres_xy()
    gx, gy = np.meshgrid(xs, ys)
    for k in range(n):
        dx, dy = gx - apex[k, 0], gy - apex[k, 1]
        rho = np.hypot(dx, dy)
        along = dx * math.cos(axis[k]) + dy * math.sin(axis[k])
        across = dy * math.cos(axis[k]) - dx * math.sin(axis[k])
        # Strictly inside, with a margin of 1e-9 m for cells on the boundary itself; odd
        # sectors are annular (the cells within ``inner`` are left out).
        inside = (
            (rho < reach[k] - 1e-9)
            & (np.abs(across) < along * math.tan(BETA) - 1e-9)
            & ((rho > inner[k] + 1e-9) | (inner[k] == 0))
        )
        strict_out = (
            (rho > reach[k] + 1e-9)
            | (np.abs(across) > along * math.tan(BETA) + 1e-9)
            | ((rho < inner[k] - 1e-9) & (inner[k] > 0))
        )
        got = np.zeros(spec.shape, dtype=bool)
        for r, c0, m in zip(row[sector == k], c_lo[sector == k], n_cols[sector == k], strict=True):
            got[r, c0 : c0 + m] = True
        assert np.all(got[inside]), k
        assert not np.any(got & strict_out), k


def test_sonmap_reviews_proposals_on_fig3(fig3_grid):
    from diktiometric.planner import PlannerConfig, build_costmap, reachable_mask
    from diktiometric.sonmap.strategy import review_proposal

    world, grid, poses = fig3_grid
    robot = poses[-1]
    ok = review_proposal(grid, robot, (4.0, 7.5))  # room A, where the robot has been
    assert ok.accept and ok.consensus > 0.5 and ok.counter_xy is None
    reach = reachable_mask(
        build_costmap(grid.probability(), grid.spec, PlannerConfig(allow_unknown=True)), robot
    )
    for target, reason in (((10.0, 3.0), "occupied"), ((13.0, 5.0), "unreachable")):
        review = review_proposal(grid, robot, target)
        assert not review.accept and review.consensus == 0.0 and reason in review.reason
        # The counter-proposal is a reachable cell on this side of the glass, near the target.
        cx, cy = review.counter_xy
        (r,), (c,) = grid.spec.cell_of(np.array([[cx, cy]]))
        assert reach[r, c] and cx < 10.0
        assert math.hypot(cx - target[0], cy - target[1]) < 3.5
    out = review_proposal(grid, robot, (-50.0, 0.0))
    assert not out.accept and "outside" in out.reason


def test_the_split_modules_and_the_old_import_path_hold_the_same_objects():
    """occupancy.py re-exports what its parts define, so callers of the old names keep
    working."""
    from diktiometric.sonmap import gridspec, mapio, occupancy, report, scoring, sonar_model

    assert occupancy.GridSpec is gridspec.GridSpec
    assert occupancy.SonarModel is sonar_model.SonarModel
    assert occupancy.write_map_server is mapio.write_map_server
    assert occupancy.FREE_THRESH == mapio.FREE_THRESH and occupancy.agreement is scoring.agreement
    assert report.summarise.__module__ == "diktiometric.sonmap.report"
    for name in occupancy.__all__:
        assert hasattr(occupancy, name), name


def test_entropy_targets_stand_on_cells_observed_free():
    # A known-free room, then a tongue of weakly free cells (the fading far end of a sonar
    # cone: under the planner's free_thresh, within the observed bound) reaching into the
    # unknown. The planner would pass the tongue; with the observed bound (stand_logodds 0.5,
    # not the default) SONMAP's targets stay on observed free cells.
    from diktiometric.planner import PlannerConfig
    from diktiometric.sonmap.strategy import stand_mask

    spec = GridSpec((0.0, 0.0), 0.05, (80, 160))  # 8 m x 4 m
    xs, ys = spec.centres_xy()
    planner = PlannerConfig(robot_radius_m=0.3, free_thresh=0.46)
    g = OccupancyGrid(spec)
    g.logodds[:, xs < 3.0] = -2.0
    tongue = (xs[None, :] >= 3.0) & (xs[None, :] < 6.0) & (np.abs(ys[:, None] - 2.0) < 0.6)
    g.logodds[tongue] = -0.3  # p = 0.43 < 0.46, but |log-odds| <= 0.5: not observed
    T = np.array([1.0, 2.0, 0.0])
    observed = SonmapConfig(stand_logodds=0.5)
    stand = stand_mask(g, T, observed, planner)
    assert stand[40, 20] and not (stand & tongue).any()
    targets = entropy_targets(g, T, observed, planner)
    assert targets and all(t.xy[0] < 3.0 for t in targets)
    # With the bound at the planner's own free_thresh the tongue is a place to stand again.
    loose = SonmapConfig(stand_logodds=0.1)
    assert (stand_mask(g, T, loose, planner) & tongue).any()
    assert max(t.xy[0] for t in entropy_targets(g, T, loose, planner)) > 3.0
    # The robot on a weakly free cell stands on the nearest observed free one (within 0.6 m).
    assert stand_mask(g, np.array([3.2, 2.0, 0.0]), observed, planner)[40, 20]
    # The run's start: nothing settled beyond the robot's own disk, no target there; the
    # planner's free cells serve until the sonar has settled some.
    from diktiometric.sonmap.strategy import choose_stand

    start = OccupancyGrid(spec)
    start.logodds[:, :] = -0.3
    near = (xs[None, :] - 1.0) ** 2 + (ys[:, None] - 2.0) ** 2 <= 0.35**2
    start.logodds[near] = -2.0
    strict = stand_mask(start, T, observed, planner)
    assert strict.any() and not (strict & ~near).any()
    stand, targets, _ = choose_stand(start, T, observed, planner)
    assert stand.sum() == strict.sum()  # targets within the disk first ...
    tried = np.array([T[:2]])  # ... tried: only the planner's cells are left
    stand, targets, _ = choose_stand(start, T, observed, planner, tried, 0.5)
    assert targets and stand.sum() > 10 * near.sum()
    assert all(np.hypot(t.xy[0] - 1.0, t.xy[1] - 2.0) > 0.5 for t in targets)
    with pytest.raises(ConfigError):
        SonmapConfig(stand_logodds=-1.0)


def test_gridspec_sample_reads_cells_and_marks_points_off_the_grid():
    spec = GridSpec(origin_xy=(0.0, 0.0), resolution_m=0.5, shape=(2, 3))
    values = np.arange(6, dtype=float).reshape(2, 3)
    got = spec.sample(values, np.array([[0.1, 0.1], [1.2, 0.7], [-0.1, 0.2], [0.2, 1.01]]))
    assert got[:2].tolist() == [0.0, 5.0]
    assert np.isinf(got[2:]).all()
    assert spec.sample(values, [1.2, 0.2], outside=-1.0).tolist() == [2.0]
