"""PP: A* on the occupancy grid — paths found, unreachable goals reported, inflation by the
robot's radius respected, unknown cells by option, optimal costs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diktiometric.planner import PlannerConfig, build_costmap, plan, reachable_mask
from diktiometric.sonmap.occupancy import GridSpec
from sensors.errors import ConfigError

RES = 0.05


def empty(rows: int = 60, cols: int = 80, p: float = 0.05) -> tuple[np.ndarray, GridSpec]:
    spec = GridSpec((0.0, 0.0), RES, (rows, cols))
    return np.full(spec.shape, p), spec


def wall_x(prob: np.ndarray, spec: GridSpec, x_m: float, gap: tuple[float, float] | None = None):
    """An occupied column at x, optionally with an open gap [y0, y1)."""
    xs, ys = spec.centres_xy()
    col = int(np.argmin(np.abs(xs - x_m)))
    prob[:, col] = 0.95
    if gap is not None:
        prob[(ys >= gap[0]) & (ys < gap[1]), col] = 0.05


def test_path_found_in_open_space_is_straight():
    prob, spec = empty()
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.1, near_cost=0.0))
    res = plan(cm, (0.5, 0.5), (3.5, 2.5))
    assert res.reachable and res.reason == "ok"
    assert np.allclose(res.path_xy[0], (0.525, 0.525)) and np.allclose(
        res.path_xy[-1], (3.525, 2.525)
    )
    # Octile length between the two cells: 40 diagonal + 20 straight steps.
    assert res.length_m == pytest.approx((40 * math.sqrt(2) + 20) * RES, rel=1e-9)
    steps = np.abs(np.diff(res.path_xy, axis=0))
    assert np.all(steps <= RES + 1e-9)  # 8-connected moves only


def test_goal_behind_a_wall_is_unreachable():
    prob, spec = empty()
    wall_x(prob, spec, 2.0)
    for allow in (False, True):
        cm = build_costmap(prob, spec, PlannerConfig(allow_unknown=allow))
        res = plan(cm, (0.5, 1.5), (3.5, 1.5))
        assert not res.reachable and res.reason == "goal unreachable"
        assert res.path_xy.shape == (0, 2) and res.expanded > 0


@pytest.mark.parametrize("gap_m,radius_m,passable", [(0.8, 0.25, True), (0.4, 0.25, False)])
def test_inflation_by_the_robot_radius(gap_m, radius_m, passable):
    prob, spec = empty()
    wall_x(prob, spec, 2.0, gap=(1.0, 1.0 + gap_m))
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=radius_m))
    res = plan(cm, (0.5, 1.5), (3.5, 1.5))
    assert res.reachable == passable
    if passable:
        occupied = np.argwhere(prob >= 0.65)
        centres = spec.centre_of(occupied[:, 0], occupied[:, 1])
        d = np.linalg.norm(res.path_xy[:, None, :] - centres[None, :, :], axis=2).min(axis=1)
        # Every path cell keeps the robot's disk clear of every occupied cell (its square).
        assert np.all(d - RES / 2 >= radius_m - 1e-9)


def test_near_obstacle_cost_keeps_the_path_off_walls():
    prob, spec = empty(rows=60, cols=120)
    xs, ys = spec.centres_xy()
    prob[ys < 0.5, :] = 0.95  # a long wall along the bottom
    start, goal = (0.3, 0.8), (5.7, 0.8)
    cheap = plan(build_costmap(prob, spec, PlannerConfig(near_cost=0.0)), start, goal)
    shy = plan(
        build_costmap(prob, spec, PlannerConfig(near_cost=5.0, near_distance_m=0.5)), start, goal
    )
    assert cheap.reachable and shy.reachable
    assert shy.length_m > cheap.length_m
    assert np.median(shy.path_xy[:, 1]) > np.median(cheap.path_xy[:, 1]) + 0.2


def test_unknown_cells_by_option():
    prob, spec = empty()
    xs, _ = spec.centres_xy()
    prob[:, (xs > 1.5) & (xs < 2.5)] = 0.5  # a band nobody has seen
    start, goal = (0.5, 1.5), (3.5, 1.5)
    no = plan(build_costmap(prob, spec, PlannerConfig(allow_unknown=False)), start, goal)
    yes = plan(build_costmap(prob, spec, PlannerConfig(allow_unknown=True)), start, goal)
    assert not no.reachable and no.reason == "goal unreachable"
    assert yes.reachable
    # The goal itself unknown: blocked unless unknown cells are allowed.
    res = plan(build_costmap(prob, spec, PlannerConfig()), start, (2.0, 1.5))
    assert res.reason == "goal blocked"


def test_reasons_for_bad_ends():
    prob, spec = empty()
    prob[10:14, 10:14] = 0.95
    cm = build_costmap(prob, spec)
    assert plan(cm, (0.6, 0.6), (3.0, 2.0)).reason == "start blocked"
    assert plan(cm, (3.0, 2.0), (0.6, 0.6)).reason == "goal blocked"
    assert plan(cm, (-1.0, 0.5), (3.0, 2.0)).reason == "outside the grid"
    res = plan(cm, (3.0, 2.0), (3.0, 2.0))
    assert res.reachable and res.length_m == 0.0
    with pytest.raises(ConfigError, match="goal"):
        plan(cm, (3.0, 2.0), (math.nan, 1.0))


def test_no_corner_cutting_between_blocked_cells():
    prob, spec = empty(rows=10, cols=10)
    prob[:, :] = 0.95
    prob[2, 2] = prob[3, 3] = 0.05  # two free cells touching only at a corner
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.0, near_cost=0.0))
    assert not plan(cm, spec.centre_of([2], [2])[0], spec.centre_of([3], [3])[0]).reachable
    prob[2, 3] = 0.05  # open one side: now the robot can go round
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.0, near_cost=0.0))
    assert plan(cm, spec.centre_of([2], [2])[0], spec.centre_of([3], [3])[0]).reachable


def test_costs_are_optimal_against_dijkstra():
    """A*'s cost matches scipy's Dijkstra on the same 8-connected graph (within the 0.01 %
    tie-breaking bound), on a seeded cluttered grid."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    rng = np.random.default_rng(7)
    prob, spec = empty(rows=30, cols=40)
    prob[rng.random(spec.shape) < 0.12] = 0.95
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.0, near_cost=2.0))
    rows, cols = spec.shape
    idx = np.arange(rows * cols).reshape(spec.shape)
    src, dst, w = [], [], []
    for dr, dc in [(0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)]:
        for r in range(rows):
            for c in range(cols):
                r2, c2 = r + dr, c + dc
                if not (0 <= r2 < rows and 0 <= c2 < cols):
                    continue
                if cm.blocked[r, c] or cm.blocked[r2, c2]:
                    continue
                if dr and dc and (cm.blocked[r, c2] or cm.blocked[r2, c]):
                    continue
                src.append(idx[r, c])
                dst.append(idx[r2, c2])
                w.append(RES * math.hypot(dr, dc) * cm.factor[r2, c2])
    graph = coo_matrix((w, (src, dst)), shape=(rows * cols, rows * cols)).tocsr()
    graph.sort_indices()
    # The costmap's own graph (built as CSR directly) is this one, edge for edge and in order.
    ours = cm.graph()
    assert np.array_equal(ours.indptr, graph.indptr)
    assert np.array_equal(ours.indices, graph.indices)
    assert np.array_equal(ours.data, graph.data)
    free = np.argwhere(~cm.blocked)
    start = free[0]
    dist = dijkstra(graph, indices=idx[tuple(start)])
    checked = 0
    for goal in free[rng.choice(len(free), 25, replace=False)]:
        res = plan(
            cm, spec.centre_of([start[0]], [start[1]])[0], spec.centre_of([goal[0]], [goal[1]])[0]
        )
        d = dist[idx[tuple(goal)]]
        assert res.reachable == bool(np.isfinite(d))
        if res.reachable:
            assert res.cost == pytest.approx(d, rel=2e-4)
            checked += 1
    assert checked >= 10


