#!/usr/bin/env python3
"""Screenshots of the rerun web viewer, in headless Chromium: what a user sees, not our decoding.

Serves a recording with the rerun CLI that ships with the rerun-sdk wheel
(``rerun --serve-web FILE [VIEW.rbl]``), opens the web viewer in Debian's ``chromium``
(headless, software rasteriser; driven over the DevTools protocol on a pipe, no extra
package), waits until the picture stops changing and saves a PNG per view and cycle.

    python scripts/viewer-screenshots.py --out runs/viewer             # the fig3 scene
    diktiometric view ../shared/data/intel-corrected.log.gz --limit 300 --rrd /tmp/intel.rrd
    python scripts/viewer-screenshots.py --rrd /tmp/intel.rrd --out runs/viewer-intel \\
        --views layout world "local view"

The default scene is fig3's route (seed 1) streamed through the sink with every scan's local
view and the sonar grid, plus a synthetic map of places and negotiation rounds driven
straight into the sink (``scene``), so that every view has something to show.
``--views`` names views of ``viz.blueprint.VIEW_NAMES`` (each served alone with its own
blueprint) or ``layout`` (the default layout). The time cursor follows the data to the last
cycle (the blueprint's ``play_state="following"``; the ``#when=`` fragment of viewer URLs is
not honoured for a proxy stream in rerun 0.41): to look at cycle K, record up to K
(``--limit K`` here for the scene, ``diktiometric view --limit K`` for a log).

The recording's data is served without its own blueprints, beside the one of the view, and
compacted first (``rerun rrd optimize``): the viewer ingests a bounded amount a frame, and a
frame in software takes a second on a busy machine, so 430 small chunks took three minutes
to arrive where 90 compacted ones take one.

Needs ``chromium`` (``scripts/ensure-system-deps.sh --viewer`` installs it on Debian).
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

APP_ID = "diktiometric"
WINDOW = (1600, 1000)
RERUN = Path(sys.executable).with_name("rerun")


# --- the scene -------------------------------------------------------------------------------


def scene(
    rrd: Path,
    world_name: str = "fig3",
    seed: int = 1,
    place_every: int = 12,
    limit: int | None = None,
) -> Path:
    """fig3's route through the rerun sink (observations, local views, sonar grid), a map of
    places grown from the local views (one place every ``place_every`` cycles at the true
    pose, arcs by kind, one accepted and one rejected loop closure) and a negotiation round
    every ``place_every`` cycles (LASMAP's target behind the glass vetoed by SONMAP, its
    counter-proposal chosen, the straight path to it); ``limit`` cycles at the most; returns
    ``rrd``."""
    import numpy as np

    from diktiometric.lasmap.features import extract_local_view
    from diktiometric.runners.simulate import observations_of, segments_by_material
    from diktiometric.sink import (
        ArcDrawing,
        PlaceDrawing,
        ProposalDrawing,
        feed_grid,
        log_local_view,
        log_observation,
        send_grid,
    )
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
    from sensors.world import resolve_world
    from viz.rerun.sink import open_rerun_sink

    world = resolve_world(world_name)
    observations = observations_of(world, seed=seed)[:limit]
    sink, _ = open_rerun_sink(rrd=rrd)
    grid = OccupancyGrid(GridSpec.for_world(world))
    radius_m = world.robot_radius_m
    sink.world(segments_by_material(world), observations[0].true_pose, radius_m)
    places: list = []
    arcs: list = []
    kinds = ("corners", "icp", "odometry")
    glass = np.asarray(segments_by_material(world).get("glass", np.zeros((0, 2, 2))))
    for k, obs in enumerate(observations):
        log_observation(sink, obs)
        view = extract_local_view(obs.scan)
        log_local_view(sink, view)
        feed_grid(sink, grid, obs, radius_m, send=k % 10 == 0)
        if k % place_every:
            continue
        places.append(PlaceDrawing(len(places), obs.true_pose.copy(), view, 1 + k % 3))
        if len(places) > 1:
            arcs.append(ArcDrawing(len(places) - 2, len(places) - 1, kinds[len(places) % 3]))
        if len(places) == 6:
            arcs.append(ArcDrawing(5, 0, "loop"))
        if len(places) == 8:
            arcs.append(ArcDrawing(7, 2, "loop", accepted=False))
        sink.map(places, arcs, len(places) - 1)
        here = obs.true_pose[:2]
        behind_glass = glass[0].mean(axis=0) + [1.0, 0.0] if len(glass) else here + [3.0, 0.0]
        counter = here + 0.5 * (behind_glass - here)
        proposals = [
            ProposalDrawing(
                0, "LASMAP", behind_glass, float("nan"), (("SONMAP", "occupied cell (glass)"),)
            ),
            ProposalDrawing(1, "LASMAP", counter, 0.72, counter_to=0),
            ProposalDrawing(2, "SONMAP", here + [0.0, 1.5], 0.55),
        ]
        sink.negotiation(k, proposals, 1, np.array([here, 0.5 * (here + counter), counter]))
        sink.agent_message("EXPLORER", "*", "call", f"round {k}: proposals, please")
        sink.agent_message("SONMAP", "LASMAP", "veto", "#0: occupied cell (glass)")
        sink.agent_message("EXPLORER", "PP", "plan", f"to #1 at {np.round(counter, 2).tolist()}")
    send_grid(sink, grid)
    sink.close()
    sink.rec.disconnect()
    return rrd


# --- the browser -----------------------------------------------------------------------------


class Chromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``:
    JSON messages ending in NUL on the child's fds 3 and 4)."""

    def __init__(self, size: tuple[int, int] = WINDOW) -> None:
        exe = shutil.which("chromium") or shutil.which("chromium-browser")
        if exe is None:
            raise RuntimeError(
                "chromium not found; install it with 'bash scripts/ensure-system-deps.sh' "
                "(Debian: apt-get install chromium)"
            )
        to_child, from_parent = os.pipe()
        from_child, to_parent = os.pipe()

        def on_fds_3_and_4() -> None:
            os.dup2(to_child, 3)
            os.dup2(to_parent, 4)

        self.profile = tempfile.mkdtemp(prefix="viewer-chromium-")
        args = [
            exe,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--enable-unsafe-swiftshader",  # WebGL on the software rasteriser, said so
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-breakpad",  # no crash handler outliving the browser
            f"--user-data-dir={self.profile}",
            "--remote-debugging-pipe",
            f"--window-size={size[0]},{size[1]}",
            "about:blank",
        ]
        self.proc = subprocess.Popen(
            args,
            preexec_fn=on_fds_3_and_4,
            pass_fds=(3, 4),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its renderer and GPU processes end with it
        )
        os.close(to_child)
        os.close(to_parent)
        self._out = os.fdopen(from_parent, "wb", buffering=0)
        self._in = os.fdopen(from_child, "rb", buffering=0)
        self._buffer = b""
        self._id = 0
        self.size = size

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        self._out.write(json.dumps(message).encode() + b"\0")
        while True:
            reply = self._read()
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def _read(self) -> dict:
        while b"\0" not in self._buffer:
            chunk = self._in.read(1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(line)

    def open(self, url: str) -> tuple[str, str]:
        """A new tab on ``url``; returns its target and session ids."""
        target = self.call("Target.createTarget", {"url": url})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})
        return target, session["sessionId"]

    def screenshot(self, session: str) -> bytes:
        data = self.call("Page.captureScreenshot", {"format": "png"}, session)["data"]
        return base64.b64decode(data)

    def close(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)


