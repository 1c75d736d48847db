"""GUIEX's rerun side: the sink that streams the live views (viewer, web, ``.rrd``).

- ``viz.rerun.sink``: ``RerunSink`` (the ``diktiometric.sink.Sink`` protocol, batching per
  cycle, the worker thread) and the entity-path tree;
- ``viz.rerun.columns``: batching rows of cycles into columns through rerun's own builders;
- ``viz.rerun.places``: the map of places and the negotiation as columns;
- ``viz.rerun.open``: a new recording, and opening a viewer, a web server or an ``.rrd``
  (``open_rerun_sink``; also importable from ``viz.rerun.sink``).
"""