def test_reachable_mask_is_what_the_search_reaches():
    rng = np.random.default_rng(11)
    prob, spec = empty(rows=25, cols=25)
    prob[rng.random(spec.shape) < 0.3] = 0.95
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.0, near_cost=0.0))
    free = np.argwhere(~cm.blocked)
    start = spec.centre_of([free[0][0]], [free[0][1]])[0]
    mask = reachable_mask(cm, start)
    for r, c in free[:: max(1, len(free) // 40)]:
        assert plan(cm, start, spec.centre_of([r], [c])[0]).reachable == bool(mask[r, c])


def test_bad_planner_config():
    with pytest.raises(ConfigError):
        PlannerConfig(robot_radius_m=-0.1)
    with pytest.raises(ConfigError):
        PlannerConfig(free_thresh=0.7, occupied_thresh=0.6)
    prob, spec = empty()
    with pytest.raises(ConfigError):
        build_costmap(prob[:, :-1], spec)


def test_compiled_dijkstra_agrees_with_astar():
    rng = np.random.default_rng(5)
    prob, spec = empty(rows=40, cols=50)
    prob[rng.random(spec.shape) < 0.08] = 0.95
    wall_x(prob, spec, 1.5, gap=(0.5, 1.2))
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.1))
    free = np.argwhere(~cm.blocked)
    start = spec.centre_of([free[0][0]], [free[0][1]])[0]
    for r, c in free[rng.choice(len(free), 20, replace=False)]:
        goal = spec.centre_of([r], [c])[0]
        d, a = plan(cm, start, goal, method="dijkstra"), plan(cm, start, goal)
        assert a.reachable == d.reachable
        if a.reachable:
            assert a.cost == pytest.approx(d.cost, rel=2e-4)
            assert np.allclose(d.path_xy[0], a.path_xy[0]) and np.allclose(d.path_xy[-1], goal)
    with pytest.raises(ConfigError):
        plan(cm, start, start, method="bfs")


