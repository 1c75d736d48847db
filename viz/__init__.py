"""GUIEX: visualisation — live rerun views and static figures.

- ``viz.rerun``: the rerun sink (viewer, web viewer, .rrd, memory) and its entity tree
  (``sink``, ``columns``, ``places``, ``open``);
- ``viz.blueprint``: the one blueprint (world, local view, grid/entropy, map, map graph,
  negotiation, stats, log, messages);
- ``viz.drawables``: what is drawn of a local view, a place, a sonar ring (plain numpy,
  shared by the rerun views and the figures);
- ``viz.figures``: static PNG figures (matplotlib); ``viz.style``: their shared look;
- ``viz.snapshot``: read a saved .rrd back and draw it at one cycle.

Library code never imports this package; it is handed a ``diktiometric.sink.Sink``.
"""
