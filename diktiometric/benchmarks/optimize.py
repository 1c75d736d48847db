"""Offline optimisation: speed and accuracy of the map builder, and which robust solve holds
against wrong loop closures.

* ``simulated`` — the office run (its loop round the block) with this project's policy and the
  paper's: scans/s and ATE against the simulated truth;
* ``robustness`` — the office map with wrong loop closures injected (seeded), solved by every
  batch method: the largest trajectory deviation from the solve without them;
* ``intel`` — ``intel-raw.clf`` against its reference (if the real logs are found:
  ``$DIKTIOMETRIC_DATA``, else ``../shared/data``), both policies: RPE over consecutive
  reference pairs, ATE, scans/s.

Wall times are of this machine under whatever else runs on it: read them as such.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from diktiometric.evaluation.trajectory import trajectory_errors
from diktiometric.map.mapping import Mapper, MappingConfig
from diktiometric.map.network import Arc
from graph.network import BATCH_METHODS


def _data_dir() -> Path:
    repo = Path(__file__).resolve().parents[2]
    return Path(os.environ.get("DIKTIOMETRIC_DATA", repo.parent / "shared" / "data"))


def _map(observations, config: MappingConfig) -> tuple[Mapper, float]:
    t0 = time.perf_counter()
    m = Mapper(config)
    for o in observations:
        m.process(o)
    m.finish()
    return m, time.perf_counter() - t0


def _errors(m: Mapper, ref_stamps, ref_poses) -> dict:
    st = np.asarray(m.trajectory.stamps_s)
    e = trajectory_errors(st, m.poses_world(), ref_stamps, ref_poses)
    return {
        "rpe_trans_m": [round(e.rpe_trans_mean_m, 4), round(e.rpe_trans_std_m, 4)],
        "rpe_rot_deg": [round(e.rpe_rot_mean_deg, 3), round(e.rpe_rot_std_deg, 3)],
        "ate_m": round(e.ate_rmse_m, 4),
        "pairs": e.n_pairs,
    }


def _policies():
    return {"ours": MappingConfig(), "paper": MappingConfig.paper()}


def _by_policy(obs, stamps_s, reference, rejected: bool = False) -> dict:
    """Each policy's map of ``obs``: its speed, counts and errors against the reference poses
    at ``stamps_s``."""
    out = {}
    for name, cfg in _policies().items():
        m, dt = _map(obs, cfg)
        s = m.summary()
        out[name] = {
            "scans": len(obs),
            "scans_per_s": round(len(obs) / dt, 1),
            "places": s["places"],
            "arcs": s["arcs"],
            "loop_closures": s["loop_closures"],
            **({"rejected_loop_closures": s["rejected_loop_closures"]} if rejected else {}),
            **_errors(m, stamps_s, reference),
        }
    return out


def simulated() -> dict:
    from diktiometric.runners.simulate import observations_of
    from sensors.world import resolve_world

    obs = observations_of(resolve_world("office"), seed=0)
    st = np.array([o.stamp_s for o in obs])
    true = np.array([o.true_pose for o in obs])
    return _by_policy(obs, st, true)


def robustness(n_wrong: int = 5, seed: int = 7) -> dict:
    """Largest position deviation (m) of every scan's pose from the clean solve, per method,
    with ``n_wrong`` wrong loop arcs (random places, displacements uniform in ±2 m, ±2 rad,
    claimed σ 1 cm / 0.2°) added to the office map."""
    from diktiometric.map.persistence import load_map, save_map
    from diktiometric.runners.simulate import observations_of
    from sensors.world import resolve_world

    obs = observations_of(resolve_world("office"), seed=0, step_m=1.0)
    m = Mapper(MappingConfig())
    for o in obs:
        m.process(o)
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "map.json"
        save_map(m, path)
        out = {}
        for method in BATCH_METHODS:
            cfg = MappingConfig(batch_method=method)
            clean = load_map(path, cfg)
            clean.finish()
            dirty = load_map(path, cfg)
            rng = np.random.default_rng(seed)
            ids = sorted(dirty.map.places)
            for _ in range(n_wrong):
                a, b = rng.choice(ids, size=2, replace=False)
                T = rng.uniform([-2, -2, -2], [2, 2, 2])
                cov = np.diag([1e-4, 1e-4, 1e-5])
                dirty.map.add_arc(Arc(int(a), int(b), T, cov, "corners", loop=True))
            dirty.map.update()
            t0 = time.perf_counter()
            dirty.finish()
            dt = time.perf_counter() - t0
            dev = np.hypot(*(dirty.poses_world()[:, :2] - clean.poses_world()[:, :2]).T)
            out[method] = {
                "max_deviation_m": round(float(dev.max()), 4),
                "holds_5cm": bool(dev.max() < 0.05),
                "rejected": dirty.summary()["rejected_loop_closures"],
                "solve_ms": round(dt * 1e3, 1),
            }
    return out


def intel() -> dict | None:
    from sensors.logs import open_log, read_tum

    d = _data_dir()
    if not (d / "intel-raw.clf").exists():
        return None
    obs = open_log(d / "intel-raw.clf").observations
    ref = read_tum(d / "intel-raw.reference.tum")
    return _by_policy(obs, *ref, rejected=True)


def run(repeats: int = 1) -> dict:
    """One pass of each part (``repeats`` is accepted for the bench command's interface)."""
    return {
        "note": "wall times on a shared 2-core machine: noisy",
        "simulated": simulated(),
        "robustness": robustness(),
        "intel": intel(),
    }
