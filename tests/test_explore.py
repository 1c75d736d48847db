"""Autonomous exploration: a short seeded run, bad input, and fig3's glass (paper Fig. 3)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from diktiometric.cli import main
from diktiometric.evaluation.coverage import (
    coverage_reachable,
    coverage_truth,
    distance_to,
    wall_coverage,
)
from diktiometric.lasmap.strategy import ChainMap, closed_polygons
from diktiometric.lasmap.views import Chain, Corner, CornerKind, EndingReason, LocalView
from diktiometric.runners.explore import ExploreConfig, explore_run
from diktiometric.sonmap.occupancy import GridSpec
from sensors.errors import WorldError
from sensors.logs.runlog import read_run_log
from sensors.world import resolve_world, world_from_dict

ROOM = {
    "name": "room",
    "description": "a 4 x 3 m room with a box",
    "robot": {"start": [0.8, 0.8, 0.0], "radius": 0.2},
    "obstacles": [
        {"name": "outer", "material": "wall", "polygon": [[0, 0], [4, 0], [4, 3], [0, 3]]},
        {
            "name": "box",
            "material": "wall",
            "polygon": [[2.2, 1.2], [2.8, 1.2], [2.8, 1.8], [2.2, 1.8]],
        },
    ],
}

SUMMARY_KEYS = {
    "coverage_reachable",
    "wall_coverage",
    "closed_polygons",
    "distance_m",
    "distance_to_90",
    "cycles",
    "collisions",
    "proposals",
    "vetoes",
    "counter_proposals",
    "chosen_unreachable",
    "places",
    "loop_closures",
    "wall_time_s",
    "exit_reason",
}


@pytest.fixture(scope="module")
def room_runs(tmp_path_factory):
    world = world_from_dict(ROOM)
    out = tmp_path_factory.mktemp("explore")
    runs = [
        explore_run(world, out / name, ExploreConfig(seed=3, max_cycles=25)) for name in ("a", "b")
    ]
    return world, out, runs


def test_short_explore_on_a_room(room_runs):
    world, out, (a, _) = room_runs
    s = json.loads((out / "a" / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["collisions"] == 0 and s["chosen_unreachable"] == 0
    assert s["exit_reason"] in ("done", "max_cycles")
    assert s["coverage_reachable"] > 0.8  # a small room: known after a few moves
    assert s["proposals"] > 0 and s["cycles"] >= 2
    # the curve rises with the distance and ends at the summary's value
    assert np.all(np.diff(a.distance_curve_m) >= 0)
    assert a.coverage_curve[-1] == pytest.approx(a.coverage_reachable)
    # the run log reads back: one observation per cycle
    log = read_run_log(out / "a" / "run.jsonl")
    assert len(log) == s["cycles"] and log.complete
    assert log.header.extra["explore"] == "negotiated"
    # every message and blackboard write is in the run log, the scheduler's order kept
    assert [r["seq"] for r in log.events] == sorted(r["seq"] for r in log.events)
    assert {"activity", "target", "grid"} <= {
        r["key"] for r in log.events if r["kind"] == "blackboard"
    }
    kinds = {r.get("msg") for r in log.events if r["kind"] == "message"}
    assert {
        "call_for_proposals",
        "proposals",
        "call_for_reviews",
        "reviews",
        "refusal",
        "plan_request",
        "plan",
        "drive",
        "drive_result",
    } <= kinds
    for name in ("map.yaml", "map.pgm", "map.json", "config.json"):
        assert (out / "a" / name).exists()
    # The map of places is the network's saved map: it loads, with the places the run made.
    from diktiometric.map.persistence import load_map

    loaded = load_map(out / "a" / "map.json")
    assert len(loaded.places) == s["places"] and loaded.places


def test_same_seed_same_run(room_runs):
    _, out, (a, b) = room_runs
    assert (out / "a" / "run.jsonl").read_bytes().split(b"\n", 1)[1] == (
        out / "b" / "run.jsonl"
    ).read_bytes().split(b"\n", 1)[1]
    sa, sb = a.summary(), b.summary()
    for k in (
        "wall_time_s",
        "median_cycle_ms",
        "median_round_ms",
        "median_cycle_cpu_ms",
        "median_round_cpu_ms",
    ):
        sa.pop(k), sb.pop(k)
    assert sa == sb


def test_fig3_lasmap_right_hand_side_vetoed_never_chosen(tmp_path):
    # (80 cycles: the robot looks round the near rooms first, nearer targets winning ties)
    r = explore_run(resolve_world("fig3"), tmp_path, ExploreConfig(seed=1, max_cycles=80))
    side = r.right_side
    assert side["proposed"] > 0  # LASMAP sees the right-hand side through the glass
    # None is chosen: SONMAP vetoes most (it cannot vouch for them), and PP does not plan
    # through the cells near the glass the sonar cleared only at grazing incidence.
    assert side["vetoed"] > 0 and side["chosen"] == 0 and side["chosen_any_proposer"] == 0
    assert r.collisions == 0
    # No chosen target the robot did not reach: PP does not plan through the cells near glass
    # the sonar's cones cleared only at grazing incidence (diktiometric.sonmap.glass).
    assert r.stats.chosen_unreachable == 0
    assert r.summary()["chosen_outside_reach"] == 0
    assert bool(np.all(r.true_xy[:, 0] < 10.0))  # the robot stays left of the glass


def test_start_inside_an_obstacle(tmp_path, capsys):
    doc = {**ROOM, "robot": {"start": [2.3, 1.5, 0.0], "radius": 0.2}}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    try:
        world = world_from_dict(doc)
    except WorldError as exc:  # the world loader may refuse it itself
        assert "start" in str(exc)
        assert main(["explore", "--world", str(path), "--out", str(tmp_path / "o")]) == 1
        return
    r = explore_run(world, tmp_path / "lib")
    assert r.exit_reason == "start_blocked" and r.cycles == 0
    assert (
        main(["explore", "--world", str(path), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    )
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["exit_reason"] == "start_blocked" and "overlaps an obstacle" in s["exit_detail"]
    assert "Traceback" not in capsys.readouterr().err


def test_no_free_space(tmp_path):
    doc = {
        "name": "cell",
        "description": "a box barely bigger than the robot",
        "robot": {"start": [0.3, 0.3, 0.0], "radius": 0.25},
        "obstacles": [
            {
                "name": "outer",
                "material": "wall",
                "polygon": [[0, 0], [0.6, 0], [0.6, 0.6], [0, 0.6]],
            }
        ],
    }
    r = explore_run(world_from_dict(doc), tmp_path)
    assert r.exit_reason == "no_free_space" and r.cycles == 0
    assert json.loads((tmp_path / "summary.json").read_text())["exit_reason"] == "no_free_space"


def test_no_corners_at_all(tmp_path):
    doc = {
        "name": "far",
        "description": "one wall out of every sensor's range",
        "robot": {"start": [0.0, 0.0, 0.0], "radius": 0.25},
        "obstacles": [{"name": "far", "material": "wall", "polyline": [[20, -1], [20, 1]]}],
    }
    r = explore_run(world_from_dict(doc), tmp_path, ExploreConfig(max_cycles=4))
    assert r.exit_reason == "no_corners" and "no corner" in r.exit_detail
    assert r.corners_seen == 0


def test_budget_leaves_a_readable_log(tmp_path):
    r = explore_run(world_from_dict(ROOM), tmp_path, ExploreConfig(max_cycles=3))
    assert r.exit_reason == "max_cycles" and r.cycles == 3
    log = read_run_log(tmp_path / "run.jsonl")
    assert len(log) == 3 and log.complete and log.events


# --- the figures ---------------------------------------------------------------------------------


def test_coverage_figures_on_known_answers():
    world = world_from_dict(ROOM)
    spec = GridSpec.around((0, 0, 4, 3), 0.05)
    truth = coverage_truth(world, spec, 0.2, 8.0)
    # every wall of a convex room with one box is visible; their length is known
    assert truth.wall_length_m == pytest.approx(14.0 + 2.4, abs=0.05)
    logodds = np.zeros(spec.shape)
    assert coverage_reachable(logodds, truth) == 0.0
    logodds[:, : spec.shape[1] // 2] = -1.0
    assert 0.3 < coverage_reachable(logodds, truth) < 0.7
    outer = np.array([[[0, 0], [4, 0]], [[4, 0], [4, 3]], [[4, 3], [0, 3]], [[0, 3], [0, 0]]])
    assert wall_coverage(outer, truth) == pytest.approx(14.0 / 16.4, abs=0.01)
    assert wall_coverage(outer + 0.1, truth) < 0.2  # 10 cm off is not represented
    assert distance_to(np.array([0, 1, 2, 3.0]), np.array([0.1, 0.5, 0.92, 0.95]), 0.9) == 2.0
    assert distance_to(np.array([0, 1.0]), np.array([0.1, 0.5]), 0.9) is None


def _view(corners, chains):
    return LocalView(tuple(corners), tuple(chains))


def test_chain_map_closes_an_ending_seen_from_another_view():
    # view 0 sees a wall from (0, 0) to (2, 0), ending at x = 2 (occluded); view 1 sees the
    # same wall go on to x = 4: the ending is closed. A corner-to-corner square closes a
    # polygon.
    cov = np.eye(2) * 1e-4
    end = Corner(
        1, np.array([2.0, 0.0]), cov, CornerKind.ENDING, ending_reason=EndingReason.OCCLUDED
    )
    start = Corner(
        0, np.array([0.0, 0.0]), cov, CornerKind.ENDING, ending_reason=EndingReason.NO_ECHO
    )
    v0 = _view([start, end], [Chain((0, 1))])
    chains = ChainMap()
    chains.add_view(v0, np.array([0.0, 1.0, 0.0]))  # taken from y = 1 (above the wall)
    assert len(chains.pending()) == 2
    e = next(x for x in chains.pending() if x.reason == "occluded")
    assert np.allclose(e.direction, [1, 0]) and np.allclose(e.normal, [0, 1])
    a = Corner(0, np.array([1.0, 0.0]), cov, CornerKind.ENDING, ending_reason=EndingReason.NO_ECHO)
    b = Corner(1, np.array([4.0, 0.0]), cov, CornerKind.ENDING, ending_reason=EndingReason.NO_ECHO)
    chains.add_view(_view([a, b], [Chain((0, 1))]), np.array([0.0, 1.0, 0.0]))
    assert all(x.reason != "occluded" for x in chains.open)
    # a square seen corner by corner from two views closes one polygon
    sq = [np.array(p, dtype=float) for p in ([0, 0], [1, 0], [1, 1], [0, 1])]
    cs = [Corner(i, sq[i], cov, CornerKind.CONVEX) for i in range(4)]
    square = ChainMap()
    square.add_view(_view(cs[:3], [Chain((0, 1, 2))]), np.zeros(3))
    assert closed_polygons(square) == 0
    square.add_view(_view([cs[2], cs[3], cs[0]], [Chain((2, 3, 0))]), np.zeros(3))
    assert closed_polygons(square) == 1
