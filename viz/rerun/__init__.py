"""GUIEX's rerun side: the sink that streams the live views (viewer, web, ``.rrd``)."""
