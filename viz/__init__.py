"""GUIEX: visualisation — live rerun views and static figures.

- ``viz.rerun.sink``: the rerun sink (viewer, web viewer, .rrd, memory) and its entity tree;
- ``viz.blueprint``: the one blueprint (world, local view, occupancy/entropy, cycle, log);
- ``viz.drawables``: what a local view is drawn as (plain numpy, shared);
- ``viz.figures``: static PNG figures (matplotlib); ``viz.style``: their shared look;
- ``viz.snapshot``: read a saved .rrd back and draw it at one cycle.

Library code never imports this package; it is handed a ``diktiometric.sink.Sink``.
"""
