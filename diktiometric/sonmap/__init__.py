"""SONMAP, the paper's second representation agent (section 3): the sonar occupancy grid.

``occupancy`` holds the Elfes grid with its sonar model and map I/O; ``strategy`` the
exploration strategy (maxima of the cell entropy) and the review of targets.
"""
