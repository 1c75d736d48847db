import json
from pathlib import Path

import numpy as np
import pytest

from diktiometric.cli import main
from sensors.logs import open_log


def test_simulate_writes_log_summary_config_and_figure(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--world", "symmetric", "--seed", "1", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert {"steps", "distance_m", "collisions", "scans", "sonar_rings"} <= set(summary)
    assert summary["collisions"] == 0 and summary["scans"] == summary["steps"] > 10
    cycle = summary["cycle"]  # every observation went through the cycle
    assert cycle["views"] == summary["steps"] and cycle["places"] >= 1
    assert cycle["merges"] + cycle["places"] <= cycle["views"]
    assert (out / "run.png").stat().st_size > 10_000
    assert json.loads((out / "config.json").read_text())["seed"] == 1
    log = open_log(out / "run.jsonl")
    assert len(log.observations) == summary["steps"]
    assert log.header.seed == 1 and log.header.world == "symmetric"
    assert all(o.true_pose is not None and o.sonar is not None for o in log.observations)


def test_simulate_same_seed_same_log(tmp_path):
    for name in ("a", "b"):
        main(
            [
                "simulate",
                "--world",
                "corridor",
                "--seed",
                "7",
                "--out",
                str(tmp_path / name),
                "--no-figure",
            ]
        )
    a, b = (open_log(tmp_path / n / "run.jsonl").observations for n in ("a", "b"))
    assert len(a) == len(b)
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa.scan.ranges_m, ob.scan.ranges_m)
        np.testing.assert_array_equal(oa.sonar.ranges_m, ob.sonar.ranges_m)
        np.testing.assert_array_equal(oa.odom_pose, ob.odom_pose)


def test_simulate_with_a_route_file(tmp_path):
    route = tmp_path / "route.txt"
    route.write_text("3 1\n3 3\n")
    out = tmp_path / "run"
    assert (
        main(
            [
                "simulate",
                "--world",
                "symmetric",
                "--route",
                str(route),
                "--out",
                str(out),
                "--no-figure",
            ]
        )
        == 0
    )
    last = open_log(out / "run.jsonl").observations[-1]
    assert np.hypot(*(last.true_pose[:2] - [3, 3])) < 0.06


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--world", "atlantis", "--out", "X"], "no built-in world 'atlantis'"),
        (["simulate", "--world", "fig3", "--route", "missing.txt", "--out", "X"], "missing.txt"),
    ],
)
def test_errors_are_one_clear_line(tmp_path, capsys, argv, message):
    argv = [a.replace("X", str(tmp_path / "out")) for a in argv]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--world", "W", "--out", "X"],
        ["match-eval", "--world", "W", "--out", "X"],
        ["compare-merge", "--trials", "1", "--route-trials", "1", "--worlds", "W", "--out", "X"],
    ],
)
def test_a_world_without_a_route_is_one_clear_line(tmp_path, capsys, argv):
    doc = json.loads((Path(__file__).parents[1] / "data" / "worlds" / "fig3.json").read_text())
    doc.pop("route")
    doc["name"] = "still"
    world = tmp_path / "still.json"
    world.write_text(json.dumps(doc))
    argv = [str(world) if a == "W" else str(tmp_path / "out") if a == "X" else a for a in argv]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert "'still' has no" in err and "route" in err and len(err.splitlines()) == 1


def test_worlds_lists_the_builtin_worlds(capsys):
    assert main(["worlds", "--json"]) == 0
    names = {w["name"] for w in json.loads(capsys.readouterr().out)}
    assert {"fig3", "office", "corridor", "symmetric"} <= names
