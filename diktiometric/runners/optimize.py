"""The offline runner: a logged run (run log or CARMEN log) through the map builder, optimised,
evaluated and exported into a results folder.

Library first: ``optimize_log`` returns an ``OptimizeResult``; the CLI only parses and prints.
The folder holds ``config.json``, ``summary.json`` (keys in ``docs/mapping.md``), ``map.json``
(the whole map, ``diktiometric.map.persistence``), ``network.g2o``, ``trajectory.tum``,
``odometry.tum``, ``corners.ply``, ``polylines.ply`` and, for a log without sonar (a real
robot's), a laser occupancy grid ``map.yaml`` + ``map.pgm``. The whole-map figure is drawn by
the command from the result (the runner never imports viz).

After the network's offline solve the keyframes are refined (``diktiometric.map.refine``,
``OptimizeConfig.refine``): the trajectory, its errors, ``trajectory.tum`` and the grid are the
refined ones; ``map.json`` and ``network.g2o`` hold the network of places as it was solved,
and ``errors.network`` its trajectory's errors.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diktiometric.evaluation.trajectory import trajectory_errors
from diktiometric.map import exports
from diktiometric.map.laser_grid import laser_grid
from diktiometric.map.mapping import Mapper, MappingConfig
from diktiometric.map.persistence import load_map, save_map
from diktiometric.map.refine import RefineConfig, refine_mapped
from diktiometric.results import write_json
from diktiometric.runners.progress import progress_bar
from diktiometric.sink import Sink, log_observation
from diktiometric.sonmap.occupancy import write_map_server
from sensors.logs import open_log, read_tum
from sensors.logs.synthetic import synthetic_odometry

log = logging.getLogger(__name__)

MAP_NAME = "map.json"
FIGURE_NAME = "map.png"


@dataclass(frozen=True)
class OptimizeConfig:
    """What the runner does besides mapping.

    ``mapping``: the map builder's options (None: the defaults, or, continuing a saved map,
    the options it was built with; given with a saved map, they must be those).

    ``synthetic_sigmas``: replace the log's odometry by the increments of its reference poses
    through the motion model with these four sigmas, seeded (``sensors.logs.synthetic``; for
    corrected logs, which carry no raw odometry). ``lenient``: skip bad log
    lines (counted by reason) instead of stopping at the first. ``grid``: a laser occupancy
    grid (None: when the log has no sonar, i.e. a real robot's log).
    """

    mapping: MappingConfig | None = None
    synthetic_sigmas: tuple[float, float, float, float] | None = None
    seed: int = 0
    lenient: bool = False
    grid: bool | None = None
    grid_resolution_m: float = 0.05
    # After the network's solve, every keyframe registered again at the optimised estimate and
    # the keyframe graph solved (diktiometric.map.refine); the trajectory is the refined one.
    refine: RefineConfig = RefineConfig()


@dataclass(frozen=True)
class OptimizeResult:
    out_dir: Path
    summary: dict
    mapper: Mapper = field(repr=False)
    stamps_s: np.ndarray = field(repr=False)
    poses_world: np.ndarray = field(repr=False)


_LOCATION = re.compile(r"^.*?:\d+: ")


def bad_lines_by_reason(problems: list[str]) -> dict[str, int]:
    """Counts of a lenient read's problems by reason (the words before the first colon, the
    file and line dropped)."""
    counts: dict[str, int] = {}
    for p in problems:
        text = _LOCATION.sub("", p, count=1)
        reason = text.split(":")[0].replace("(line skipped)", "").strip() or "unknown"
        counts[reason] = counts.get(reason, 0) + 1
    return dict(sorted(counts.items()))


def _reference(observations, reference_path):
    if reference_path is not None:
        return read_tum(reference_path)
    ref = [(o.stamp_s, o.true_pose) for o in observations if o.true_pose is not None]
    if not ref:
        return None
    return np.array([s for s, _ in ref]), np.array([p for _, p in ref])


def _errors(stamps, poses, ref) -> dict | None:
    if ref is None:
        return None
    ref_stamps, ref_poses = ref
    if len(ref_stamps) == 0:
        return None
    order = np.argsort(stamps, kind="stable")
    return trajectory_errors(stamps[order], poses[order], ref_stamps, ref_poses).as_dict()


def optimize_log(
    log_path: str | Path,
    out_dir: str | Path,
    config: OptimizeConfig = OptimizeConfig(),
    reference_path: str | Path | None = None,
    map_path: str | Path | None = None,
    sink: Sink | None = None,
    progress: bool = False,
) -> OptimizeResult:
    """Map, optimise, evaluate and export one logged run (see the module docstring).

    ``map_path``: continue a saved map. Observations the saved map already took (the same run:
    the log starts at the saved map's first stamp) are skipped; a later log continues from the
    saved robot's place and odometry.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_read = time.perf_counter()
    run = open_log(log_path, lenient=config.lenient)
    observations = list(run.observations)
    read_s = time.perf_counter() - t_read
    synthetic_note = None
    if config.synthetic_sigmas is not None:
        synth = synthetic_odometry(observations, config.synthetic_sigmas, config.seed)
        observations, synthetic_note = synth.observations, synth.provenance
    ref = _reference(observations, reference_path)
    if map_path is not None:
        mapper = load_map(map_path, config.mapping, sink)  # its options: an error if not those
        first = mapper.first_stamp_s
        if observations and first is not None and observations[0].stamp_s == first:
            observations_new = observations[mapper.n_observations :]
        else:
            observations_new = observations
    else:
        mapper = Mapper(config.mapping or MappingConfig(), sink)
        observations_new = observations
    write_json(
        out_dir / "config.json",
        {
            "log": str(log_path),
            "reference": None if reference_path is None else str(reference_path),
            "map": None if map_path is None else str(map_path),
            **dataclasses.asdict(dataclasses.replace(config, mapping=mapper.config)),
        },
    )
    bar = progress_bar(
        progress, len(observations_new), f"optimize {Path(log_path).name}", unit="obs"
    )
    t0 = time.perf_counter()
    for k, obs in enumerate(observations_new):
        if sink is not None:
            sink.set_time(k, obs.stamp_s)
            log_observation(sink, obs)
        mapper.process(obs)
        bar.update(1)
    bar.close()
    map_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    solution = mapper.finish()
    solve_s = time.perf_counter() - t1
    if sink is not None:
        sink.flush()
    stamps = np.asarray(mapper.trajectory.stamps_s, float)
    poses = network_poses = mapper.poses_world()
    refinement = None
    if config.refine.enabled and mapper.map.places and mapper.indeterminate is None:
        refined_poses, refined = refine_mapped(mapper, observations, config.refine)
        if refined_poses is None:
            refinement = {"skipped": refined}
        else:
            poses, refinement = refined_poses, refined.summary()
    t2 = time.perf_counter()
    products = _export(mapper, out_dir, observations, stamps, poses, config)
    export_s = time.perf_counter() - t2
    odom = np.array([o.odom_pose for o in observations]).reshape(-1, 3)
    odom_stamps = np.array([o.stamp_s for o in observations])
    wall = map_s + solve_s
    n_scans = sum(1 for o in observations_new if o.scan is not None)
    summary = {
        "log": Path(log_path).name,
        "observations": len(observations_new),
        "scans": n_scans,
        **mapper.summary(),
        "optimisation": {
            "method": mapper.config.batch_method,
            "status": "indeterminate" if mapper.indeterminate else "solved",
            "message": mapper.indeterminate,
            "error_initial": None if solution is None else solution.error_initial,
            "error_final": None if solution is None else solution.error_final,
        },
        "wall_time_s": round(wall, 3),
        "scans_per_s": round(n_scans / wall, 1) if wall > 0 else None,
        "read_time_s": round(read_s, 3),
        "export_time_s": round(export_s, 3),
        "continued_from": None if map_path is None else str(map_path),
        "skipped_lines": int(run.skipped),
        "bad_lines": bad_lines_by_reason(run.problems),
        "synthetic_odometry": synthetic_note,
        "refinement": refinement,
        "errors": None
        if ref is None
        else {
            "optimised": _errors(stamps, poses, ref),
            "network": None if poses is network_poses else _errors(stamps, network_poses, ref),
            "odometry": _errors(odom_stamps, odom, ref),
        },
        "products": products,
    }
    write_json(out_dir / "summary.json", summary)
    return OptimizeResult(out_dir, summary, mapper, stamps, poses)


def _export(mapper, out_dir, observations, stamps, poses, config) -> dict:
    comment = "diktiometric optimize: optimised trajectory"
    if config.synthetic_sigmas is not None:
        comment += " (from synthetic odometry)"
    save_map(mapper, out_dir / MAP_NAME)
    products = {"map": MAP_NAME}
    if not mapper.map.places:
        return products
    exports.write_network_g2o(mapper.map, out_dir / "network.g2o")
    _, dropped = exports.write_trajectory_tum(out_dir / "trajectory.tum", stamps, poses, comment)
    odom = np.array([o.odom_pose for o in observations]).reshape(-1, 3)
    exports.write_trajectory_tum(
        out_dir / "odometry.tum",
        np.array([o.stamp_s for o in observations]),
        odom,
        "odometry" + (" (synthetic)" if config.synthetic_sigmas is not None else ""),
    )
    exports.write_corners_ply(mapper.map, out_dir / "corners.ply")
    exports.write_polylines_ply(mapper.map, out_dir / "polylines.ply")
    products.update(
        network="network.g2o",
        trajectory="trajectory.tum",
        trajectory_dropped_repeated_stamps=dropped,
        odometry="odometry.tum",
        corners="corners.ply",
        polylines="polylines.ply",
    )
    grid = config.grid
    if grid is None:
        grid = not any(o.sonar is not None for o in observations)
    if grid:
        by_index = {o.index: o for o in observations}
        scans, at = [], []
        for i, T in zip(mapper.trajectory.indices, poses, strict=True):
            o = by_index.get(i)
            if o is not None and o.scan is not None:
                scans.append(o.scan)
                at.append(T)
        if scans:
            g = laser_grid(scans, np.array(at), config.grid_resolution_m)
            write_map_server(g, out_dir, "map")
            products.update(grid="map.yaml")
    return products
