"""The diktiometric map: places (local and extended views, each in its own frame), the place
policy that decides when a view merges and when a new place starts, the arcs between places,
and the network of places that optimises their frames (``mapping``, ``network``,
``loop_closure``, ``persistence``, ``exports``; docs/mapping.md)."""
