"""LASMAP Merge: topology, the paper's WLS (dense and sparse), the classical fusion, and the
paper's Fig. 2 claim measured on seeded scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diktiometric.evaluation.merge_metrics import Errors
from diktiometric.evaluation.merge_scenes import Fig2Config, fig2_scene
from diktiometric.evaluation.merging import fig2_merges, run_fig2
from diktiometric.lasmap.merging import (
    build_topology,
    merge_classical,
    merge_factor_graph,
    merge_wls,
)
from diktiometric.lasmap.views import (
    Chain,
    Corner,
    CornerKind,
    EndingReason,
    InternalRelation,
    LocalView,
)
from sensors.errors import ConfigError
from sensors.geometry import inverse, transform_points

I2 = np.eye(2)


def corner(cid, xy, sigma=0.01, kind=CornerKind.CONCAVE, width=math.pi / 2):
    if kind is CornerKind.ENDING:
        return Corner(
            cid, np.asarray(xy, float), I2 * sigma**2, kind, ending_reason=EndingReason.NO_ECHO
        )
    return Corner(cid, np.asarray(xy, float), I2 * sigma**2, kind, width, 1e-6)


def view_of(T_place_view, ids, xy_place, kinds=None, chains=(), relations=(), sigma=0.01):
    xy = transform_points(inverse(np.asarray(T_place_view, float)), np.asarray(xy_place, float))
    kinds = kinds or [CornerKind.CONCAVE] * len(ids)
    cs = tuple(corner(i, p, sigma, k) for i, p, k in zip(ids, xy, kinds, strict=True))
    return LocalView(cs, tuple(chains), tuple(relations))


T0 = np.array([1.0, 0.5, 0.4])


def shape(chains):
    return [(c.corner_ids, c.closed) for c in chains]


# --- topology (section 2.2.A) ---------------------------------------------------------------


def test_ids_paired_keep_place_id_and_new_corners_get_fresh_ids():
    E = view_of(np.zeros(3), [3, 7], [[0, 0], [4, 0]], chains=[Chain((3, 7))])
    L = view_of(T0, [0, 1, 2], [[0, 0], [4, 0], [4, 3]], chains=[Chain((0, 1, 2))])
    topo = build_topology(E, L, [(3, 0), (7, 1)], T0)
    assert [c.id for c in topo.corners] == [3, 7, 8]
    assert topo.view_to_new == {0: 3, 1: 7, 2: 8}
    assert topo.corners[2].place_id is None and topo.corners[2].view_id == 2
    assert shape(topo.chains) == [((3, 7, 8), False)]


def test_chains_that_the_view_connects_join():
    E = view_of(
        np.zeros(3),
        [0, 1, 2, 3],
        [[0, 0], [4, 0], [4, 3], [2, 3]],
        chains=[Chain((0, 1)), Chain((2, 3))],
    )
    L = view_of(T0, [10, 11], [[4, 0], [4, 3]], chains=[Chain((10, 11))])
    topo = build_topology(E, L, [(1, 10), (2, 11)], T0)
    assert shape(topo.chains) == [((0, 1, 2, 3), False)]


def test_closed_polygon_is_detected():
    square = [[0, 0], [4, 0], [4, 4], [0, 4]]
    E = view_of(np.zeros(3), [0, 1, 2, 3], square, chains=[Chain((0, 1, 2, 3))])
    L = view_of(T0, [5, 6], [square[3], square[0]], chains=[Chain((5, 6))])
    topo = build_topology(E, L, [(3, 5), (0, 6)], T0)
    assert len(topo.chains) == 1
    assert topo.chains[0].closed
    assert sorted(topo.chains[0].corner_ids) == [0, 1, 2, 3]


def test_ending_corner_is_replaced_when_its_real_corner_is_seen():
    # E saw walls 0-1 and the start of 1-2 up to an ending corner 9 at (4, 1.2)
    kinds = [CornerKind.CONCAVE, CornerKind.CONCAVE, CornerKind.ENDING]
    E = view_of(np.zeros(3), [0, 1, 9], [[0, 0], [4, 0], [4, 1.2]], kinds, [Chain((0, 1, 9))])
    L = view_of(T0, [20, 21, 22], [[0, 0], [4, 0], [4, 3]], chains=[Chain((20, 21, 22))])
    T_hat = T0 + np.array([0.003, -0.002, 0.001])
    topo = build_topology(E, L, [(0, 20), (1, 21)], T_hat)
    assert topo.replaced_endings == (9,)
    new = {c.id: c for c in topo.corners}
    assert set(new) == {0, 1, 9}
    assert new[9].kind is CornerKind.CONCAVE and new[9].place_id is None and new[9].view_id == 22
    r = merge_wls(E, L, [(0, 20), (1, 21)], T_hat, np.diag([1e-4, 1e-4, 1e-5]))
    # the replaced corner sits at the real corner, not at E's last point seen
    assert np.linalg.norm(r.view.corner(9).xy - np.array([4.0, 3.0])) < 0.05
    assert r.view.corner(9).is_real


def test_view_ending_is_dropped_where_the_place_has_the_real_corner():
    E = view_of(np.zeros(3), [0, 1, 2], [[0, 0], [4, 0], [4, 3]], chains=[Chain((0, 1, 2))])
    kinds = [CornerKind.CONCAVE, CornerKind.CONCAVE, CornerKind.ENDING]
    L = view_of(T0, [5, 6, 7], [[0, 0], [4, 0], [4, 1.0]], kinds, [Chain((5, 6, 7))])
    topo = build_topology(E, L, [(0, 5), (1, 6)], T0)
    assert topo.dropped_view_ids == (7,)
    assert [c.id for c in topo.corners] == [0, 1, 2]
    assert topo.corners[2].view_id is None  # L's ending is not a measurement of corner 2


def test_paired_endings_never_measure_a_corner():
    kinds_e = [CornerKind.CONCAVE, CornerKind.ENDING, CornerKind.ENDING]
    E = view_of(np.zeros(3), [0, 1, 2], [[0, 0], [2, 0], [0, 1.0]], kinds_e, [Chain((1, 0, 2))])
    # the view sees the real corner where E's ending 1 was, and wall 0-2 further than E did
    kinds_v = [CornerKind.CONCAVE, CornerKind.CONCAVE, CornerKind.ENDING]
    L = view_of(T0, [5, 6, 7], [[0, 0], [4, 0], [0, 2.5]], kinds_v, [Chain((6, 5, 7))])
    topo = build_topology(E, L, [(0, 5), (1, 6), (2, 7)], T0)
    new = {c.id: c for c in topo.corners}
    assert topo.replaced_endings == (1, 2)
    assert new[1].kind is CornerKind.CONCAVE and new[1].place_id is None
    assert new[2].kind is CornerKind.ENDING and new[2].view_id == 7 and new[2].place_id is None
    # the other way round: E saw further, so the view's ending is dropped
    L2 = view_of(
        T0, [5, 7], [[0, 0], [0, 0.5]], [CornerKind.CONCAVE, CornerKind.ENDING], [Chain((5, 7))]
    )
    topo2 = build_topology(E, L2, [(0, 5), (2, 7)], T0)
    assert topo2.dropped_view_ids == (7,) and topo2.replaced_endings == ()


@pytest.mark.parametrize("pairs", [[(5, 0)], [(0, 9)], [(0, 0), (0, 1)], [(0, 0), (1, 0)]])
def test_bad_correspondences_are_errors(pairs):
    E = view_of(np.zeros(3), [0, 1], [[0, 0], [1, 0]])
    L = view_of(T0, [0, 1], [[0, 0], [1, 0]])
    with pytest.raises(ConfigError):
        build_topology(E, L, pairs, T0)


def test_empty_views_give_an_empty_result():
    empty = LocalView(())
    for r in (
        merge_wls(empty, empty, [], np.zeros(3), np.zeros((3, 3))),
        merge_classical(empty, empty, [], np.zeros(3), np.zeros((3, 3))),
    ):
        assert len(r.view) == 0 and r.view.chains == ()


@pytest.mark.parametrize(
    "T, cov", [([0, 0, float("nan")], np.eye(3)), ([0, 0, 0], -np.eye(3)), ([0, 0], np.eye(3))]
)
def test_bad_displacement_is_an_error(T, cov):
    E = view_of(np.zeros(3), [0], [[0, 0]])
    with pytest.raises(ConfigError):
        merge_wls(E, E, [(0, 0)], np.asarray(T, float), cov)


# --- estimators (section 2.2.B) ------------------------------------------------------------


def test_wls_without_relations_and_exact_D_is_the_information_weighted_mean():
    E = LocalView((Corner(0, np.array([1.0, 2.0]), np.diag([0.04, 0.01]), CornerKind.CONCAVE),))
    L = LocalView((Corner(0, np.array([0.1, 0.3]), np.diag([0.01, 0.04]), CornerKind.CONCAVE),))
    T = np.array([1.0, 1.5, 0.0])
    r = merge_wls(E, L, [(0, 0)], T, np.zeros((3, 3)), relations=False)
    # x: (1.0/0.04 + 1.1/0.01) / (1/0.04 + 1/0.01); y: (2.0/0.01 + 1.8/0.04) / (...)
    expect = np.array([(25 * 1.0 + 100 * 1.1) / 125, (100 * 2.0 + 25 * 1.8) / 125])
    np.testing.assert_allclose(r.view.corner(0).xy, expect, atol=1e-12)
    np.testing.assert_allclose(np.diag(r.view.corner(0).cov), [1 / 125, 1 / 125], atol=1e-14)
    c = merge_classical(E, L, [(0, 0)], T, np.zeros((3, 3)))
    np.testing.assert_allclose(c.view.corner(0).xy, expect, atol=1e-12)


@pytest.mark.parametrize("iterations", [1, 10])
@pytest.mark.parametrize("width_as", ["angle", "distance"])
def test_dense_and_sparse_wls_agree(iterations, width_as):
    s = fig2_scene(np.random.default_rng(3))
    kw = dict(iterations=iterations, place_relations=True, width_as=width_as)
    d = merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T, solver="dense", **kw)
    sp = merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T, solver="sparse", **kw)
    np.testing.assert_allclose(d.view.corners_xy, sp.view.corners_xy, atol=1e-10)
    np.testing.assert_allclose(d.cov_place, sp.cov_place, atol=1e-12)
    assert d.iterations == sp.iterations
    assert (d.iterations == 1) == (iterations == 1)


def test_iterated_wls_converges_and_single_step_is_kept():
    s = fig2_scene(np.random.default_rng(4))
    one = merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T, iterations=1)
    it = merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T)
    assert one.iterations == 1 and 1 < it.iterations < 10
    again = merge_wls(it.view, LocalView(()), [], s.T_place_view, s.cov_T, relations=False)
    np.testing.assert_allclose(again.view.corners_xy, it.view.corners_xy, atol=1e-12)


def test_internal_relations_move_corners_that_the_view_did_not_see():
    # the paper's point: uncertainty is distributed onto every corner of the extended view
    s = fig2_scene(np.random.default_rng(5))
    unseen = [c.id for c in s.place.corners if c.id not in dict(s.pairs)]
    c = merge_classical(s.place, s.view, s.pairs, s.T_place_view, s.cov_T)
    w = merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T, place_relations=True)
    alone = merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T)
    for cid in unseen:
        # with only the local view's relations, independent unseen corners stay where they were
        np.testing.assert_allclose(alone.view.corner(cid).xy, s.place.corner(cid).xy, atol=1e-12)
        np.testing.assert_array_equal(c.view.corner(cid).xy, s.place.corner(cid).xy)
        assert np.linalg.norm(w.view.corner(cid).xy - s.place.corner(cid).xy) > 1e-4


def test_fig2_walls_stay_orthogonal_with_internal_relations():
    r = run_fig2(40, np.random.default_rng(11))
    cl, wls = r["classical"], r["wls"]
    assert wls["orthogonality_deg"]["mean"] < 0.25 * cl["orthogonality_deg"]["mean"]
    assert wls["angle_error_deg"]["mean"] < 0.25 * cl["angle_error_deg"]["mean"]
    assert wls["rmse_m"] < cl["rmse_m"]
    # the paper's literal form (one step, widths as law-of-cosines distances) also helps
    assert r["wls_paper_literal"]["orthogonality_deg"]["mean"] < cl["orthogonality_deg"]["mean"]


def test_fig2_reported_covariances_are_honest():
    r = run_fig2(60, np.random.default_rng(12))
    for m in ("classical", "wls", "factor_graph"):
        lo, hi = r[m]["nees_interval_95"]
        assert lo <= r[m]["anees"] <= hi, (m, r[m]["anees"], lo, hi)


def test_factor_graph_matches_iterated_wls_on_one_merge():
    s = fig2_scene(np.random.default_rng(6))
    w = merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T, place_relations=True)
    f = merge_factor_graph(s.place, s.view, s.pairs, s.T_place_view, s.cov_T, place_relations=True)
    # same information; they differ only in that the graph relinearises D too (tens of µm)
    np.testing.assert_allclose(f.view.corners_xy, w.view.corners_xy, atol=2e-4)
    np.testing.assert_allclose(f.view.corner_covs, w.view.corner_covs, rtol=2e-2, atol=1e-9)


def test_errors_measure_a_known_deviation():
    # a square whose corner 2 is pushed 0.1 m along x: its angle and two walls go off
    sq = {
        0: np.array([0.0, 0]),
        1: np.array([1.0, 0]),
        2: np.array([1.0, 1]),
        3: np.array([0.0, 1]),
    }
    from diktiometric.evaluation.merge_metrics import Truth

    truth = Truth(
        sq, ((0, 1), (1, 2), (2, 3), (3, 0)), ((3, 0, 1), (0, 1, 2), (1, 2, 3), (2, 3, 0))
    )
    est = {k: v.copy() for k, v in sq.items()}
    est[2] = est[2] + np.array([0.1, 0.0])
    view = LocalView(tuple(Corner(k, v, I2 * 0.01, CornerKind.CONCAVE) for k, v in est.items()))
    e = Errors()
    e.add_view(view, truth)
    assert e.position_m == pytest.approx([0, 0, 0.1, 0])
    assert e.nees == pytest.approx([0, 0, 1.0, 0])
    assert max(e.angle_deg) == pytest.approx(math.degrees(math.atan(0.1)), rel=1e-9)
    assert len(e.orthogonality_deg) == 4  # the four orthogonal pairs of walls


def test_fig2_config_rejects_bad_noise():
    with pytest.raises(ConfigError):
        Fig2Config(sigma_view_m=0.0)


def test_fig2_merges_return_all_methods_with_the_same_ids():
    s = fig2_scene(np.random.default_rng(1))
    out = fig2_merges(s)
    ids = {m: [c.id for c in v.corners] for m, (v, _) in out.items()}
    assert len(set(map(tuple, ids.values()))) == 1
    assert ids["wls"] == list(range(6))
    assert all(v.chains[0].closed for v, _ in out.values())


def test_relations_are_renamed_into_the_new_view():
    E = view_of(np.zeros(3), [0, 1], [[0, 0], [3, 0]], chains=[Chain((0, 1))])
    rel = InternalRelation("distance", (10, 12), 3.0, 1e-4)
    L = view_of(
        T0, [10, 11, 12], [[0, 0], [3, 0], [3, 2]], chains=[Chain((10, 11, 12))], relations=[rel]
    )
    r = merge_wls(E, L, [(0, 10), (1, 11)], T0, np.eye(3) * 1e-6)
    assert any(x.kind == "distance" and x.ids == (0, 2) for x in r.view.relations)


def test_merge_benchmark_reports_every_method_and_size():
    from diktiometric.benchmarks.merge import run, scene

    place, view, pairs, _, _ = scene(30, np.random.default_rng(0))
    assert len(place) == 30 and len(view) == 20 and len(pairs) == 20
    r = run(repeats=1, sizes=(24, 30))
    assert set(r["by_size"]) == {"24", "30"}
    for row in r["by_size"].values():
        for m in ("wls_dense", "wls_sparse", "factor_graph"):
            assert row[m]["median_ms"] > 0
    assert r["growth_24_to_30"]["corners"] == pytest.approx(1.25)


def test_a_precise_depth_jump_ending_is_a_point_that_measures_its_corner():
    E = view_of(np.zeros(3), [0, 1], [[0, 0], [2, 0]], chains=[Chain((0, 1))])
    end = Corner(
        6,
        transform_points(inverse(T0), np.array([2.0, 0.0]))[0],
        I2 * 1e-4,
        CornerKind.ENDING,
        ending_reason=EndingReason.DEPTH_JUMP,
    )
    real = view_of(T0, [5], [[0, 0]]).corners[0]
    L = LocalView((real, end), (Chain((5, 6)),))
    topo = build_topology(E, L, [(0, 5), (1, 6)], T0)
    assert topo.dropped_view_ids == () and topo.corners[1].view_id == 6  # it measures corner 1
    # an occluded ending is only the last point seen: it does not
    occl = Corner(6, end.xy, end.cov, CornerKind.ENDING, ending_reason=EndingReason.OCCLUDED)
    topo = build_topology(E, LocalView((real, occl), (Chain((5, 6)),)), [(0, 5), (1, 6)], T0)
    assert topo.dropped_view_ids == (6,)


def test_synthetic_view_of_a_pillar_sees_one_corner_and_two_silhouettes():
    from diktiometric.evaluation.merge_scenes import RouteConfig, synthetic_view, world_corners
    from sensors.world import Obstacle, World

    pillar = Obstacle("p", "wall", np.array([[2.0, 2], [3, 2], [3, 3], [2, 3]]), True)
    world = World("w", "", np.zeros(3), 0.2, (pillar,))
    view = synthetic_view(
        world,
        world_corners(world),
        np.array([0.0, 0.0, 0.0]),
        np.random.default_rng(0),
        RouteConfig(sigma_view_m=1e-6, sigma_view_per_m=0.0),
    )
    kinds = {c.id: c.kind for c in view.corners}
    assert kinds == {0: CornerKind.CONVEX, 1: CornerKind.ENDING, 3: CornerKind.ENDING}
    assert view.corner(0).width_rad == pytest.approx(1.5 * math.pi)
    np.testing.assert_allclose(view.corner(0).xy, [2.0, 2.0], atol=1e-4)
    assert shape(view.chains) == [((3, 0, 1), False)]


def test_compare_merge_command_writes_table_summary_and_figure(tmp_path):
    import json

    from diktiometric.cli import main

    rc = main(
        [
            "compare-merge",
            "--trials",
            "4",
            "--route-trials",
            "1",
            "--feature-trials",
            "1",
            "--worlds",
            "symmetric",
            "--seed",
            "3",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["verdicts"]) >= {
        "paper_claim_orthogonality",
        "fig2_nees_in_interval",
        "routes_nees_in_interval",
        "features_factor_graph_at_least_as_accurate",
    }
    assert summary["routes"]["worlds"]["symmetric"]["merges"] > 0
    table = (tmp_path / "table.md").read_text()
    assert ("**holds**" in table) != ("**refuted**" in table)
    assert (tmp_path / "fig2.png").stat().st_size > 10_000
    assert main(["compare-merge", "--trials", "0", "--out", str(tmp_path)]) == 1
