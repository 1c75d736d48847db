"""The project's exception hierarchy.

It lives in ``sensors`` (the bottom of the import order) so every package can raise and catch
the same types; ``diktiometric`` re-exports them. The CLI is the only place that turns them into
one line and an exit code.
"""

from __future__ import annotations


class DiktiometricError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(DiktiometricError):
    """A bad option or configuration value."""


class WorldError(DiktiometricError):
    """A world file that cannot be loaded; the message names the file and the field."""


class DataError(DiktiometricError, ValueError):
    """Data handed to a library function that it cannot take (arrays whose lengths differ,
    corner ids out of order, a negative distance); the message names the value. It is also a
    ``ValueError``, so code that catches that keeps working."""


class MapFormatError(DiktiometricError):
    """A map.yaml or map image that cannot be read; the message names the file and field."""


class LogFormatError(DiktiometricError):
    """A log line that cannot be read; the message names the file and the line."""

    def __init__(self, path: str, line: int | None, message: str) -> None:
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line
        self.reason = message
