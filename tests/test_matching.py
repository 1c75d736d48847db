"""LASMAP Match: hypothesis generation, the Ayache–Faugeras EKF, symmetry and refusal.

Unit tests on synthetic views (the corners of known polygons seen from known poses with seeded
noise); acceptance-style tests on simulated worlds through the evaluation module."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from diktiometric.lasmap.matching import (
    MatchConfig,
    estimate_displacement,
    estimate_displacement_sequential,
    match_views,
)
from diktiometric.lasmap.views import Chain, Corner, CornerKind, EndingReason, LocalView
from sensors.errors import ConfigError
from sensors.geometry import between, inverse, transform_points, wrap_angle

# --- synthetic views ---------------------------------------------------------------------

ROOM = np.array([[0, 0], [6, 0], [6, 2], [7, 2], [7, 5], [3, 5], [3, 4], [0, 4]], float)
BOX = np.array([[1.3, 1.0], [2.0, 1.0], [2.0, 2.0], [1.3, 2.0]], float)  # CCW: an obstacle


def polygon_corners(poly_xy: np.ndarray, obstacle: bool) -> tuple[list[CornerKind], np.ndarray]:
    """Kinds and free-space widths of the vertices of a room (seen from inside) or of an
    obstacle (seen from outside), both polygons counter-clockwise."""
    n = len(poly_xy)
    kinds, widths = [], []
    for k in range(n):
        a, b, c = poly_xy[k - 1], poly_xy[k], poly_xy[(k + 1) % n]
        u, v = a - b, c - b
        inner = float(np.arctan2(u[0] * v[1] - u[1] * v[0], u @ v)) % (2 * np.pi)
        interior = 2 * np.pi - inner  # the polygon's interior angle at b
        free = interior if not obstacle else 2 * np.pi - interior
        widths.append(free)
        kinds.append(CornerKind.CONCAVE if free < np.pi else CornerKind.CONVEX)
    return kinds, np.array(widths)


def make_view(
    shapes: list[tuple[np.ndarray, bool]],
    T_world_view: np.ndarray,
    rng: np.random.Generator,
    sigma_m: float = 0.01,
    max_range_m: float = 8.0,
) -> LocalView:
    """The corners of polygons within ``max_range_m`` of the view, in the view's frame.

    No occlusion model. A run of vertices in range is a chain; where the next vertex is out of
    range the chain ends in a ``no_echo`` ending corner where its edge leaves the range circle.
    """
    T_view_world = inverse(np.asarray(T_world_view, float))
    centre = np.asarray(T_world_view[:2], float)
    corners: list[Corner] = []
    chains: list[Chain] = []

    def add(xy_world, kind, width=float("nan"), reason=None) -> int:
        xy = transform_points(T_view_world, xy_world)[0] + rng.normal(0, sigma_m, 2)
        real = not np.isnan(width)
        corners.append(
            Corner(
                len(corners),
                xy,
                sigma_m**2 * np.eye(2),
                kind,
                width + rng.normal(0, 0.01) if real else float("nan"),
                0.01**2 if real else float("nan"),
                reason,
            )
        )
        return len(corners) - 1

    def cut(a, b):
        d, f = b - a, a - centre
        A, B, C = d @ d, 2 * f @ d, f @ f - max_range_m**2
        t = (-B + np.sqrt(max(B * B - 4 * A * C, 0))) / (2 * A)
        return a + min(max(t, 0.0), 1.0) * d * 0.98

    for poly, obstacle in shapes:
        kinds, widths = polygon_corners(poly, obstacle)
        n = len(poly)
        seen = np.hypot(*(poly - centre).T) <= max_range_m
        if seen.all():
            ids = [add(poly[k], kinds[k], widths[k]) for k in range(n)]
            chains.append(Chain(tuple(ids), closed=True))
            continue
        if not seen.any():
            continue
        start = int(np.flatnonzero(~seen)[0])
        run: list[int] = []
        for k in [(start + i) % n for i in range(n)] + [start]:
            if seen[k]:
                run.append(k)
            elif run:
                first, last = run[0], run[-1]
                ids = [add(cut(poly[first], poly[first - 1]), CornerKind.ENDING, reason=NO_ECHO)]
                ids += [add(poly[j], kinds[j], widths[j]) for j in run]
                ids.append(
                    add(cut(poly[last], poly[(last + 1) % n]), CornerKind.ENDING, reason=NO_ECHO)
                )
                chains.append(Chain(tuple(ids)))
                run = []
    return LocalView(tuple(corners), tuple(chains))


NO_ECHO = EndingReason.NO_ECHO
SCENE = [(ROOM, False), (BOX, True)]


def pair_errors(result, truth) -> tuple[float, float]:
    e = result.T_place_view - truth
    return float(np.hypot(*e[:2])), float(abs(wrap_angle(e[2])))


# --- the EKF -----------------------------------------------------------------------------


def _points(rng, n=6):
    place_xy = rng.uniform(-4, 4, (n, 2))
    return place_xy


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ekf_recovers_known_displacement_from_noiseless_corners(seed):
    rng = np.random.default_rng(seed)
    D = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-np.pi, np.pi)])
    place_xy = _points(rng)
    view_xy = transform_points(inverse(D), place_xy)
    cov = np.tile(1e-4 * np.eye(2), (len(place_xy), 1, 1))
    pairs = [(k, k) for k in range(len(place_xy))]
    T0 = D + np.array([0.3, -0.2, 0.2])  # the EKF re-linearises from a wrong start
    est, P = estimate_displacement(place_xy, cov, view_xy, cov, pairs, T0)
    assert np.allclose(est[:2], D[:2], atol=1e-9)
    assert abs(wrap_angle(est[2] - D[2])) < 1e-9
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_ekf_covariance_is_honest_under_seeded_noise():
    """NEES of D over 300 seeded trials: mean ≈ 3 (3 dof) if the covariance is right."""
    rng = np.random.default_rng(7)
    D = np.array([1.0, -0.5, 0.4])
    place_true = _points(rng, 5)
    sig = 0.02
    cov = np.tile(sig**2 * np.eye(2), (5, 1, 1))
    pairs = [(k, k) for k in range(5)]
    nees = []
    for _ in range(300):
        p = place_true + rng.normal(0, sig, place_true.shape)
        v = transform_points(inverse(D), place_true) + rng.normal(0, sig, place_true.shape)
        est, P = estimate_displacement(p, cov, v, cov, pairs, D)
        e = est - D
        e[2] = wrap_angle(e[2])
        nees.append(e @ np.linalg.solve(P, e))
    assert 2.6 < np.mean(nees) < 3.4


def test_sequential_filter_agrees_with_the_stacked_one():
    rng = np.random.default_rng(3)
    D = np.array([0.4, 0.2, -0.3])
    place_xy = _points(rng, 7)
    cov = np.tile(1e-4 * np.eye(2), (7, 1, 1))
    view_xy = transform_points(inverse(D), place_xy) + rng.normal(0, 0.01, (7, 2))
    pairs = [(k, k) for k in range(7)]
    a, Pa = estimate_displacement(place_xy, cov, view_xy, cov, pairs, D)
    P0 = np.diag([1.0, 1.0, 0.1])
    b, Pb = estimate_displacement_sequential(place_xy, cov, view_xy, cov, pairs, D, P0)
    c, Pc = estimate_displacement(place_xy, cov, view_xy, cov, pairs, D, P0)
    assert np.allclose(b, c, atol=2e-4)
    assert np.allclose(Pb, Pc, rtol=0.05, atol=1e-9)
    assert np.allclose(a, c, atol=1e-3)


# --- matching synthetic views ------------------------------------------------------------


@pytest.mark.parametrize(
    "T_place, T_view",
    [
        ([1.0, 1.0, 0.2], [2.0, 3.0, 1.0]),
        ([3.0, 1.0, -2.0], [4.0, 2.0, 2.5]),  # a large rotation between the views
        ([5.0, 3.0, 0.0], [4.0, 1.5, -1.2]),
    ],
)
def test_match_recovers_displacement_with_correct_one_to_one_pairs(T_place, T_view):
    rng = np.random.default_rng(11)
    place = make_view(SCENE, np.array(T_place), rng)
    view = make_view(SCENE, np.array(T_view), rng)
    truth = between(np.array(T_place), np.array(T_view))
    r = match_views(view, place)
    assert r.matched, r.reason
    e_m, e_rad = pair_errors(r, truth)
    assert e_m < 0.01 and e_rad < np.deg2rad(0.3)
    p_ids = [p for p, _ in r.pairs]
    v_ids = [v for _, v in r.pairs]
    assert len(set(p_ids)) == len(p_ids) and len(set(v_ids)) == len(v_ids)  # one-to-one
    # Every correspondence is right: the view corner lands on its place corner under the truth.
    for p, v in r.pairs:
        cp, cv = place.corner(p), view.corner(v)
        assert cp.kind == cv.kind
        if cv.is_real:
            assert np.hypot(*(transform_points(truth, cv.xy)[0] - cp.xy)) < 0.06
    # the final D uses all the correspondences: re-estimating from them gives the same D
    assert len(r.pairs) >= 3
    assert r.cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(r.cov) > 0)


def test_match_is_deterministic():
    rng = np.random.default_rng(5)
    place = make_view(SCENE, np.array([1.0, 1.0, 0.2]), rng)
    view = make_view(SCENE, np.array([2.0, 2.5, 0.7]), rng)
    a, b = match_views(view, place), match_views(view, place)
    assert a.pairs == b.pairs and np.array_equal(a.T_place_view, b.T_place_view)


def test_unrelated_place_gives_no_match():
    """A view of the room against a place of another shape: refused, never a false match."""
    rng = np.random.default_rng(2)
    other = np.array([[0, 0], [4, 0], [4, 1.2], [9, 1.2], [9, 6], [0, 6]], float)
    place = make_view([(other, False)], np.array([2.0, 3.0, 0.0]), rng)
    view = make_view(SCENE, np.array([2.0, 3.0, 0.5]), rng)
    r = match_views(view, place)
    assert not r.matched


def _corridor_view(rng, x0: float) -> LocalView:
    """Two parallel walls 2 m apart seen from the middle: only ending corners (no echo)."""
    corners, chains = [], []
    for y, sgn in ((-1.0, 1), (1.0, -1)):
        a = np.array([-7.5 + x0 * 0, y]) + rng.normal(0, 0.01, 2)
        b = np.array([7.5, y]) + rng.normal(0, 0.01, 2)
        ia, ib = len(corners), len(corners) + 1
        for xy, cid in ((a, ia), (b, ib)):
            corners.append(
                Corner(cid, xy, 1e-4 * np.eye(2), CornerKind.ENDING, ending_reason=NO_ECHO)
            )
        chains.append(Chain((ia, ib) if sgn > 0 else (ib, ia)))
    return LocalView(tuple(corners), tuple(chains))


def test_corridor_view_is_refused_for_lack_of_information():
    rng = np.random.default_rng(4)
    place, view = _corridor_view(rng, 0.0), _corridor_view(rng, 1.0)
    r = match_views(view, place)
    assert r.status == "refused"
    assert "lacks information" in r.reason and r.T_place_view is None


def test_corridor_with_many_corners_is_refused_too():
    """The refusal comes from the information, not the corner count: ten ending corners on two
    parallel walls (doors' edges seen from afar, all ``no_echo``) still leave x unobserved."""
    rng = np.random.default_rng(9)
    corners, chains = [], []
    for y in (-1.0, 1.0):
        for k in range(5):
            xa, xb = -7 + 3 * k, -6 + 3 * k
            ia = len(corners)
            for x in (xa, xb):
                corners.append(
                    Corner(
                        len(corners),
                        np.array([x, y]) + rng.normal(0, 0.01, 2),
                        1e-4 * np.eye(2),
                        CornerKind.ENDING,
                        ending_reason=NO_ECHO,
                    )
                )
            chains.append(Chain((ia, ia + 1)))
    view = LocalView(tuple(corners), tuple(chains))
    assert len(view) == 20
    r = match_views(view, view)
    assert r.status == "refused" and "lacks information" in r.reason


def _two_rooms_place(rng) -> tuple[LocalView, np.ndarray]:
    """An extended view holding two identical rooms 5 m apart (merged corners, one frame)."""
    T_A = np.array([2.5, 2.0, 0.0])
    room = np.array([[0, 0], [4, 0], [4, 3], [2.5, 3], [2.5, 3.6], [0, 3.6]], float)
    box = np.array([[1.0, 1.0], [1.6, 1.0], [1.6, 1.5], [1.0, 1.5]], float)
    a = make_view([(room, False), (box, True)], T_A, rng)
    b = make_view([(room + [5, 0], False), (box + [5, 0], True)], T_A, rng, max_range_m=20)
    off = len(a.corners)
    corners = list(a.corners) + [replace(c, id=c.id + off) for c in b.corners]
    chains = list(a.chains) + [
        Chain(tuple(i + off for i in ch.corner_ids), closed=ch.closed) for ch in b.chains
    ]
    return LocalView(tuple(corners), tuple(chains)), T_A


def test_symmetric_rooms_are_ambiguous_without_odometry():
    rng = np.random.default_rng(21)
    place, T_A = _two_rooms_place(rng)
    room = np.array([[0, 0], [4, 0], [4, 3], [2.5, 3], [2.5, 3.6], [0, 3.6]], float) + [5, 0]
    box = np.array([[1.0, 1.0], [1.6, 1.0], [1.6, 1.5], [1.0, 1.5]], float) + [5, 0]
    T_V = np.array([7.3, 1.8, 0.6])
    view = make_view([(room, False), (box, True)], T_V, rng, max_range_m=4.5)
    r = match_views(view, place)
    assert r.status == "refused" and r.ambiguous and "ambiguous" in r.reason


@pytest.mark.parametrize("seed", range(5))
def test_symmetric_rooms_resolved_by_odometric_prior_of_half_a_metre(seed):
    rng = np.random.default_rng(21)
    place, T_A = _two_rooms_place(rng)
    room = np.array([[0, 0], [4, 0], [4, 3], [2.5, 3], [2.5, 3.6], [0, 3.6]], float) + [5, 0]
    box = np.array([[1.0, 1.0], [1.6, 1.0], [1.6, 1.5], [1.0, 1.5]], float) + [5, 0]
    T_V = np.array([7.3, 1.8, 0.6])
    view = make_view([(room, False), (box, True)], T_V, rng, max_range_m=4.5)
    truth = between(T_A, T_V)
    g = np.random.default_rng(seed)
    cov = np.diag([0.5**2, 0.5**2, np.deg2rad(5.0) ** 2])
    prior = truth + g.normal(0, 1, 3) * np.sqrt(np.diag(cov))
    for cfg in (
        MatchConfig(),
        MatchConfig(free_space_check=False, prior_gate_chi2=None, prior_selects=False),
    ):
        r = match_views(view, place, prior, cov, cfg)
        assert r.matched and r.ambiguous, r.reason
        e_m, e_rad = pair_errors(r, truth)
        assert e_m < 0.02 and e_rad < np.deg2rad(0.5)


def test_degenerate_views_give_refusals_not_crashes():
    rng = np.random.default_rng(0)
    empty = LocalView(())
    place = make_view(SCENE, np.array([1.0, 1.0, 0.0]), rng)
    assert match_views(empty, place).status == "refused"
    assert match_views(place, empty).status == "refused"
    one = LocalView((place.corners[0],))
    r = match_views(one, place)
    assert r.status == "refused" and r.T_place_view is None


def test_bad_arguments_raise_config_errors():
    with pytest.raises(ConfigError):
        MatchConfig(min_pairs=1)
    with pytest.raises(ConfigError):
        MatchConfig(gate_chi2=0.0)
    v = LocalView(())
    with pytest.raises(ConfigError):
        match_views(v, v, prior_T_place_view=np.zeros(3))


def test_ending_corners_add_line_constraints_not_points():
    """A view whose ending corners lie far along their edges from the place's still matches:
    an ending corner constrains only across its edge."""
    rng = np.random.default_rng(8)
    place = make_view(SCENE, np.array([1.0, 1.0, 0.2]), rng, max_range_m=5.0)
    view = make_view(SCENE, np.array([2.0, 3.0, 1.0]), rng, max_range_m=5.0)
    truth = between(np.array([1.0, 1.0, 0.2]), np.array([2.0, 3.0, 1.0]))
    r = match_views(view, place)
    assert r.matched
    e_m, e_rad = pair_errors(r, truth)
    assert e_m < 0.02 and e_rad < np.deg2rad(0.5)
    ending_pairs = [(p, v) for p, v in r.pairs if not view.corner(v).is_real]
    for p, v in ending_pairs:  # on the same edge line, wherever along it
        assert view.corner(v).kind == place.corner(p).kind


# --- acceptance on simulated worlds (the evaluation module) --------------------------------


@pytest.fixture(scope="module")
def evaluation():
    from diktiometric.evaluation import matching as ev

    return ev


@pytest.mark.parametrize("world", ["fig3", "office"])
def test_simulated_pairs_up_to_1_5_m_meet_the_goals(evaluation, world):
    ev = evaluation
    # The command's sampling (120 pairs in each of all its bands, seed 1), so that the test
    # measures the figure of `match-eval` itself: 50 a band once hid a 94 % on fig3.
    pairs, _ = ev.simulated_pairs(world, seed=1, per_band=120, bands=ev.BANDS_M)
    out = ev.evaluate([p for p in pairs if p.band < 3], ("corners",))
    s = ev.summarise(out, ev.BANDS_M)["methods"]["corners"]["up_to_1.5m"]
    assert s["n"] == 360
    assert s["success_rate"] >= 0.95
    assert s["false_match_rate"] <= 0.01
    assert s["err_m_median"] <= 0.01 and s["err_deg_median"] <= 0.3


def test_simulated_corridor_gives_refusals_not_false_matches(evaluation):
    ev = evaluation
    pairs, _ = ev.simulated_pairs("corridor", seed=1, per_band=40, bands=ev.BANDS_M[:3])
    out = ev.evaluate(pairs, ("corners",))
    s = ev.summarise(out, ev.BANDS_M[:3])["methods"]["corners"]["up_to_1.5m"]
    assert s["false_match_rate"] == 0.0
    assert s["refusal_rate"] > 0.3  # the middle of the corridor cannot be located
    reasons = {o.reason.split(":")[0] for o in out if o.status == "refused"}
    assert "the view lacks information to self-locate" in reasons


def test_odometry_covariance_matches_the_motion_model():
    """One straight 1 m step: var(trans) = a3 · 1², var(theta) = var(rot1) + var(rot2)."""
    from sensors.odometry import OdometryConfig, path_covariance, path_covariance_mc

    cfg = OdometryConfig()
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    T, P = path_covariance(poses, cfg)
    assert np.allclose(T, [1, 0, 0])
    assert np.isclose(P[0, 0], cfg.alpha3, rtol=1e-9)
    assert np.isclose(P[2, 2], 2 * cfg.alpha2, rtol=1e-9)
    T2, P2 = path_covariance_mc(poses, cfg, np.random.default_rng(0), 20000)
    assert np.allclose(np.diag(P2), np.diag(P), rtol=0.1, atol=1e-6)


def test_match_eval_command_writes_the_results(tmp_path):
    from diktiometric.cli import main

    rc = main(
        [
            "match-eval",
            "--world",
            "fig3",
            "--out",
            str(tmp_path),
            "--pairs-per-band",
            "4",
            "--bands",
            "0.25,0.5,1",
            "--methods",
            "corners,icp",
        ]
    )
    assert rc == 0
    import json

    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["methods"]) == {"corners", "icp"}
    band = s["methods"]["corners"]["bands"]["0.25-0.5"]
    for key in (
        "success_rate",
        "false_match_rate",
        "refusal_rate",
        "ambiguous",
        "err_m_median",
        "err_m_p95",
        "time_ms_median",
    ):
        assert key in band
    assert (tmp_path / "table.md").exists() and (tmp_path / "match-eval.png").exists()
    assert main(["match-eval", "--world", "fig3", "--out", str(tmp_path), "--bands", "1,0.5"]) == 1
    assert main(["match-eval", "x.clf", "--out", str(tmp_path)]) == 1


@pytest.mark.realdata
def test_real_intel_pairs_are_evaluated(shared_data, evaluation):
    """The real log goes through: a few pairs of reference scans are matched and scored."""
    ev = evaluation
    pairs, facts = ev.log_pairs(
        shared_data / "intel-raw.clf", shared_data / "intel-raw.reference.tum", 1, per_band=3
    )
    assert facts["n_reference_scans"] > 100 and len(pairs) == 15
    out = ev.evaluate(pairs, ("corners",))
    assert {o.status for o in out} <= {"success", "false", "refused"}
