"""Every command that takes a world, on the world files a new user writes by hand: one without
a route, one of binary bytes, one whose robot starts inside an obstacle. Each command either
works or ends with one clear line on stderr and exit code 1, never a traceback."""

from __future__ import annotations

import json

import pytest

from diktiometric.cli import main

# A room with a pillar and a glass pane the robot at its start cannot see well; no route.
ROOM = {
    "name": "hand-made",
    "robot": {"start": [1.0, 1.0, 0.0], "radius": 0.2},
    "obstacles": [
        {"name": "outer", "material": "wall", "polygon": [[0, 0], [6, 0], [6, 4], [0, 4]]},
        {
            "name": "pillar",
            "material": "wall",
            "polygon": [[3, 1.5], [3.6, 1.5], [3.6, 2.1], [3, 2.1]],
        },
        {"name": "pane", "material": "glass", "polyline": [[5.5, 3.0], [5.5, 4.0]]},
    ],
}

# name -> arguments after the world file (which --world or --worlds is given).
COMMANDS = {
    "simulate": ["simulate", "--no-figure", "--world"],
    "features": ["features", "--world"],
    "explore": ["explore", "--max-cycles", "20", "--world"],
    "match-eval": ["match-eval", "--pairs-per-band", "2", "--world"],
    "compare-merge": [
        "compare-merge",
        "--trials",
        "1",
        "--route-trials",
        "1",
        "--feature-trials",
        "1",
        "--worlds",
    ],
    "occupancy": ["occupancy", "--world"],
}


def _run(tmp_path, capsys, command: str, world_path) -> tuple[int, str, object]:
    out = tmp_path / "out"
    rc = main([*COMMANDS[command], str(world_path), "--out", str(out)])
    err = capsys.readouterr().err
    summary = None
    if rc == 0:

        def no_nan(name: str):
            raise AssertionError(f"summary.json holds {name}")

        summary = json.loads((out / "summary.json").read_text(), parse_constant=no_nan)
    return rc, err, summary


def _one_line_error(command: str, err: str, *needles: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"diktiometric {command}: error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, err)


def test_the_commands_that_take_a_world_are_all_here():
    from diktiometric.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    takes_world = {
        name
        for name, p in sub.choices.items()
        if any({"--world", "--worlds"} & set(a.option_strings) for a in p._actions)
    }
    assert takes_world == set(COMMANDS)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_world_without_a_route(tmp_path, capsys, command):
    path = tmp_path / "room.json"
    path.write_text(json.dumps(ROOM))
    rc, err, summary = _run(tmp_path, capsys, command, path)
    if command == "simulate":  # it drives a route: none, none to drive
        assert rc == 1
        _one_line_error(command, err, "no built-in route")
    elif command == "features":  # the view from the start is one scan
        assert rc == 0, err
        assert summary["scans"] == 1 and summary["corners"] > 0
        assert summary["evaluation"]["true_positives"] > 0
    elif command == "occupancy":  # the grid of the one ring at the start
        assert rc == 0, err
        assert summary["ring_updates"] == 1 and summary["observed_cells"] > 0
        pane = summary["glass"]["pane"]  # out of the sonar's sight: figures over no cell
        assert pane["observed"] == 0 and pane["p_median_observed"] is None
    elif command == "explore":  # a world needs no route to be explored
        assert rc == 0, err
        assert summary["cycles"] > 0 and summary["exit_reason"] in ("done", "max_cycles")
    else:  # not needed by them: they either work or say so in one line
        assert rc in (0, 1), err
        if rc == 1:
            _one_line_error(command, err)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_world_file_of_binary_bytes(tmp_path, capsys, command):
    path = tmp_path / "blob.json"
    path.write_bytes(bytes(range(256)[::-1]) * 4)
    rc, err, _ = _run(tmp_path, capsys, command, path)
    assert rc == 1
    _one_line_error(command, err, str(path), "not a text file")


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_robot_started_inside_the_pillar(tmp_path, capsys, command):
    doc = json.loads(json.dumps(ROOM))
    doc["robot"]["start"] = [3.3, 1.8, 0.0]
    doc["route"] = [[1.0, 1.0]]
    path = tmp_path / "buried.json"
    path.write_text(json.dumps(doc))
    rc, err, _ = _run(tmp_path, capsys, command, path)
    assert rc == 1
    _one_line_error(command, err, str(path), "'robot.start'", "pillar")
