"""The diktiometric map: places (local and extended views, each in its own frame), the place
policy that decides when a view merges and when a new place starts, and the arcs between
places."""