@pytest.mark.parametrize("seed", [3, 8])
def test_compiled_astar_python_astar_and_dijkstra_agree(seed):
    """The compiled A* (Dijkstra on heuristic-reduced costs, doubling bound) and the pure-Python
    A* return the optimal cost of the plain Dijkstra; the compiled one's path is a valid
    8-connected path without corner cutting whose summed cost is that cost."""
    rng = np.random.default_rng(seed)
    prob, spec = empty(rows=50, cols=60)
    prob[rng.random(spec.shape) < 0.08] = 0.95
    wall_x(prob, spec, 1.5, gap=(0.3, 0.9))
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.0, near_cost=2.0))
    free = np.argwhere(~cm.blocked)
    start = spec.centre_of([free[0][0]], [free[0][1]])[0]
    assert reachable_mask(cm, start).sum() > 0.5 * len(free)  # the scene is mostly connected
    checked = 0
    for r, c in free[rng.choice(len(free), 15, replace=False)]:
        goal = spec.centre_of([r], [c])[0]
        a = plan(cm, start, goal)
        p = plan(cm, start, goal, method="astar-python")
        d = plan(cm, start, goal, method="dijkstra")
        assert a.reachable == p.reachable == d.reachable
        if not a.reachable:
            assert a.reason == "goal unreachable"
            continue
        checked += 1
        assert a.cost == pytest.approx(d.cost, rel=1e-9)
        assert p.cost == pytest.approx(d.cost, rel=2e-4)
        rows, cols = spec.cell_of(a.path_xy)
        dr, dc = np.diff(rows), np.diff(cols)
        assert np.all(np.maximum(np.abs(dr), np.abs(dc)) == 1)
        assert not cm.blocked[rows, cols].any()
        diag = (dr != 0) & (dc != 0)
        assert not cm.blocked[rows[:-1][diag] + dr[diag], cols[:-1][diag]].any()
        assert not cm.blocked[rows[:-1][diag], cols[:-1][diag] + dc[diag]].any()
        steps = np.hypot(dr, dc) * RES
        assert np.sum(steps * cm.factor[rows[1:], cols[1:]]) == pytest.approx(a.cost, rel=1e-12)
    assert checked >= 8


def test_compiled_astar_closes_fewer_cells_than_dijkstra_in_open_space():
    """The heuristic steers the compiled A*: across an open grid it reaches a thin band around
    the straight line, not the whole grid (the tie-breaking Euclidean part at work)."""
    prob, spec = empty(rows=80, cols=80)
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.0, near_cost=0.0))
    a = plan(cm, (0.1, 0.1), (3.9, 3.9))
    d = plan(cm, (0.1, 0.1), (3.9, 3.9), method="dijkstra")
    assert a.cost == pytest.approx(d.cost, rel=1e-12)
    assert d.expanded == 80 * 80
    assert a.expanded < 0.1 * d.expanded


