"""Laser scan and sonar ring simulation on ``fig3`` along its route."""

from __future__ import annotations

import numpy as np

from diktiometric.benchmarks import time_ms

GOAL_MS = 0.5


def run(repeats: int = 300) -> dict:
    from sensors.laser import Laser
    from sensors.sonar import Sonar
    from sensors.world import resolve_world

    world = resolve_world("fig3")
    laser, sonar = Laser(world), Sonar(world)
    rng = np.random.default_rng(0)
    poses = np.column_stack([world.route_xy, np.linspace(-np.pi, np.pi, len(world.route_xy))])
    k = iter(range(10**9))

    def one_scan():
        laser.scan(poses[next(k) % len(poses)], rng)

    def one_ring():
        sonar.ring(poses[next(k) % len(poses)], rng)

    return {
        "world": "fig3",
        "laser_360_beams": {**time_ms(one_scan, repeats), "goal_ms": GOAL_MS},
        "sonar_ring_24": {**time_ms(one_ring, repeats), "goal_ms": GOAL_MS},
    }
