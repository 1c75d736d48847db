"""The true world in the grid and how the grid agrees with it (for evaluation): the truth
raster, strict and tolerant agreement, and the cells of one obstacle (glass) and what the grid
holds there."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from diktiometric.sonmap.gridspec import GridSpec
from sensors.errors import ConfigError
from sensors.geometry import points_in_polygon
from sensors.world import World

if TYPE_CHECKING:
    from diktiometric.sonmap.occupancy import OccupancyGrid


def rasterise_world(world: World, spec: GridSpec) -> np.ndarray:
    """True occupancy (bool, grid shape): every cell an obstacle boundary of any material passes
    through, plus the interior of every closed obstacle that does not enclose the robot's start
    (a pillar is solid) and the exterior of every one that does (the outer wall encloses the
    free space; beyond it is not space the robot can be in)."""
    truth = rasterise_segments(spec, world.seg_a, world.seg_b)
    xs, ys = spec.centres_xy()
    gx, gy = np.meshgrid(xs, ys)
    start = np.asarray(world.start_pose[:2], dtype=float)
    for ob in world.obstacles:
        if not ob.closed:
            continue
        inside = points_in_polygon(gx, gy, ob.vertices_xy)
        if points_in_polygon(np.array([start[0]]), np.array([start[1]]), ob.vertices_xy)[0]:
            truth |= ~inside  # beyond the enclosing wall is no space the robot can be in
        else:
            truth |= inside
    return truth


def rasterise_segments(spec: GridSpec, seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """Bool mask of the cells the given segments pass through."""
    mask = np.zeros(spec.shape, dtype=bool)
    res = spec.resolution_m
    for a, b in zip(np.asarray(seg_a), np.asarray(seg_b), strict=True):
        n = max(int(math.ceil(np.linalg.norm(b - a) / (res / 4))), 1)
        pts = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        rows, cols = spec.cell_of(pts)
        ok = spec.inside(rows, cols)
        mask[rows[ok], cols[ok]] = True
    return mask


@dataclass(frozen=True)
class Agreement:
    """How the grid's observed cells agree with the truth.

    ``observed`` cells have |log-odds| > ``threshold_logodds``. A cell's verdict is occupied
    when p > 0.5. ``strict`` counts exact agreement cell by cell. ``tolerant`` forgives one
    cell at boundaries: an occupied verdict agrees when a true obstacle lies in its 3 x 3
    neighbourhood, a free verdict agrees when a truly free cell lies in it. With no observed
    cell both are None (JSON null): there is nothing to agree.
    """

    n_observed: int
    strict: float | None  # None when no cell is observed
    tolerant: float | None
    threshold_logodds: float
    n_observed_occupied: int
    n_observed_free: int


def agreement(grid: OccupancyGrid, truth: np.ndarray, threshold_logodds: float = 0.5) -> Agreement:
    from scipy import ndimage

    obs = grid.observed(threshold_logodds)
    occ = grid.logodds > 0
    n = int(obs.sum())
    if n == 0:
        return Agreement(0, None, None, threshold_logodds, 0, 0)  # nothing observed: no figure
    strict = float(((occ == truth) & obs).sum() / n)
    near_obstacle = ndimage.binary_dilation(truth, np.ones((3, 3), bool))
    near_free = ndimage.binary_dilation(~truth, np.ones((3, 3), bool))
    ok = np.where(occ, near_obstacle, near_free)
    tolerant = float((ok & obs).sum() / n)
    return Agreement(
        n, strict, tolerant, threshold_logodds, int((obs & occ).sum()), int((obs & ~occ).sum())
    )


def material_cells(world: World, spec: GridSpec, obstacle_name: str) -> np.ndarray:
    """Bool mask of the cells the named obstacle's outline passes through."""
    names = [ob.name for ob in world.obstacles]
    if obstacle_name not in names:
        raise ConfigError(f"occupancy: world {world.name!r} has no obstacle {obstacle_name!r}")
    m = world.seg_obstacle == names.index(obstacle_name)
    return rasterise_segments(spec, world.seg_a[m], world.seg_b[m])


def obstacle_cell_stats(
    grid: OccupancyGrid,
    world: World,
    material: str = "glass",
    occupied_p: float = 0.8,
    threshold_logodds: float = 0.5,
) -> dict[str, dict]:
    """Per obstacle of a material: how many of its outline's cells are occupied (p >=
    ``occupied_p``) among all of them and among the observed ones, and their probabilities;
    a figure over no cell (none observed, or an outline outside the grid) is None."""
    p = grid.probability()
    observed = grid.observed(threshold_logodds)
    out = {}
    for ob in world.obstacles:
        if ob.material != material:
            continue
        cells = material_cells(world, grid.spec, ob.name)
        pc = p[cells]
        seen = observed[cells]
        out[ob.name] = {
            "cells": int(cells.sum()),
            "observed": int(seen.sum()),
            "occupied_fraction": float(np.mean(pc >= occupied_p)) if pc.size else None,
            "occupied_fraction_of_observed": (
                float(np.mean(pc[seen] >= occupied_p)) if seen.any() else None
            ),
            "p_min": float(pc.min()) if pc.size else None,
            "p_median": float(np.median(pc)) if pc.size else None,
            "p_median_observed": float(np.median(pc[seen])) if seen.any() else None,
        }
    return out