def settled_screenshot(
    browser: Chromium, url: str, timeout_s: float = 60.0, settle: int = 3, every_s: float = 1.0
) -> bytes:
    """A screenshot of ``url`` once the picture has stopped changing (``settle`` identical
    screenshots ``every_s`` apart, after the viewer has drawn more than its dark loading
    screen, which compresses to a few kB), or the last one at ``timeout_s``."""
    target, session = browser.open(url)
    loaded_bytes = 0.02 * browser.size[0] * browser.size[1]
    start = time.monotonic()
    last, same = b"", 0
    try:
        while True:
            time.sleep(every_s)
            png = browser.screenshot(session)
            same = same + 1 if png == last else 0
            last = png
            settled = len(png) > loaded_bytes and same >= settle - 1
            if settled or time.monotonic() - start > timeout_s:
                return png
    finally:
        browser.call("Target.closeTarget", {"targetId": target})


# --- the server ------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0):
                return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"the rerun server did not listen on port {port}")


class Served:
    """``rerun --serve-web FILES`` on free ports; ``url()`` is the web viewer's address."""

    def __init__(self, *files: Path) -> None:
        self.grpc_port, self.web_port = _free_port(), _free_port()
        self.proc = subprocess.Popen(
            [
                str(RERUN),
                "--serve-web",
                *map(str, files),
                "--port",
                str(self.grpc_port),
                "--web-viewer-port",
                str(self.web_port),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            # its own process group: the ``rerun`` beside Python is a wrapper that starts the
            # real server as a child, and ending the wrapper alone would leave that running
            start_new_session=True,
        )
        _wait_port(self.grpc_port)
        _wait_port(self.web_port)

    def url(self) -> str:
        data = f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
        return f"http://127.0.0.1:{self.web_port}/?url={urllib.parse.quote(data, safe='')}"

    def close(self) -> None:
        """End the server: its whole process group (the wrapper and the real server)."""
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        except ProcessLookupError:
            pass


def data_only(rrd: Path, out: Path) -> Path:
    """The recording's data, compacted, without its blueprints, in ``out``: the one blueprint
    served beside it (``VIEW.rbl``) is then the one the viewer shows (with the recording's
    own beside it, the order in which the two arrived decided, and a long recording's won).
    Compacting (``rerun rrd optimize``) merges its many small chunks: the viewer ingests a
    bounded amount a frame, and a frame in software takes a second on a busy machine."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd))
    (entry,) = reader.recordings()
    data = out / f".{rrd.stem}-data.rrd"
    reader.store(store=entry).write_rrd(
        data, application_id=entry.application_id, recording_id=entry.recording_id
    )
    dst = out / f".{rrd.stem}-compacted.rrd"
    subprocess.run(
        [str(RERUN), "rrd", "optimize", str(data), "-o", str(dst)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return dst


def shoot(
    rrd: Path,
    out: Path,
    views: list[str],
    occupancy: bool = True,
    timeout_s: float = 60.0,
    size: tuple[int, int] = WINDOW,
) -> list[Path]:
    """Screenshots of ``views`` (``layout`` = the default layout) of ``rrd`` at its last
    cycle, as ``out/{view}.png``; returns their paths."""
    from viz.blueprint import build_blueprint

    out.mkdir(parents=True, exist_ok=True)
    rrd = data_only(rrd, out)
    written = []
    browser = Chromium(size)
    try:
        for view in views:
            # following: the cursor goes to the latest data as it arrives (a viewer left
            # playing steps through the recording a frame at a time: minutes in software)
            rbl = out / f".{view.replace(' ', '-')}.rbl"
            only = None if view == "layout" else view
            blueprint = build_blueprint(occupancy=occupancy, only=only, play_state="following")
            blueprint.save(APP_ID, rbl)
            served = Served(rrd, rbl)
            try:
                png = settled_screenshot(browser, served.url(), timeout_s)
                name = f"{view.replace(' ', '-')}.png"
                (out / name).write_bytes(png)
                written.append(out / name)
                print(out / name, flush=True)
            finally:
                served.close()
    finally:
        browser.close()
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "viewer")
    parser.add_argument("--rrd", type=Path, help="a recording to look at (default: the scene)")
    parser.add_argument(
        "--views",
        nargs="+",
        default=["layout", "world", "local view", "map", "negotiation"],
        help="layout and/or view names of viz.blueprint.VIEW_NAMES",
    )
    parser.add_argument("--limit", type=int, help="the scene's cycles (default: the whole route)")
    parser.add_argument("--no-occupancy", action="store_true", help="a recording without grid")
    parser.add_argument("--timeout", type=float, default=180.0, help="seconds per screenshot")
    parser.add_argument("--size", type=int, nargs=2, default=WINDOW, help="window, pixels")
    args = parser.parse_args(argv)
    rrd = args.rrd or scene(args.out / "scene.rrd", limit=args.limit)
    try:
        shoot(rrd, args.out, args.views, not args.no_occupancy, args.timeout, args.size)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
