"""Keyframes: which scans of a log become local views, so a long log is not matched scan by scan.

A scan becomes a keyframe when, since the previous keyframe, the odometry says the robot has
moved at least ``min_distance_m``, or turned at least ``min_turn_rad``, or ``max_interval_s``
has passed (so a robot standing still still refreshes its view now and then). The first scan
is always a keyframe. Observations without a laser scan are never keyframes.

Each keyframe carries ``T_prev_key``, the odometric increment from the previous keyframe: the
composition of the increments of the scans skipped in between (for absolute odometry poses,
``between(odom_prev, odom_key)``). :func:`poses_of_all_scans` puts the skipped scans back on an
estimated keyframe trajectory by the same odometry, so every scan of the log gets a pose.

The defaults (0.05 m, 2°, 5 s) were chosen on ``intel-raw.clf`` (docs/registration.md): that
log is already thinned to one scan every ~0.28 m, and its raw odometry is too poor (~2 cm and
~1° of error per scan step, against the registered trajectory) to bridge skipped scans at the
accuracy sought, so every scan that moves is registered (2614 of 2726); scans of a standing
robot are skipped. A denser log (a scan every few
centimetres) keeps about one scan in ``min_distance_m / step``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from sensors.errors import ConfigError
from sensors.geometry import between, compose
from sensors.types import Observation


@dataclass(frozen=True)
class KeyframeConfig:
    """Thresholds since the previous keyframe (metres, radians, seconds); any one suffices."""

    min_distance_m: float = 0.05
    min_turn_rad: float = float(np.deg2rad(2.0))
    max_interval_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("min_distance_m", "min_turn_rad", "max_interval_s"):
            v = getattr(self, name)
            if not (v >= 0 and np.isfinite(v)):
                raise ConfigError(f"KeyframeConfig.{name} must be finite and >= 0, got {v}")


@dataclass(frozen=True)
class Keyframe:
    """One scan kept as a local view.

    ``index`` is the observation's index in the log (file order), ``T_odom_robot`` its odometry,
    ``T_prev_key`` the odometric increment from the previous keyframe (zeros for the first),
    ``skipped`` the indices of the observations between the two that were not kept.
    """

    index: int
    stamp_s: float
    T_odom_robot: np.ndarray
    T_prev_key: np.ndarray
    skipped: tuple[int, ...] = ()


class KeyframeSelector:
    """Decides online, one observation at a time, which scans are keyframes.

    Its state is ``last`` (the last keyframe's observation, None before the first) and
    ``skipped`` (the indices skipped since); :meth:`restore` puts a saved state back."""

    def __init__(self, config: KeyframeConfig = KeyframeConfig()) -> None:
        self.config = config
        self._last: Observation | None = None
        self._skipped: list[int] = []

    @property
    def last(self) -> Observation | None:
        return self._last

    @property
    def skipped(self) -> tuple[int, ...]:
        return tuple(self._skipped)

    def restore(self, last: Observation | None, skipped: Iterable[int]) -> None:
        """Continue from a saved state (``last`` needs only its index, stamp and odometry)."""
        self._last = last
        self._skipped = [int(i) for i in skipped]

    def offer(self, obs: Observation) -> Keyframe | None:
        """The keyframe ``obs`` makes, or None if it is skipped."""
        if obs.scan is None:
            if self._last is not None:
                self._skipped.append(obs.index)
            return None
        if self._last is None:
            self._last = obs
            return Keyframe(obs.index, obs.stamp_s, np.array(obs.odom_pose), np.zeros(3))
        c = self.config
        d = between(self._last.odom_pose, obs.odom_pose)
        if (
            np.hypot(d[0], d[1]) < c.min_distance_m
            and abs(d[2]) < c.min_turn_rad
            and obs.stamp_s - self._last.stamp_s < c.max_interval_s
        ):
            self._skipped.append(obs.index)
            return None
        key = Keyframe(obs.index, obs.stamp_s, np.array(obs.odom_pose), d, tuple(self._skipped))
        self._last, self._skipped = obs, []
        return key


def select_keyframes(
    observations: Iterable[Observation], config: KeyframeConfig = KeyframeConfig()
) -> list[Keyframe]:
    """The keyframes of a whole log, in order."""
    selector = KeyframeSelector(config)
    return [k for k in map(selector.offer, observations) if k is not None]


def poses_of_all_scans(
    observations: Sequence[Observation],
    keyframes: Sequence[Keyframe],
    T_world_key: np.ndarray,
) -> np.ndarray:
    """``T_world_robot`` (N, 3) of every observation: each keyframe's estimated pose
    ``T_world_key`` (K, 3), and each other observation placed by odometry from the last keyframe
    before it (from the first keyframe for observations before it)."""
    T_world_key = np.asarray(T_world_key, float).reshape(-1, 3)
    if len(T_world_key) != len(keyframes) or not keyframes:
        raise ConfigError(
            f"need one pose per keyframe: {len(T_world_key)} poses, {len(keyframes)} keyframes"
        )
    out = np.empty((len(observations), 3))
    key_of = np.searchsorted([k.index for k in keyframes], np.arange(len(observations)), "right")
    for i, obs in enumerate(observations):
        j = max(int(key_of[i]) - 1, 0)
        k = keyframes[j]
        if k.index == i:
            out[i] = T_world_key[j]
        else:
            out[i] = compose(T_world_key[j], between(k.T_odom_robot, obs.odom_pose))
    return out


__all__ = [
    "Keyframe",
    "KeyframeConfig",
    "KeyframeSelector",
    "poses_of_all_scans",
    "select_keyframes",
]
