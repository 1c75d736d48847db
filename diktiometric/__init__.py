"""diktiometric: autonomous map learning for a multi-sensor mobile robot, after EXPLORER."""

import logging

from sensors.errors import ConfigError, DiktiometricError, LogFormatError, WorldError

__version__ = "0.1.0"
__all__ = ["ConfigError", "DiktiometricError", "LogFormatError", "WorldError", "__version__"]

logging.getLogger(__name__).addHandler(logging.NullHandler())
