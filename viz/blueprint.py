"""The one rerun blueprint of GUIEX: views named for what they show.

- **world**: the true world (simulation; materials by colour), the robot (true and
  odometric), their paths, the laser hits, the sonar cones and echoes, the local view's corners;
- **local view**: the current scan's points, chain edges, corners by kind, ending corners
  labelled with why they end, 2-sigma ellipses (robot frame);
- **occupancy** / **entropy**: the sonar grid and its entropy, with the robot on top;
- **cycle**: counts per cycle over time (laser points, sonar echoes, corners);
- **log**: the text log.
"""

from __future__ import annotations

import rerun.blueprint as rrb


def build_blueprint(occupancy: bool = True) -> rrb.Blueprint:
    """The default layout of every recording (``occupancy=False`` leaves out the grid tabs)."""
    world = rrb.Spatial2DView(
        name="world", origin="/", contents=["+ /world/**", "+ /robot/**", "+ /map/**"]
    )
    local = rrb.Spatial2DView(name="local view", origin="/", contents=["+ /local_view/**"])
    side: list = [local]
    if occupancy:
        side.append(
            rrb.Tabs(
                rrb.Spatial2DView(
                    name="occupancy",
                    origin="/",
                    contents=["+ /grid/occupancy/**", "+ /robot/**"],
                ),
                rrb.Spatial2DView(
                    name="entropy", origin="/", contents=["+ /grid/entropy/**", "+ /robot/**"]
                ),
            )
        )
    side.append(
        rrb.Tabs(
            rrb.TimeSeriesView(name="cycle", origin="/stats"),
            rrb.TextLogView(name="log", origin="/log"),
        )
    )
    return rrb.Blueprint(
        rrb.Horizontal(world, rrb.Vertical(*side), column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
