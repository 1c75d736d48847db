"""``diktiometric optimize``: a logged run through the map, its products read by other tools."""

from __future__ import annotations

import json

import gtsam
import numpy as np
import pytest

from diktiometric.cli import main
from diktiometric.runners.optimize import OptimizeConfig, bad_lines_by_reason, optimize_log
from diktiometric.runners.simulate import observations_of
from sensors.logs import RunLogHeader, RunLogWriter, read_tum
from sensors.world import resolve_world

SUMMARY_KEYS = {
    "scans",
    "keyframes",
    "places",
    "arcs",
    "loop_closures",
    "rejected_loop_closures",
    "wall_time_s",
    "scans_per_s",
    "bad_lines",
    "skipped_lines",
    "synthetic_odometry",
    "errors",
    "optimisation",
}


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """A short simulated run log (office, a scan a metre, the first 30 steps)."""
    path = tmp_path_factory.mktemp("run") / "run.jsonl"
    obs = observations_of(resolve_world("office"), seed=0, step_m=1.0)[:30]
    with RunLogWriter(path, RunLogHeader(world="office", seed=0, sensors={})) as w:
        for o in obs:
            w.write(o)
    return path


@pytest.fixture(scope="module")
def optimized(run_log, tmp_path_factory):
    out = tmp_path_factory.mktemp("opt")
    code = main(["optimize", str(run_log), "--out", str(out)])
    assert code == 0
    return out


