"""The one rerun blueprint of GUIEX: views named for what they show, as issue 7 asks.

- **world**: the true world (simulation; materials by colour), the robot (true and
  odometric), their paths, the laser hits, the sonar cones and echoes, the local view's corners;
- **local view**: the current scan's points, chain edges, corners by kind, ending corners
  labelled with why they end, 2-sigma ellipses (robot frame);
- **occupancy**: the sonar grid, as two tabs — **grid** (occupied black, free white) and
  **entropy** (0..1 bit) — with the robot on top;
- **stats**: counts per cycle over time (laser points, sonar echoes, corners); **log**: the
  text log.

Timelines: ``cycle`` (the observation's index; the time panel opens on it) and ``sim_time``
(its stamp). What never changes (the world, the bodies, colours and sizes, the y-up frames,
the annotation classes) is logged static by ``viz.rerun.sink``.
"""

from __future__ import annotations

import rerun.blueprint as rrb

TIMELINES = ("cycle", "sim_time")


def build_blueprint(occupancy: bool = True) -> rrb.Blueprint:
    """The default layout of every recording (``occupancy=False`` leaves out the grid views)."""
    world = rrb.Spatial2DView(
        name="world", origin="/", contents=["+ /world/**", "+ /robot/**", "+ /map/**"]
    )
    local = rrb.Spatial2DView(name="local view", origin="/", contents=["+ /local_view/**"])
    side: list = [local]
    if occupancy:
        side.append(
            rrb.Tabs(
                rrb.Spatial2DView(
                    name="grid", origin="/", contents=["+ /grid/occupancy/**", "+ /robot/**"]
                ),
                rrb.Spatial2DView(
                    name="entropy", origin="/", contents=["+ /grid/entropy/**", "+ /robot/**"]
                ),
                name="occupancy",
            )
        )
    side.append(
        rrb.Tabs(
            rrb.TimeSeriesView(name="stats", origin="/stats"),
            rrb.TextLogView(name="log", origin="/log"),
        )
    )
    return rrb.Blueprint(
        rrb.Horizontal(world, rrb.Vertical(*side), column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINES[0]),
        collapse_panels=False,
    )
