"""Synthetic odometry for logs that carry none: the increments of the log's reference poses plus
seeded noise.

The SLAM-corrected Radish logs (``*-corrected.log.gz``) hold corrected poses in their odometry
fields, so mapping on them would start from the answer. :func:`synthetic_odometry` replaces each
observation's ``odom_pose`` by the integration, in file order, of the true increments between
consecutive ``true_pose``\\ s, each with zero-mean Gaussian noise drawn from a seeded generator:
on the increment's ``x`` and ``y`` (robot frame) σ_t = ``xy_per_m`` · |t| + ``xy_per_rad`` · |θ|,
on its ``θ`` σ_θ = ``theta_per_m`` · |t| + ``theta_per_rad`` · |θ|, for an increment of
translation |t| (m) and turn |θ| (rad). The same sigmas and seed give the same odometry, bit
for bit. (The rot1–trans–rot2 model of :mod:`sensors.odometry` is not used here: the corrected
logs hold small backward jitters while turning on the spot, which that model reads as turns of
~180° and gives noise of tens of degrees.)

``SIGMAS`` (the command-line form, :func:`parse_sigmas`) is four comma-separated numbers::

    xy_per_m, xy_per_rad, theta_per_m, theta_per_rad

e.g. ``0.05,0.01,0.01,0.05``: 5 cm per metre driven and 1 cm per radian turned on x and y,
0.01 rad per metre driven and 5 % of each turn on θ.

Every output made from such a log must say so: the returned :class:`SyntheticOdometry` carries
a one-line ``note`` and a ``provenance`` dict for ``summary.json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from sensors.errors import ConfigError
from sensors.geometry import between, compose, wrap_angle
from sensors.types import Observation


@dataclass(frozen=True)
class SyntheticOdometry:
    """Observations with synthetic odometry, and what says so."""

    observations: list[Observation]
    sigmas: tuple[float, float, float, float]
    seed: int

    @property
    def note(self) -> str:
        s = ",".join(f"{v:g}" for v in self.sigmas)
        return (
            f"synthetic odometry: increments of the reference poses plus seeded noise "
            f"(sigmas {s}, seed {self.seed}), not the robot's own"
        )

    @property
    def provenance(self) -> dict:
        return {
            "synthetic_odometry": True,
            "sigmas": list(self.sigmas),
            "seed": self.seed,
            "note": self.note,
        }


def parse_sigmas(text: str) -> tuple[float, float, float, float]:
    """The four sigmas of ``--synthetic-odometry`` (see the module docstring)."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ConfigError(
            f"--synthetic-odometry {text!r}: need four numbers "
            "xy_per_m,xy_per_rad,theta_per_m,theta_per_rad"
        ) from None
    if len(values) != 4:
        raise ConfigError(
            f"--synthetic-odometry {text!r}: need four numbers, got {len(values)} "
            "(xy_per_m,xy_per_rad,theta_per_m,theta_per_rad)"
        )
    if not all(np.isfinite(v) and v >= 0 for v in values):
        raise ConfigError(f"--synthetic-odometry {text!r}: sigmas must be finite and >= 0")
    return values  # type: ignore[return-value]


def synthetic_odometry(
    observations: Sequence[Observation], sigmas: Sequence[float], seed: int
) -> SyntheticOdometry:
    """Replace the odometry of ``observations`` (which must all carry ``true_pose``) by the
    reference increments plus noise; the first observation's odometry is its reference pose."""
    s = tuple(float(v) for v in sigmas)
    if len(s) != 4 or not all(np.isfinite(v) and v >= 0 for v in s):
        raise ConfigError(f"synthetic odometry needs four finite sigmas >= 0, got {sigmas!r}")
    missing = [o.index for o in observations if o.true_pose is None]
    if missing:
        raise ConfigError(
            f"synthetic odometry needs a reference pose on every observation; observation "
            f"{missing[0]} has none ({len(missing)} in all)"
        )
    rng = np.random.default_rng(seed)
    out: list[Observation] = []
    pose = np.array(observations[0].true_pose, float) if observations else np.zeros(3)
    for i, obs in enumerate(observations):
        if i:
            d = between(observations[i - 1].true_pose, obs.true_pose)
            t, th = float(np.hypot(d[0], d[1])), abs(float(d[2]))
            sigma_t = s[0] * t + s[1] * th
            sigma_th = s[2] * t + s[3] * th
            noise = rng.normal(0.0, 1.0, 3) * [sigma_t, sigma_t, sigma_th]
            step = d + noise
            step[2] = wrap_angle(step[2])
            pose = compose(pose, step)
        out.append(replace(obs, odom_pose=pose.copy()))
    return SyntheticOdometry(out, s, int(seed))


__all__ = ["SyntheticOdometry", "parse_sigmas", "synthetic_odometry"]