@pytest.mark.parametrize("margin", [2, 16])
def test_compiled_astar_on_windows_is_the_whole_grids_search(monkeypatch, margin):
    """The compiled A* searches a window round start and goal, widened when the search reaches
    its edge: the path, cost and cells reached are those of the search on the whole grid,
    detours beyond the first window included (a wall whose gap lies far off the line)."""
    import diktiometric.planner as planner

    rng = np.random.default_rng(11)
    prob, spec = empty(rows=90, cols=120)
    prob[rng.random(spec.shape) < 0.06] = 0.95
    wall_x(prob, spec, 3.0, gap=(3.8, 4.3))
    cm = build_costmap(prob, spec, PlannerConfig(robot_radius_m=0.05))
    free = np.argwhere(~cm.blocked)
    starts = free[rng.choice(len(free), 6, replace=False)]
    goals = free[rng.choice(len(free), 6, replace=False)]
    results = {}
    for m in (margin, 10**6):  # 10**6: one window, the whole grid
        monkeypatch.setattr(planner, "WINDOW_MARGIN_CELLS", m)
        results[m] = [
            plan(cm, spec.centre_of([s[0]], [s[1]])[0], spec.centre_of([g[0]], [g[1]])[0])
            for s in starts
            for g in goals
        ]
    reachable = 0
    for a, w in zip(results[margin], results[10**6], strict=True):
        assert (a.reachable, a.reason, a.expanded) == (w.reachable, w.reason, w.expanded)
        assert np.array_equal(a.path_xy, w.path_xy) and a.cost == w.cost
        reachable += a.reachable
    assert reachable >= 20


def test_inflation_by_dilation_is_the_transforms():
    """An unpriced costmap inflates the occupied cells by a dilation with the offsets the
    distance transform puts within the robot's radius, and builds the transform behind
    ``factor`` only when it is read (a priced one of the same grid is the same costmap): on
    random grids (three resolutions, radii between and
    on cell distances — one whose bound a squared cell distance's two splits round either
    side of, where the transform decides — none occupied) ``blocked`` and ``factor`` are
    those built anew from the transform, bit for bit."""
    from diktiometric.planner import _inflation_bound
    from diktiometric.sonmap.nearest import edt_values

    rng = np.random.default_rng(11)
    split = edt_values(0.05, 100)[1][85] - 0.025  # 85 = 2^2 + 9^2 = 6^2 + 7^2
    assert _inflation_bound(0.05, split) is None
    radii = (0.0, 0.1, 0.225, 0.25, 0.3, split)
    for trial in range(18):
        res = (0.05, 0.1, 0.03)[trial % 3]
        spec = GridSpec((0.0, 0.0), res, tuple(int(n) for n in rng.integers(20, 90, 2)))
        p = np.where(rng.random(spec.shape) < (0.0 if trial == 4 else 0.03), 0.9, 0.1)
        p[rng.random(spec.shape) < 0.2] = 0.5
        config = PlannerConfig(robot_radius_m=radii[trial % 6], allow_unknown=trial % 2 == 1)
        fresh = build_costmap(p, spec, config, reuse=False)
        reused = build_costmap(p, spec, config, priced=False)
        assert np.array_equal(reused.blocked, fresh.blocked)
        assert "factor_grid" not in reused._search_lists
        assert build_costmap(p, spec, config) is reused
        assert np.array_equal(reused.factor, fresh.factor)
        assert not reused.blocked.flags.writeable and not reused.factor.flags.writeable


def test_inflation_redone_round_changed_cells_is_the_transforms(monkeypatch):
    """An unpriced costmap of a grid that differs from the last one's in a few places (a
    patch, scattered cells, at the grid's edges too) inflates it from the last one's
    inflation, redone round the changed cells: ``blocked`` is the one built anew from the
    transform, bit for bit."""
    import diktiometric.planner as planner

    updated = []
    since = planner._inflated_since

    def recorded(*args):
        updated.append(since(*args))
        return updated[-1]

    monkeypatch.setattr(planner, "_inflated_since", recorded)
    rng = np.random.default_rng(12)
    spec = GridSpec((0.0, 0.0), 0.05, (70, 110))
    config = PlannerConfig(robot_radius_m=0.25)
    p = np.where(rng.random(spec.shape) < 0.02, 0.9, 0.1)
    for step in range(30):
        p = p.copy()
        if step % 3 == 0:
            r, c = rng.integers(0, spec.shape[0] - 6), rng.integers(0, spec.shape[1] - 6)
            p[r : r + 6, c : c + 6] = rng.choice([0.1, 0.9])
        elif step % 3 == 1:
            p[rng.integers(0, spec.shape[0], 3), rng.integers(0, spec.shape[1], 3)] = 0.9
        else:
            p[-1, rng.integers(0, spec.shape[1])] = 0.9
            p[rng.integers(0, spec.shape[0]), 0] = 0.9
        reused = build_costmap(p, spec, config, priced=False)
        fresh = build_costmap(p, spec, config, reuse=False)
        assert np.array_equal(reused.blocked, fresh.blocked)
    assert sum(u is not None for u in updated) >= 20  # redone round the changes, mostly