def test_summary_has_the_documented_keys_and_errors_against_the_simulated_truth(optimized):
    s = json.loads((optimized / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["scans"] == 30 and s["places"] >= 2
    assert set(s["arcs"]) == {"corners", "icp", "odometry"}
    opt, odo = s["errors"]["optimised"], s["errors"]["odometry"]
    assert opt["ate_rmse_m"] < 0.05 and opt["ate_rmse_m"] < odo["ate_rmse_m"]
    assert json.loads((optimized / "config.json").read_text())["mapping"]["policy"]


def test_products_are_read_back_by_gtsam_open3d_and_a_tum_reader(optimized):
    import open3d as o3d

    graph, values = gtsam.readG2o(str(optimized / "network.g2o"), False)
    s = json.loads((optimized / "summary.json").read_text())
    assert values.size() == s["places"]
    assert (
        graph.size() == sum(s["arcs"].values()) + s["loop_closures"] + s["rejected_loop_closures"]
    )
    corners = o3d.io.read_point_cloud(str(optimized / "corners.ply"))
    assert len(corners.points) > 10
    lines = o3d.io.read_line_set(str(optimized / "polylines.ply"))
    assert len(lines.lines) > 5
    try:
        from evo.tools import file_interface

        traj = file_interface.read_tum_trajectory_file(str(optimized / "trajectory.tum"))
        n = traj.num_poses
    except ImportError:  # evo is not installed everywhere
        n = len(read_tum(optimized / "trajectory.tum")[0])
    assert n == 30
    assert (optimized / "map.png").stat().st_size > 0


def test_a_saved_map_with_an_arc_removed_is_reported_indeterminate(optimized, run_log, tmp_path):
    doc = json.loads((optimized / "map.json").read_text())
    sequential = [a for a in doc["arcs"] if not a["loop"]]
    doc["arcs"] = [a for a in doc["arcs"] if a is not sequential[-1]]
    (tmp_path / "broken.json").write_text(json.dumps(doc))
    out = tmp_path / "out"
    code = main(
        [
            "optimize",
            str(run_log),
            "--map",
            str(tmp_path / "broken.json"),
            "--out",
            str(out),
            "--no-figure",
        ]
    )
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["optimisation"]["status"] == "indeterminate"
    assert "indeterminate" in s["optimisation"]["message"]


def _carmen_head(shared_data, n_scans: int) -> list[str]:
    lines = []
    with open(shared_data / "intel-raw.clf") as fh:
        for line in fh:
            if line.startswith("FLASER"):
                lines.append(line)
                if len(lines) == n_scans:
                    break
    return lines


def test_bad_lines_stop_by_default_and_are_counted_when_skipped(shared_data, tmp_path, capsys):
    lines = _carmen_head(shared_data, 12)
    tokens = lines[4].split()
    tokens[10] = "nan"
    lines[4] = " ".join(tokens) + "\n"
    lines[7] = lines[7][: len(lines[7]) // 2] + "\n"  # a record cut short
    path = tmp_path / "bad.clf"
    path.write_text("".join(lines))
    assert main(["optimize", str(path), "--out", str(tmp_path / "a"), "--no-figure"]) == 1
    assert f"{path}:5" in capsys.readouterr().err
    code = main(
        ["optimize", str(path), "--skip-bad-lines", "--out", str(tmp_path / "b"), "--no-figure"]
    )
    assert code == 0
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["skipped_lines"] == 2 and s["scans"] == 10
    assert sum(s["bad_lines"].values()) == 2


def test_a_log_cut_mid_record_is_optimised_up_to_its_end(shared_data, tmp_path):
    lines = _carmen_head(shared_data, 10)
    path = tmp_path / "cut.clf"
    path.write_text("".join(lines[:9]) + lines[9][:200])  # the last record cut, no newline
    res = optimize_log(path, tmp_path / "out", OptimizeConfig())
    assert res.summary["scans"] == 9 and res.summary["skipped_lines"] == 1
    assert len(res.poses_world) == 9 and np.isfinite(res.poses_world).all()


def test_synthetic_odometry_is_seeded_and_says_so(run_log, tmp_path):
    cfg = OptimizeConfig(synthetic_sigmas=(0.05, 0.01, 0.05, 0.01), seed=3)
    a = optimize_log(run_log, tmp_path / "a", cfg)
    optimize_log(run_log, tmp_path / "b", cfg)
    assert a.summary["synthetic_odometry"]["seed"] == 3
    assert "synthetic" in (tmp_path / "a" / "odometry.tum").read_text().splitlines()[0]
    np.testing.assert_array_equal(
        np.loadtxt(tmp_path / "a" / "odometry.tum"), np.loadtxt(tmp_path / "b" / "odometry.tum")
    )


def test_bad_lines_are_counted_by_reason_without_file_and_line():
    problems = [
        "x.clf:5: field 11 is 'nan', not a number (line skipped)",
        "x.clf:9: field 11 is 'nan', not a number (line skipped)",
        "x.clf:12: partial last line (log cut mid-line), ignored: FLASER needs 187 fields",
    ]
    counts = bad_lines_by_reason(problems)
    assert sum(counts.values()) == 3 and len(counts) == 2


@pytest.mark.parametrize(
    "text, words",
    [
        ("{not json", "cannot read the map"),
        ('{"format": "something-else"}', "not a diktiometric-map file"),
        ('{"format": "diktiometric-map", "version": 99}', "version 99"),
        ('{"format": "diktiometric-map", "version": 1}', "version 1, this software reads 2"),
        ('{"format": "diktiometric-map", "version": 2, "places": []}', "malformed options"),
        ('{"format": "diktiometric-map", "version": 2, "options": {}}', "malformed map"),
    ],
)
def test_a_bad_map_file_is_one_clear_error(run_log, tmp_path, capsys, text, words):
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    code = main(["optimize", str(run_log), "--map", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 1 and str(bad) in err and words in err


def test_a_saved_map_continues_with_its_options_and_refuses_others(
    optimized, run_log, tmp_path, capsys
):
    saved = optimized / "map.json"
    code = main(
        [
            "optimize",
            str(run_log),
            "--map",
            str(saved),
            "--policy",
            "paper",
            "--no-figure",
            "--out",
            str(tmp_path / "p"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 1 and str(saved) in err and "policy.arc_source" in err
    code = main(
        ["optimize", str(run_log), "--map", str(saved), "--no-figure", "--out", str(tmp_path / "o")]
    )
    assert code == 0
    config = json.loads((tmp_path / "o" / "config.json").read_text())
    assert config["mapping"] == json.loads(saved.read_text())["options"]
