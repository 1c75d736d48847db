"""Synthetic odometry for logs that carry none: the increments of the log's reference poses plus
seeded noise.

The SLAM-corrected Radish logs (``*-corrected.log.gz``) hold corrected poses in their odometry
fields, so mapping on them would start from the answer. :func:`synthetic_odometry` replaces each
observation's ``odom_pose`` by the integration, in file order, of the true increments between
consecutive ``true_pose``\\ s, each measured through the four-parameter motion model of
:mod:`sensors.odometry` (rot1, trans, rot2 with Gaussian noise) from a seeded generator. The
same sigmas and seed give the same odometry, bit for bit.

``SIGMAS`` (the command-line form, :func:`parse_sigmas`) is four comma-separated numbers, the
square roots of the model's alphas::

    σ_rot_per_rad, σ_rot_per_m, σ_trans_per_m, σ_trans_per_rad

e.g. ``0.05,0.01,0.05,0.01``: 5 % of each turn and 0.01 rad per metre driven on the turns, 5 %
of each translation and 0.01 m per radian turned on the translation.

Every output made from such a log must say so: the returned :class:`SyntheticOdometry` carries
a one-line ``note`` and a ``provenance`` dict for ``summary.json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from sensors.errors import ConfigError
from sensors.geometry import between
from sensors.odometry import Odometry, OdometryConfig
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
            "σ_rot_per_rad,σ_rot_per_m,σ_trans_per_m,σ_trans_per_rad"
        ) from None
    if len(values) != 4:
        raise ConfigError(
            f"--synthetic-odometry {text!r}: need four numbers, got {len(values)} "
            "(σ_rot_per_rad,σ_rot_per_m,σ_trans_per_m,σ_trans_per_rad)"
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
    model = OdometryConfig(alpha1=s[0] ** 2, alpha2=s[1] ** 2, alpha3=s[2] ** 2, alpha4=s[3] ** 2)
    rng = np.random.default_rng(seed)
    out: list[Observation] = []
    odometry: Odometry | None = None
    previous = None
    for obs in observations:
        if odometry is None:
            odometry = Odometry(model, np.array(obs.true_pose))
            pose = odometry.pose.copy()
        else:
            pose = odometry.update(between(previous, obs.true_pose), rng).copy()
        previous = obs.true_pose
        out.append(replace(obs, odom_pose=pose))
    return SyntheticOdometry(out, s, int(seed))


__all__ = ["SyntheticOdometry", "parse_sigmas", "synthetic_odometry"]
