"""What the robot has and what it records: worlds, laser, sonar, odometry, robot, logs."""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
