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


class LogFormatError(DiktiometricError):
    """A log line that cannot be read; the message names the file and the line."""

    def __init__(self, path: str, line: int | None, message: str) -> None:
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line
        self.reason = message
