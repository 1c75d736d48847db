"""The cycle step (diktiometric/cycle.py), the map of places and the place policy, on seeded
simulated runs; and that no runner writes the cycle's loop again."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from diktiometric.cycle import Cycle, CycleConfig, StepRecord, summary_of
from diktiometric.lasmap.views import Corner, CornerKind, LocalView
from diktiometric.map.places import ARC_CORNERS, ARC_ODOMETRY
from diktiometric.map.policy import (
    FULL_EXTENT,
    FULL_VIEWS,
    UNCERTAIN,
    PlacePolicy,
    close_reason,
    opens_place,
)
from diktiometric.runners.simulate import observations_of
from diktiometric.sink import NullSink
from sensors.errors import ConfigError
from sensors.geometry import between, compose
from sensors.world import resolve_world

ROOT = Path(__file__).resolve().parents[1]


SEED = 2  # office, seed 2: two views refused that open new places


@pytest.fixture(scope="module")
def office_obs():
    return observations_of(resolve_world("office"), seed=SEED)


@pytest.fixture(scope="module")
def office_run(office_obs):
    cycle = Cycle()
    return cycle, [cycle.step(o) for o in office_obs]


def _first_view(observations):
    from diktiometric.lasmap.features import extract_local_view

    return extract_local_view(observations[0].scan)


def _plain(record: StepRecord) -> dict:
    """A record without its timings, arrays as lists: what the same seed must reproduce."""
    d = dataclasses.asdict(record)
    d.pop("times")
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


def test_a_seeded_office_run_makes_places_and_merges_views(office_run):
    cycle, records = office_run
    s = summary_of(records)
    assert s["views"] == len(records)
    placed = s["merges"] + s["places"]  # the others had too few real corners for a place
    assert s["places"] == len(cycle.map.places) and 0.7 * s["views"] < placed <= s["views"]
    assert s["places"] >= placed / 10  # the default policy: at most 10 views a place
    assert s["merges"] > 0.6 * s["views"]
    assert all(p.n_views <= 10 for p in cycle.map.places)
    assert sum(p.n_views for p in cycle.map.places) == s["merges"] + s["places"]
    # consecutive places, each joined to the one before by one arc
    assert [(a.source_id, a.target_id) for a in cycle.map.arcs] == [
        (k, k + 1) for k in range(s["places"] - 1)
    ]
    first = records[0]
    assert first.new_place and first.place_id == 0 and first.matched is None
    assert np.array_equal(first.T_place_view, np.zeros(3))


def test_records_carry_every_stage_time(office_run):
    _, records = office_run
    for r in records:
        t = r.times
        assert t.model_ms > 0 and t.sink_ms >= 0 and t.grid_ms == 0.0  # no grid given
        assert (t.match_ms > 0) == (r.matched is not None)
        assert (t.merge_ms > 0) == (r.merged or r.new_place)


def test_a_refused_view_opens_a_new_place_with_an_odometric_arc(office_run, office_obs):
    cycle, records = office_run
    refused = [k for k, r in enumerate(records) if r.matched is False and r.new_place]
    assert refused, "the seeded office run has refusals"
    for k in refused:
        r, before = records[k], records[k - 1]
        assert r.reason.startswith("refused") and r.closed_place_id == before.place_id
        arc = next(a for a in cycle.map.arcs if a.target_id == r.place_id)
        assert arc.kind == ARC_ODOMETRY == r.arc_kind and arc.source_id == before.place_id
        # the displacement is where odometry puts the robot in the place it left
        moved = between(office_obs[k - 1].odom_pose, office_obs[k].odom_pose)
        assert np.allclose(arc.T_source_target, compose(before.T_place_robot, moved))
        assert np.all(np.linalg.eigvalsh(arc.cov) > 0)
        assert np.trace(arc.cov) > np.trace(before.cov_place_view)  # odometry adds uncertainty


def test_a_full_place_that_located_the_view_is_joined_by_the_matchers_displacement(office_run):
    cycle, records = office_run
    full = [r for r in records if r.new_place and r.reason == FULL_VIEWS]
    assert full
    for r in full:
        arc = next(a for a in cycle.map.arcs if a.target_id == r.place_id)
        assert arc.kind == ARC_CORNERS and r.matched
        assert cycle.map.place(arc.source_id).n_views == 10


def test_same_seed_same_records(office_obs):
    again = observations_of(resolve_world("office"), seed=SEED)[:60]
    a, b = Cycle(), Cycle()
    assert [_plain(a.step(o)) for o in office_obs[:60]] == [_plain(b.step(o)) for o in again]
    assert len(a.map.places) > 1


@pytest.mark.parametrize("method", ["wls", "factor_graph", "classical"])
def test_every_merge_method_grows_places(method, office_obs):
    cycle = Cycle(CycleConfig(merge=method))
    records = [cycle.step(o) for o in office_obs[:25]]
    assert sum(r.merged for r in records) >= 15
    located = [r for r in records if r.merged]
    assert all(np.all(np.isfinite(r.T_place_view)) for r in located)
    assert all(np.all(np.linalg.eigvalsh(r.cov_place_view) > -1e-12) for r in located)
    # the first place's extended view holds at least the real corners of its first view
    first_real = len(cycle.map.place(0).view.real_corners())
    assert first_real >= sum(c.is_real for c in _first_view(office_obs).corners)


def test_the_sink_gets_the_map_and_the_grid_every_n_cycles(office_obs):
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid

    class Recorder(NullSink):
        def __init__(self):
            self.maps, self.grids, self.views = [], 0, 0

        def map(self, places, arcs, current_place_id):
            self.maps.append((list(places), list(arcs), current_place_id))

        def occupancy(self, prob_grid, entropy_grid, origin_xy, resolution_m):
            self.grids += 1

        def local_view(self, view):
            self.views += 1

    world = resolve_world("office")
    sink = Recorder()
    grid = OccupancyGrid(GridSpec.for_world(world))
    cycle = Cycle(CycleConfig(grid_every=5), sink=sink, grid=grid, radius_m=world.robot_radius_m)
    records = [cycle.step(o) for o in office_obs[:30]]
    cycle.finish()
    assert sink.views == 30 and sink.grids == 6 + 1  # cycles 0, 5, ..., 25 and the end
    assert all(r.times.grid_ms > 0 for r in records)
    places, arcs, current = sink.maps[-1]
    assert [p.place_id for p in places] == list(range(len(cycle.map.places)))
    assert current == cycle.map.current_id and len(arcs) == len(places) - 1
    # the first place's frame is where the robot truly was at its first view
    assert np.allclose(places[0].T_world_place, office_obs[0].true_pose)
    assert places[0].n_views == cycle.map.place(0).n_views


def test_sense_only_cycle_makes_no_view_and_no_place(office_obs):
    cycle = Cycle(CycleConfig(lasmap=False))
    records = [cycle.step(o) for o in office_obs[:5]]
    assert summary_of(records) == {"views": 0, "places": 0, "merges": 0, "matched": 0, "refused": 0}
    assert all(r.place_id is None and r.T_place_robot is None for r in records)


def test_bad_cycle_config_is_an_error():
    with pytest.raises(ConfigError, match="merge"):
        CycleConfig(merge="kalman")
    with pytest.raises(ConfigError, match="grid_every"):
        CycleConfig(grid_every=0)
    with pytest.raises(ConfigError, match="max_views"):
        PlacePolicy(max_views=0)
    with pytest.raises(ConfigError, match="max_extent_m"):
        PlacePolicy(max_extent_m=-1.0)


def test_place_policy_closes_on_refusal_views_extent_and_uncertainty():
    p = PlacePolicy(max_views=3, max_extent_m=2.0, max_D_sigma_m=0.1)
    T, cov = np.array([1.0, 0.0, 0.0]), np.diag([0.01**2, 0.01**2, 1e-4])
    assert close_reason(p, 2, True, "", T, cov) is None
    assert close_reason(p, 2, False, "no corners") == "refused: no corners"
    assert close_reason(p, 3, True, "", T, cov) == FULL_VIEWS
    assert close_reason(p, 2, True, "", np.array([1.5, 1.5, 0.0]), cov) == FULL_EXTENT
    assert close_reason(p, 2, True, "", T, np.diag([0.01, 0.2**2, 1e-4])) == UNCERTAIN
    # the defaults bound only the number of views
    assert close_reason(PlacePolicy(), 9, True, "", np.array([50.0, 0, 0]), np.eye(3)) is None


def test_a_view_opens_a_place_with_enough_corners():
    def corner(i, kind):
        return Corner(i, np.array([float(i), 1.0]), np.eye(2) * 1e-4, kind, 1.5, 1e-4)

    view = LocalView((corner(0, CornerKind.CONCAVE), corner(1, CornerKind.ENDING)))
    assert not opens_place(PlacePolicy(min_corners=2), view)
    assert opens_place(PlacePolicy(min_corners=2, count_endings=True), view)
    assert opens_place(PlacePolicy(min_corners=1), view)


def test_a_tight_extent_bound_closes_places_sooner(office_run, office_obs):
    loose = summary_of(office_run[1][:40])
    tight = Cycle(CycleConfig(policy=PlacePolicy(max_extent_m=1.0)))
    records = [tight.step(o) for o in office_obs[:40]]
    assert summary_of(records)["places"] > loose["places"]
    merged = [r for r in records if r.merged]
    assert merged and all(np.hypot(*r.T_place_view[:2]) <= 1.0 for r in merged)
    assert any(r.reason == FULL_EXTENT for r in records)


# --- no runner steps the cycle on its own --------------------------------------------------

# Calls that belong to one stage of the cycle; a loop calling two of them writes the cycle again.
STAGE_CALLS = {
    "extract_local_view": "model",
    "synthetic_view": "model",
    "log_local_view": "model",
    "match_views": "match",
    "locate_and_merge": "match",
    "update_sonar": "grid",
    "update_grid": "grid",
    "feed_grid": "grid",
    "merge_wls": "merge",
    "merge_classical": "merge",
    "log_observation": "sense",
    "send_grid": "grid",
}


def _called(node: ast.AST) -> set[str]:
    names = set()
    for sub in ast.walk(node):
        if isinstance(sub, ast.Call):
            f = sub.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name in STAGE_CALLS:
                names.add(STAGE_CALLS[name])
    return names


def loops_over_two_stages(source: str, name: str) -> list[str]:
    """The loops of a module that call the functions of two stages of the cycle."""
    out = []
    for node in ast.walk(ast.parse(source, name)):
        if isinstance(node, (ast.For, ast.While, ast.ListComp, ast.GeneratorExp)):
            stages = _called(node)
            if len(stages) >= 2:
                out.append(f"{name}:{node.lineno} {sorted(stages)}")
    return out


def test_the_loop_check_finds_a_loop_that_writes_the_cycle_again():
    source = (
        "def run(obs, sink, grid):\n"
        "    for o in obs:\n"
        "        log_observation(sink, o)\n"
        "        view = extract_local_view(o.scan)\n"
        "        grid.update_sonar(o.true_pose, o.sonar)\n"
    )
    assert loops_over_two_stages(source, "m.py") == ["m.py:2 ['grid', 'model', 'sense']"]


def test_no_module_outside_the_cycle_loops_over_two_of_its_stages():
    """A loop in the library or the commands that calls the functions of two stages of the
    cycle (sense, model, match, merge, grid) is a second copy of the step: only cycle.py may."""
    offenders = []
    for path in sorted((ROOT / "diktiometric").rglob("*.py")):
        if path == ROOT / "diktiometric" / "cycle.py":
            continue
        offenders += loops_over_two_stages(path.read_text(), str(path.relative_to(ROOT)))
    assert not offenders, offenders


def test_replaying_a_simulated_run_log_rebuilds_the_same_places(tmp_path):
    """simulate and replay step through the same cycle: the run log read back gives the same
    records, bit for bit (the log keeps every float)."""
    from diktiometric.runners.replay import replay
    from diktiometric.runners.simulate import simulate_run
    from sensors.logs import open_log

    world = resolve_world("fig3")
    run = simulate_run(world, tmp_path, seed=3, route_xy=world.route_xy[:4], figure=False)
    replayed = replay(open_log(tmp_path / "run.jsonl"), NullSink())
    assert replayed.count == run.steps == len(run.records)
    assert [_plain(r) for r in replayed.records] == [_plain(r) for r in run.records]
    assert summary_of(list(run.records))["places"] > 1
