"""Readers and writers of robot logs: the project's run log, CARMEN, TUM trajectories."""
