"""The four packages ship in the wheel, import in the declared direction, and the CLI is quick."""

import ast
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("sensors", "graph", "diktiometric", "viz")
# what each package may import of the others: sensors <- graph <- diktiometric <- viz
ALLOWED = {
    "sensors": set(),
    "graph": {"sensors"},
    "diktiometric": {"sensors", "graph"},
    "viz": {"sensors", "graph", "diktiometric"},
}
# third-party libraries kept in one place: the packages that may import them, and whether only
# lazily (inside a function: heavy modules load when used, so --help stays instant)
THIRD_PARTY = {
    "gtsam": ({"graph"}, False),
    "gtsam_unstable": ({"graph"}, False),
    "rerun": ({"viz"}, False),
    "matplotlib": ({"viz"}, False),
    "pylab": ({"viz"}, False),
    "open3d": ({"diktiometric", "viz"}, True),
}


def _imports(path: Path):
    """(module, lazily) for every import in a file; lazily = inside a function."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            lazy = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                out.extend((a.name, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                out.append((child.module, in_function))
            visit(child, lazy)

    visit(tree, False)
    return out


def _sources():
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            yield pkg, path


@pytest.mark.parametrize("pkg", PACKAGES)
def test_import_direction(pkg):
    """One walker over every import (lazy ones too): the four packages import one way, and
    gtsam, rerun, matplotlib and open3d only where they belong."""
    bad = []
    for owner, path in _sources():
        if owner != pkg:
            continue
        rel = path.relative_to(REPO)
        # the CLI and the benchmarks are tools on top of the library: they may use viz lazily
        in_cli = rel.parts[:2] in {("diktiometric", "commands"), ("diktiometric", "benchmarks")}
        in_cli = in_cli or rel.name == "cli.py"
        for module, lazy in _imports(path):
            top = module.split(".")[0]
            if top in PACKAGES and top != pkg and top not in ALLOWED[pkg]:
                if not (top == "viz" and in_cli and lazy):
                    bad.append(f"{rel}: imports {module}")
            homes, lazy_only = THIRD_PARTY.get(top, (None, False))
            if homes is not None and pkg not in homes:
                bad.append(f"{rel}: imports {module} outside {', '.join(sorted(homes))}")
            elif homes is not None and lazy_only and not lazy:
                bad.append(f"{rel}: imports {module} at module level (import it when used)")
    assert not bad, "\n".join(bad)


def test_heavy_modules_are_imported_lazily():
    """--help must not pay for gtsam, open3d, rerun or matplotlib."""
    code = (
        "import sys, diktiometric.cli as c; c.build_parser();"
        "print(','.join(m for m in ('gtsam','open3d','rerun','matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_help_is_quick():
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "diktiometric.cli", "--help"], check=True, capture_output=True
    )
    # generous: a regression to eager imports costs seconds, not tenths
    assert time.perf_counter() - t0 < 3.0


@pytest.mark.slow
def test_wheel_ships_four_packages_and_the_cli(tmp_path):
    """Build the wheel, install it into a fresh venv and run the CLI outside the source tree.

    The fresh venv borrows the project environment's third-party packages through a .pth file
    (site-packages directory only: the editable install's own .pth is not processed there), so
    the only copy of our packages it can import is the wheel's.
    """
    import sysconfig

    dist = tmp_path / "dist"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(dist),
            str(REPO),
        ],
        check=True,
        capture_output=True,
    )
    wheel = next(dist.glob("diktiometric-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    vpy = venv / "bin" / "python"
    site = subprocess.run(
        [str(vpy), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    Path(site, "project-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [str(vpy), "-m", "pip", "install", "--no-deps", "-q", str(wheel)],
        check=True,
        capture_output=True,
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    where = subprocess.run(
        [
            str(vpy),
            "-c",
            "import diktiometric, graph, sensors, viz;"
            "print('\\n'.join(m.__file__ for m in (diktiometric, graph, sensors, viz)))",
        ],
        cwd=outside,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    assert len(where) == 4 and all(str(venv) in w for w in where), where
    cli = venv / "bin" / "diktiometric"
    out = subprocess.run(
        [str(cli), "worlds"], cwd=outside, env=env, check=True, capture_output=True, text=True
    ).stdout
    assert "fig3" in out and "office" in out
    run = subprocess.run(
        [
            str(cli),
            "simulate",
            "--world",
            "corridor",
            "--seed",
            "1",
            "--out",
            str(tmp_path / "run"),
            "--no-figure",
        ],
        cwd=outside,
        env=env,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "run" / "summary.json").exists()


def test_the_import_walker_sees_lazy_and_misplaced_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import numpy\n\ndef f():\n    import open3d\n    from gtsam import Pose2\n")
    assert _imports(src) == [("numpy", False), ("open3d", True), ("gtsam", True)]
