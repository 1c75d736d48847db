"""GUIEX: visualisation sinks (rerun live, web, .rrd) and the static figures."""
