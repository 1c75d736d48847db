"""The one rerun blueprint of GUIEX: views named for what they show.

- **world**: the true world (simulation; materials by colour), the robot (true and
  odometric), their paths, the laser hits and the laser map, the sonar cones and echoes, the
  local view's corners;
- **local view**: the current scan's points, chain edges, corners by kind, ending corners
  labelled with why they end, 2-sigma ellipses twenty times larger (robot frame);
- **occupancy**: the sonar grid, as two tabs — **grid** (occupied black, free white) and
  **entropy** (0..1 bit) — with the robot on top;
- **map**: the diktiometric map alone — place frames, extended views, corners, arcs by kind,
  loop closures, the current place highlighted; **map graph**: the same network as a graph;
- **negotiation**: the proposals with their consensus, vetoes with reasons, counter-proposals,
  the chosen target and its planned path, over the obstacles and the grid;
- **stats**: counts per cycle over time; **log**: the text log; **messages**: the agents'
  messages.

Timelines: ``cycle`` (the observation's index; the time panel opens on it) and ``sim_time``
(its stamp). What never changes (the world, the bodies, colours and sizes, the y-up frames,
the annotation classes) is logged static by ``viz.rerun.sink``.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from sensors.errors import ConfigError

TIMELINES = ("cycle", "sim_time")
VIEW_NAMES = (
    "world",
    "local view",
    "grid",
    "entropy",
    "map",
    "map graph",
    "negotiation",
    "stats",
    "log",
    "messages",
)


def _views(occupancy: bool) -> dict[str, object]:
    """Every view of the layout by name (``occupancy=False`` leaves out the grid views)."""
    views: dict[str, object] = {
        "world": rrb.Spatial2DView(
            name="world",
            origin="/",
            contents=["+ /world/**", "+ /robot/**"],
        ),
        "local view": rrb.Spatial2DView(
            name="local view", origin="/", contents=["+ /local_view/**"]
        ),
    }
    if occupancy:
        views["grid"] = rrb.Spatial2DView(
            name="grid", origin="/", contents=["+ /grid/occupancy/**", "+ /robot/**"]
        )
        views["entropy"] = rrb.Spatial2DView(
            name="entropy", origin="/", contents=["+ /grid/entropy/**", "+ /robot/**"]
        )
    views["map"] = rrb.Spatial2DView(
        name="map",
        origin="/",
        # the map alone (its current place is highlighted): without a map, an empty view
        contents=["+ /map/**", "- /map/graph/**"],
    )
    views["map graph"] = rrb.GraphView(name="map graph", origin="/map/graph")
    views["negotiation"] = rrb.Spatial2DView(
        name="negotiation",
        origin="/",
        contents=[
            "+ /negotiation/**",
            "+ /world/obstacles/**",
            "+ /robot/**",
            "- /robot/paths/**",
            "+ /grid/occupancy/**",
        ],
    )
    views["stats"] = rrb.TimeSeriesView(name="stats", origin="/stats")
    views["log"] = rrb.TextLogView(name="log", origin="/log")
    views["messages"] = rrb.TextLogView(name="messages", origin="/negotiation/messages")
    return views


def build_blueprint(
    occupancy: bool = True, only: str | None = None, play_state: str | None = None
) -> rrb.Blueprint:
    """The default layout of every recording (``occupancy=False`` leaves out the grid views):
    the world on the left; on the right the local view, a row of tabs (grid, entropy, map,
    map graph, negotiation) and a row of tabs (stats, log, messages).

    ``only``: a layout of that one view (by name, ``VIEW_NAMES``), for a screenshot of it;
    ``play_state``: the time panel's (``"paused"``: the viewer does not play the recording
    from its start, it stays where the URL's ``#when=cycle@K`` puts the cursor)."""
    views = _views(occupancy)
    panels = (
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINES[0], play_state=play_state),
    )
    if only is not None:
        if only not in views:
            raise ConfigError(f"blueprint: no view {only!r}; the views are {', '.join(views)}")
        return rrb.Blueprint(views[only], *panels, collapse_panels=False)
    tabs = [views[n] for n in ("grid", "entropy", "map", "map graph", "negotiation") if n in views]
    side = rrb.Vertical(
        views["local view"],
        rrb.Tabs(*tabs, name="maps"),
        rrb.Tabs(views["stats"], views["log"], views["messages"]),
    )
    return rrb.Blueprint(
        rrb.Horizontal(views["world"], side, column_shares=[3, 2]),
        *panels,
        collapse_panels=False,
    )
