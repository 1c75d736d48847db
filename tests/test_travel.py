"""The representation agents' travel: nearness by path length through what each knows free,
and SONMAP's review beside the unknown."""

from __future__ import annotations

import numpy as np
import pytest

from diktiometric.agents.knowledge import Knowledge
from diktiometric.agents.negotiation import NegotiationConfig, Proposal
from diktiometric.agents.representation import LasmapAgent, LasmapAgentConfig, SonmapAgent
from diktiometric.lasmap.strategy import nearness
from diktiometric.planner import PlannerConfig
from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
from diktiometric.sonmap.strategy import SonmapConfig, SonmapReviewer

PLANNER = PlannerConfig(robot_radius_m=0.3, free_thresh=0.46)
SPEC = GridSpec((0.0, 0.0), 0.05, (80, 160))  # 8 m x 4 m
XS, YS = SPEC.centres_xy()
# A wall along x = 4 from the floor up to y = 3: the way from x < 4 to x > 4 is round its top.
WALL = (np.abs(XS[None, :] - 4.0) < 0.1) & (YS[:, None] < 3.0)
ROBOT = np.array([3.0, 1.0])


def _knowledge(members: frozenset[str]) -> Knowledge:
    grid = OccupancyGrid(SPEC)
    grid.logodds[:] = -3.0
    grid.logodds[WALL] = 3.0
    k = Knowledge.create(SPEC, grid, PLANNER, members)
    k.laser.logodds[:] = -3.0
    k.laser.logodds[WALL] = 3.0
    k.robot_xy, k.T_world_robot = ROBOT.copy(), np.array([*ROBOT, 0.0])
    return k


def test_lasmap_reviews_a_target_behind_a_wall_by_the_way_round_it():
    """Two targets 2 m from the robot, one on its side of the wall, one behind it: by the
    straight line LASMAP finds them equally near; by path length through the laser's free
    cells the one behind the wall is as far as the way round the wall's end (about 6 m),
    the other as near as before."""
    here, behind = (3.0, 3.0), (5.0, 1.0)
    consensus = {}
    for mode in ("straight", "path"):
        agent = LasmapAgent(
            _knowledge(frozenset({"LASMAP"})), NegotiationConfig(), LasmapAgentConfig(nearness=mode)
        )
        consensus[mode] = [
            agent.review(Proposal(i, "SONMAP", xy, 1.0)).consensus
            for i, xy in enumerate((here, behind))
        ]
    assert consensus["straight"][0] == pytest.approx(consensus["straight"][1])
    assert consensus["path"][0] == pytest.approx(consensus["straight"][0], rel=0.1)
    # No ending in sight: the consensus is 0.2 times the nearness, 1 / (1 + d / 8 m).
    assert consensus["straight"][1] == pytest.approx(0.2 * nearness(2.0))
    way_round_m = 8.0 * (0.2 / consensus["path"][1] - 1.0)
    assert 5.0 < way_round_m < 8.0


def test_lasmap_nearness_is_checked():
    from sensors.errors import ConfigError

    with pytest.raises(ConfigError, match="nearness"):
        LasmapAgentConfig(nearness="manhattan")


def test_sonmap_discounts_a_target_behind_a_wall_by_the_way_round_it():
    """SONMAP's travel discount by path length through its grid's free cells: a target behind
    the wall is worth less than one as far in a straight line on the robot's side; by the
    straight line both are worth the same."""
    here, behind = (3.0, 3.0), (5.0, 1.0)
    worth = {}
    for travel in ("straight", "path"):
        agent = SonmapAgent(
            _knowledge(frozenset({"SONMAP"})),
            NegotiationConfig(),
            SonmapConfig(travel_scale_m=5.0, travel=travel),
        )
        worth[travel] = [agent._travel_discount(np.array(xy)) for xy in (here, behind)]
    assert worth["straight"][0] == pytest.approx(worth["straight"][1])
    assert worth["path"][0] == pytest.approx(1.0 / (1.0 + 2.0 / 5.0), rel=0.1)
    d_behind = 5.0 * (1.0 / worth["path"][1] - 1.0)
    assert 5.0 < d_behind < 8.0


def test_sonmap_review_beside_the_unknown_counts_what_it_knows():
    """A target on free cells beside cells nobody has sensed (where an entropy target lies):
    the review counting every cell under the robot's disk scores it 0.5 (the unknown's p);
    counting the observed cells only, as free as the open floor; an occupied cell under the
    disk is a veto either way."""
    grid = OccupancyGrid(SPEC)
    grid.logodds[:, XS < 6.0] = -3.0  # unknown from x = 6 on
    T = np.array([1.0, 2.0, 0.0])
    target, open_floor = np.array([5.9, 2.0]), np.array([3.0, 2.0])
    all_cells = SonmapReviewer(grid, T, PLANNER)
    known = SonmapReviewer(grid, T, PLANNER, clear_of_known=True)
    assert all_cells.review(target).consensus == pytest.approx(0.5)
    assert known.review(target).consensus == pytest.approx(known.review(open_floor).consensus)
    assert known.review(open_floor).consensus == pytest.approx(
        all_cells.review(open_floor).consensus
    )
    grid.logodds[WALL] = 3.0
    assert not SonmapReviewer(grid, T, PLANNER, clear_of_known=True).review((4.1, 1.0)).accept


def test_lasmap_planner_nearness_reads_the_way_pp_will_drive():
    """The laser has seen the way round the wall's end free, the sonar has not: through the
    laser's free cells the target behind the wall is about 6 m away, on PP's costmap (free
    only where both saw free) there is no way, and its nearness is 0."""
    k = _knowledge(frozenset({"LASMAP", "SONMAP"}))
    k.grid.logodds[(YS[:, None] > 2.9) & (np.abs(XS[None, :] - 4.0) < 0.6)] = 0.0  # unknown
    behind = Proposal(0, "SONMAP", (5.0, 1.0), 1.0)
    by = {
        mode: LasmapAgent(k, NegotiationConfig(), LasmapAgentConfig(nearness=mode)).review(behind)
        for mode in ("path", "planner")
    }
    assert 5.0 < 8.0 * (0.2 / by["path"].consensus - 1.0) < 8.0
    assert by["planner"].consensus == 0.0 and by["planner"].veto is None
